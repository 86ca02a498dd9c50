"""The paper's Fig. 5 study through the campaign API: the H-infinity index (13) over the obstacle
charge rho and the sensing range delta, linear plant, on corners of the 4 x 4 grids of
docs/hinf.md ("The Fig. 5 sweep"):

* ``scenes/hinf_sweep_corridor.yaml`` (bulky obstacles, eq. 26; the diamond assembled, J = 0,
  the smooth cut-off): the index *and* its numerator int Phi dt grow with rho and with delta,
  the denominator being almost the same at every grid point: the paper's trend;
* ``scenes/hinf_sweep.yaml`` (example 1's point obstacles, the smooth cut-off): the index grows
  with rho and delta; with eq. (24)'s hard cut-off it falls with delta at rho = 1;
* with the applied reading of w (w as the controller applied it) the index falls with rho: the
  closed loop's output / input energy ratio does not scale with rho.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mjformation.campaign.grid import grid_specs
from mjformation.campaign.runner import run_campaign

SCENES = Path(__file__).resolve().parents[1] / "scenes"
RHOS = (0.1, 1.0)
DELTAS = (1.0, 4.0)


def _sweep(root: Path, rhos, deltas, extra=(), scene="hinf_sweep.yaml"
           ) -> dict[tuple[float, float], dict]:
    specs = grid_specs(str(SCENES / scene), {"hinf.rho": list(rhos), "hinf.delta": list(deltas)},
                       plants=["linear"], base_overrides=list(extra))
    result = run_campaign(specs, root, executor="serial", progress=False)
    assert not result.failures and len(result.records) == len(specs)
    out = {}
    for rec in result.records:
        tags = rec["spec"]["tags"]
        out[(float(tags["hinf.rho"]), float(tags["hinf.delta"]))] = rec["metrics"]
    return out


def _phi(m: dict) -> float:
    return m["hinf"]["index_terms"]["phi_integral"]


@pytest.fixture(scope="module")
def corner(tmp_path_factory) -> dict[tuple[float, float], dict]:
    return _sweep(tmp_path_factory.mktemp("hinf_sweep"), RHOS, DELTAS)


@pytest.fixture(scope="module")
def corridor(tmp_path_factory) -> dict[tuple[float, float], dict]:
    """rho 0.1 and 1 at delta 1, and rho 1 at delta 4 (an L of the corridor grid)."""
    root = tmp_path_factory.mktemp("hinf_corridor")
    out = _sweep(root, RHOS, (1.0,), scene="hinf_sweep_corridor.yaml")
    out.update(_sweep(root, (1.0,), (4.0,), scene="hinf_sweep_corridor.yaml"))
    return out


def test_corridor_index_and_disturbance_grow_with_rho_and_delta(corridor):
    weak, strong, far = corridor[(0.1, 1.0)], corridor[(1.0, 1.0)], corridor[(1.0, 4.0)]
    assert weak["hinf"]["index_reading"] == "exogenous"
    for lo, hi in ((weak, strong), (strong, far)):
        assert hi["hinf_index"] > 2.0 * lo["hinf_index"]
        assert _phi(hi) > 2.0 * _phi(lo)  # the numerator itself: the reaction disturbs more
    # the denominator barely moves (the symmetric corridor keeps the path): the trend is Phi's
    dens = [m["hinf"]["index_terms"]["denominator"] for m in (weak, strong, far)]
    assert max(dens) < 1.1 * min(dens)
    for m in corridor.values():
        assert m["termination"] == "completed"
        assert m["contacts"]["agent_obstacle"] == 0


def test_index_grows_with_rho_and_delta(corner):
    for delta in DELTAS:
        low, high = corner[(RHOS[0], delta)], corner[(RHOS[1], delta)]
        assert low["hinf_index"] == low["hinf"]["index"]  # the sweep's default metric
        assert high["hinf_index"] > 5.0 * low["hinf_index"], delta
        assert _phi(high) > 2.0 * _phi(low)
    for rho in RHOS:
        near, far = corner[(rho, DELTAS[0])], corner[(rho, DELTAS[1])]
        assert far["hinf_index"] > 1.2 * near["hinf_index"], rho
        # earlier avoidance: the formation stays farther from the obstacles
        assert far["min_obstacle_clearance"] > near["min_obstacle_clearance"]


def test_hard_cutoff_index_falls_with_delta_at_strong_charge(tmp_path):
    """Eq. (24)'s jump at delta (the documented difference): at rho = 1 the index falls."""
    hard = _sweep(tmp_path, (1.0,), DELTAS, extra=["hinf.cutoff=hard"])
    assert hard[(1.0, 4.0)]["hinf_index"] < hard[(1.0, 1.0)]["hinf_index"]
    assert _phi(hard[(1.0, 4.0)]) < _phi(hard[(1.0, 1.0)])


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
def test_full_4x4_sweeps_grow_with_rho_and_delta(tmp_path):
    grid = (0.1, 0.3, 0.5, 1.0), (1.0, 2.0, 3.0, 4.0)
    for scene, also_phi in (("hinf_sweep.yaml", False), ("hinf_sweep_corridor.yaml", True)):
        res = _sweep(tmp_path / scene, *grid, scene=scene)
        keys = ["hinf_index"] + (["phi"] if also_phi else [])
        for key in keys:
            val = {k: (_phi(m) if key == "phi" else m[key]) for k, m in res.items()}
            for delta in grid[1]:
                col = [val[(rho, delta)] for rho in grid[0]]
                assert col == sorted(col), (scene, key, delta, col)
            for rho in grid[0]:
                row = [val[(rho, delta)] for delta in grid[1]]
                assert row == sorted(row), (scene, key, rho, row)
