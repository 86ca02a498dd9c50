"""The thesis' 2.53 plateau is its time-base mismatch (docs/thesis.md): closed form under the
mismatch, gone when only the time base is made consistent."""

import math

import pytest

from mjformation.api import run
from mjformation.metrics import formation_error_series
from mjformation.scenario.load import load_scenario


def final_error(ctrl, base, *extra):
    ov = ["sim.plant=linear", "agents.initial.kind=origin", f"{ctrl}.time_base={base}",
          "sim.steps=200", *extra]
    if ctrl == "mpc_thesis":
        ov.append("mpc_thesis.velocity_noise=0")
    sc = load_scenario("straight_none", ov)
    return formation_error_series(run(sc, controller=ctrl).trajectory)[-1]


def test_mpc_h1_plateau_is_the_closed_form_and_vanishes_with_consistent_time_base():
    assert final_error("mpc_thesis", "thesis", "mpc_thesis.horizon=1") == pytest.approx(
        0.8 * math.sqrt(10), abs=1e-3)
    assert final_error("mpc_thesis", "consistent", "mpc_thesis.horizon=1") < 1e-3


def test_clf_plateau_is_the_same_mismatch():
    assert final_error("clf_cbf_thesis", "thesis") == pytest.approx(0.8 * math.sqrt(10),
                                                                    abs=2e-3)
    assert final_error("clf_cbf_thesis", "consistent") < 1.0
