"""The thesis reference trajectories match the spec at the listed switch steps."""

import numpy as np
import pytest

from mjformation.core.config import FormationConfig
from mjformation.formation.reference import make_reference
from mjformation.formation.shapes import formation_width, offsets
from mjformation.scenario.load import load_scenario

from .conftest import SCENES


def thesis_centre(kind: str, t: int) -> np.ndarray:
    """c[t] by the spec's recursion c[1] = 0, c[s+1] = c[s] + v[s]."""
    c = np.zeros(2)
    for s in range(1, t):
        if kind == "straight":
            v = (0.2, 0.2)
        elif kind == "wave":
            v = (0.2, 0.6 * np.sin(s * np.pi / 20))
        else:
            a = 0.6 if ((s - 1) // 40) % 2 == 0 else 0.4
            v = (0.2, a * np.sin(s * np.pi / 20))
        c = c + v
    return c


@pytest.mark.parametrize("kind", ["straight", "wave", "shifting_wave"])
def test_centre_matches_thesis_recursion(kind):
    sc = load_scenario(SCENES / f"{kind}_none.yaml")
    ref = make_reference(sc)
    dt = sc.sim.control_period
    for t in (1, 2, 39, 40, 41, 80, 81, 120, 160, 200):
        k = t - 1  # our control step k samples thesis index t = k + 1
        np.testing.assert_allclose(ref.at_step(k, dt).centre, thesis_centre(kind, t), atol=1e-12)


def test_end_points_from_spec():
    for kind, end in (("straight", (39.8, 39.8)), ("wave", (39.8, 0.0)),
                      ("shifting_wave", (39.8, 0.0))):
        sc = load_scenario(SCENES / f"{kind}_none.yaml")
        ref = make_reference(sc)
        np.testing.assert_allclose(ref.at_step(199, 0.5).centre, end, atol=1e-9)


def test_velocity_is_true_derivative_with_time_unit():
    sc = load_scenario(SCENES / "wave_none.yaml")
    ref = make_reference(sc)
    s = ref.at_step(9, 0.5)  # thesis t = 10: v = (0.2, 0.6 sin(pi/2)) per step of 0.5 s
    np.testing.assert_allclose(s.centre_velocity, np.array([0.2, 0.6]) / 0.5, atol=1e-12)
    # and the per-step velocity times the time unit reproduces the thesis' v
    np.testing.assert_allclose(s.velocities[0] * 0.5, [0.2, 0.6], atol=1e-12)


def test_shifting_wave_slot_shifts():
    sc = load_scenario(SCENES / "shifting_wave_none.yaml")
    ref = make_reference(sc)
    slots = offsets(sc.formation, 5, 2)
    for t, shift in ((1, 1), (39, 1), (40, 0), (79, 0), (80, 1), (119, 1), (120, 0), (159, 0),
                     (160, 1), (200, 1)):
        got = ref.at_step(t - 1, 0.5).offsets
        np.testing.assert_allclose(got, slots[(np.arange(5) + shift) % 5], atol=1e-12,
                                   err_msg=f"thesis step {t}")


def test_circle_slots_at_72_degrees():
    offs = offsets(FormationConfig(shape="circle", radius=8.0), 5, 2)
    ang = np.rad2deg(np.arctan2(offs[:, 1], offs[:, 0])) % 360
    np.testing.assert_allclose(ang, [0, 72, 144, 216, 288], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(offs, axis=1), 8.0)


def test_shapes_centred_and_widths():
    for shape in ("circle", "square", "grid", "line"):
        offs = offsets(FormationConfig(shape=shape, radius=2.0, spacing=1.0), 4, 2)
        np.testing.assert_allclose(offs.mean(axis=0), 0.0, atol=1e-12)
    line = offsets(FormationConfig(shape="line", spacing=1.0, axis=(1.0, 0.0)), 4, 2)
    assert formation_width(line, np.array([1.0, 0.0])) == pytest.approx(0.0)
    assert formation_width(line, np.array([0.0, 1.0])) == pytest.approx(3.0)
