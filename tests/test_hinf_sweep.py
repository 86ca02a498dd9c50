"""The paper's Fig. 5 study through the campaign API: the H-infinity index (13) over the obstacle
charge rho and the sensing range delta on ``scenes/hinf_sweep.yaml`` (example 1's geometry, the
diamond assembled from the start, J = 0), linear plant, a 2 x 2 corner of the 4 x 4 grid of
docs/hinf.md.

What the sweep shows (docs/hinf.md, "The Fig. 5 sweep"):
* with the exogenous reading of w in (13) (the obstacles' unit-charge field, rho and delta being
  the reaction) the index grows with rho at every delta, and so does int Phi dt: a more intense
  reaction disturbs the formation more;
* int Phi dt *falls* with delta at every rho (a longer sensing range starts the avoidance
  earlier and gentler), so the paper's "index grows with delta" is not reproduced;
* with the applied reading (w as the controller applied it) the index falls with rho: it is the
  closed loop's output / input energy ratio, which does not scale with rho.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mjformation.campaign.grid import grid_specs
from mjformation.campaign.runner import run_campaign

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "hinf_sweep.yaml"
RHOS = (0.1, 1.0)
DELTAS = (1.0, 4.0)


def _sweep(root: Path, rhos, deltas, extra=()) -> dict[tuple[float, float], dict]:
    specs = grid_specs(str(SCENE), {"hinf.rho": list(rhos), "hinf.delta": list(deltas)},
                       plants=["linear"], base_overrides=list(extra))
    result = run_campaign(specs, root, executor="serial", progress=False)
    assert not result.failures and len(result.records) == len(specs)
    out = {}
    for rec in result.records:
        tags = rec["spec"]["tags"]
        out[(float(tags["hinf.rho"]), float(tags["hinf.delta"]))] = rec["metrics"]
    return out


@pytest.fixture(scope="module")
def corner(tmp_path_factory) -> dict[tuple[float, float], dict]:
    return _sweep(tmp_path_factory.mktemp("hinf_sweep"), RHOS, DELTAS)


def test_index_grows_with_rho_at_every_delta(corner):
    for delta in DELTAS:
        low, high = corner[(RHOS[0], delta)], corner[(RHOS[1], delta)]
        assert low["hinf"]["index_reading"] == "exogenous"
        assert low["hinf_index"] == low["hinf"]["index"]  # the sweep's default metric
        assert high["hinf_index"] > 5.0 * low["hinf_index"], delta
        phi_low = low["hinf"]["index_terms"]["phi_integral"]
        phi_high = high["hinf"]["index_terms"]["phi_integral"]
        assert phi_high > 2.0 * phi_low  # the numerator itself: the reaction disturbs more


def test_formation_disturbance_falls_with_delta(corner):
    """The documented non-reproduction: int Phi dt decreases as the sensing range grows."""
    for rho in RHOS:
        near, far = corner[(rho, DELTAS[0])], corner[(rho, DELTAS[1])]
        assert far["hinf"]["index_terms"]["phi_integral"] < \
            near["hinf"]["index_terms"]["phi_integral"], rho
        # earlier avoidance: the formation stays farther from the obstacles
        assert far["min_obstacle_clearance"] > near["min_obstacle_clearance"]


def test_applied_reading_does_not_grow_with_rho(corner):
    for delta in DELTAS:
        low, high = corner[(RHOS[0], delta)], corner[(RHOS[1], delta)]
        assert high["hinf"]["index_applied"] < low["hinf"]["index_applied"], delta


def test_sweep_runs_are_clean(corner):
    for m in corner.values():
        assert m["termination"] == "completed"
        assert m["contacts"]["agent_obstacle"] == 0
        assert m["min_obstacle_clearance"] > 0.1
        assert m["hinf"]["index_terms"]["initial_term"] < 1e-20  # assembled at the slots
        assert m["hinf"]["disagreement"]["final"] < 1e-6  # DF1: J = 0 leaves no offset


@pytest.mark.slow
def test_full_4x4_sweep_rho_trend(tmp_path):
    grid = _sweep(tmp_path, (0.1, 0.3, 0.5, 1.0), (1.0, 2.0, 3.0, 4.0))
    for delta in (1.0, 2.0, 3.0, 4.0):
        idx = [grid[(rho, delta)]["hinf_index"] for rho in (0.1, 0.3, 0.5, 1.0)]
        assert idx == sorted(idx), (delta, idx)
    for rho in (0.1, 0.3, 0.5, 1.0):
        phi = [grid[(rho, d)]["hinf"]["index_terms"]["phi_integral"] for d in (1, 2, 3, 4.0)]
        assert phi == sorted(phi, reverse=True), (rho, phi)
