"""The thesis-faithful CLF-CBF reproduces every published row (deterministic: no noise, no
random start), with every step solved."""

import pytest

from mjformation.api import run
from mjformation.campaign.thesis_results import THESIS
from mjformation.scenario.load import load_scenario

ROWS = sorted(k for k in THESIS if k[2] == "CLF-CBF")


@pytest.mark.parametrize("obstacles,trajectory,row", ROWS)
def test_clf_cbf_thesis_row(obstacles, trajectory, row):
    _, distance, energy = THESIS[(obstacles, trajectory, row)]
    sc = load_scenario(f"{trajectory}_{obstacles}", ["sim.plant=linear",
                                                     "agents.initial.kind=origin"])
    m = run(sc, controller="clf_cbf_thesis").metrics
    assert m["distance"] == pytest.approx(distance, rel=2e-3)
    assert m["energy"] == pytest.approx(energy, rel=2e-3)
    assert m["solver"]["status_counts"] == {"solved": 200}
