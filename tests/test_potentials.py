"""The H-infinity potentials: phi of eq. (6) with constraint (5), and the obstacle-avoiding
functions (25)-(26): field = -grad potential, cut-off at delta, quadrature convergence."""

from __future__ import annotations

import numpy as np
import pytest

from mjformation.controllers.potentials import (
    ChargeSet,
    ObstacleField,
    PhiParams,
    charge_field,
    constraint5,
    pair_gain_bound,
    phi,
    phi_dr2,
    point_field,
    point_potential,
)
from mjformation.geometry.box import Box
from mjformation.geometry.point import PointObstacle
from mjformation.geometry.sphere import Sphere

PAPER = PhiParams(S_a=8.1, L_a=0.31, S_r=0.69, L_r=0.3)


# ----------------------------------------------------------------------------- phi
def test_paper_values_satisfy_constraint5():
    assert constraint5(PAPER) == ""
    assert PAPER.a == pytest.approx(8.1 / 0.31**2)  # 84.29 1/s
    assert PAPER.b == pytest.approx(0.69 / 0.3**2)  # 7.667 1/s
    r2 = np.linspace(0.0, 4.0, 20001) ** 2
    f = phi(r2, PAPER)
    assert f[0] == pytest.approx(PAPER.a - PAPER.b)  # 76.62, the maximum
    assert np.all(f > 0) and f.max() == f[0]


def test_constraint5_iff_phi_positive_everywhere():
    """phi > 0 for all e  <=>  L_a > L_r and S_a/L_a^2 > S_r/L_r^2 (random parameters)."""
    rng = np.random.default_rng(0)
    r2 = np.concatenate([np.linspace(0.0, 30.0, 6001) ** 2, [1e8]])
    agree = 0
    for _ in range(400):
        S_a, S_r = rng.uniform(0.05, 10.0, 2)
        L_a, L_r = rng.uniform(0.1, 3.0, 2)
        p = PhiParams(S_a, L_a, S_r, L_r)
        # skip near-degenerate draws where a grid cannot decide
        if abs(p.a - p.b) < 1e-3 * p.a or abs(L_a - L_r) < 1e-2:
            continue
        # sign(phi) = sign(log of the attraction - log of the repulsion): no underflow far out
        g = (np.log(p.a) - r2 / L_a**2) - (np.log(p.b) - r2 / L_r**2)
        positive = bool(np.all(g > 0))
        np.testing.assert_array_equal(np.sign(phi(r2[:50], p)), np.sign(g[:50]))
        assert (constraint5(p) == "") == positive, p
        agree += 1
    assert agree > 300


def test_constraint5_messages():
    assert "L_a > L_r" in constraint5(PhiParams(1.0, 0.3, 0.01, 0.5))
    assert "phi(e) < 0 for |e| >" in constraint5(PhiParams(1.0, 0.3, 0.01, 0.5))
    assert "S_a/L_a^2 > S_r/L_r^2" in constraint5(PhiParams(0.5, 1.0, 0.69, 0.3))


def test_third_term_adds_a_positive_time_varying_weight():
    p = PhiParams(8.1, 0.31, 0.69, 0.3, S_t=0.5, xi=0.2, s=0.1)
    r2 = np.linspace(0.0, 25.0, 101)
    for t in (0.0, 5.0):
        c = 0.2 * t + 0.1
        np.testing.assert_allclose(phi(r2, p, t) - phi(r2, PAPER, t),
                                   0.5 * c * np.exp(-c * r2))
    assert constraint5(p) == ""


def test_phi_derivative_and_pair_gain_bound():
    p = PhiParams(8.1, 0.31, 0.69, 0.3, S_t=0.3, xi=0.1, s=2.0)
    r2 = np.linspace(0.01, 1.0, 50)
    h = 1e-6
    np.testing.assert_allclose(phi_dr2(r2, p, 1.0), (phi(r2 + h, p, 1.0) - phi(r2 - h, p, 1.0))
                               / (2 * h), rtol=1e-6, atol=1e-6)
    # the bound dominates the spectral radius of the Jacobian of phi(e) e at random e
    rng = np.random.default_rng(1)
    g = pair_gain_bound(PAPER)
    for e in rng.normal(0.0, 0.3, (200, 2)):
        J = np.zeros((2, 2))
        for k in range(2):
            d = np.zeros(2)
            d[k] = 1e-7
            J[:, k] = (phi((e + d) @ (e + d), PAPER) * (e + d)
                       - phi((e - d) @ (e - d), PAPER) * (e - d)) / 2e-7
        assert np.abs(np.linalg.eigvals(J)).max() <= g * (1 + 1e-6)
    assert g == pytest.approx(PAPER.a - PAPER.b, rel=1e-3)  # at e = 0 for the paper's values


# ----------------------------------------------------------------------------- point form
def _fd_grad(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    g = np.zeros_like(x)
    for k in range(x.shape[1]):
        d = np.zeros_like(x)
        d[:, k] = h
        g[:, k] = (fun(x + d) - fun(x - d)) / (2 * h)
    return g


def _explicit_sum(x, s, rho, delta, smooth=False):
    """Eq. (25) term by term (times the taper (1 - (r/delta)^2)^2 when ``smooth``)."""
    ref = np.zeros_like(x)
    for i, xi in enumerate(x):
        for sl in s:
            r = np.linalg.norm(xi - sl)
            if r < delta:
                taper = (1.0 - (r / delta) ** 2) ** 2 if smooth else 1.0
                ref[i] += rho * taper * (xi - sl) / r**3
    return ref


@pytest.mark.parametrize("dim", [2, 3])
def test_point_field_is_negative_gradient_and_cut_at_delta(dim):
    rng = np.random.default_rng(dim)
    s = rng.normal(0.0, 1.0, (3, dim))
    x = rng.normal(0.0, 1.5, (40, dim))
    rho, delta = 0.5, 2.0
    d = np.linalg.norm(x[:, None] - s[None], axis=-1)
    keep = np.all(np.abs(d - delta) > 1e-3, axis=1) & np.all(d > 0.1, axis=1)
    x = x[keep]
    w = point_field(x, s, rho, delta)
    np.testing.assert_allclose(w, -_fd_grad(lambda y: point_potential(y, s, rho, delta), x),
                               rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(w, _explicit_sum(x, s, rho, delta), rtol=1e-10, atol=1e-12)
    far = s[0] + np.full(dim, 10.0)
    assert np.all(point_field(far[None], s, rho, delta) == 0.0)


@pytest.mark.parametrize("cutoff", ["hard", "smooth"])
def test_chargeset_matches_reference_kernel(cutoff):
    rng = np.random.default_rng(3)
    pts = rng.normal(0.0, 1.0, (500, 3))
    q = rng.uniform(0.0, 1.0, 500)
    x = rng.normal(0.0, 2.0, (7, 3))
    for delta in (0.5, 2.0, 50.0):
        np.testing.assert_allclose(ChargeSet(pts, q, cutoff=cutoff).field(x, delta),
                                   charge_field(x, pts, q, delta, cutoff), rtol=1e-9,
                                   atol=1e-12)
    moved = ChargeSet(pts, q, cutoff=cutoff).translated(np.array([0.3, -1.0, 2.0]))
    np.testing.assert_allclose(moved.field(x, 2.0),
                               charge_field(x, pts + [0.3, -1.0, 2.0], q, 2.0, cutoff),
                               rtol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_smooth_cutoff_is_a_c1_potential_field(dim):
    """cutoff smooth: w = -grad P (finite differences), w and P go to 0 continuously at delta
    (no jump, unlike eq. 24), zero beyond, and the Newtonian kernel near the obstacle."""
    rng = np.random.default_rng(10 + dim)
    s = rng.normal(0.0, 1.0, (3, dim))
    x = rng.normal(0.0, 1.5, (40, dim))
    rho, delta = 0.5, 2.0
    d = np.linalg.norm(x[:, None] - s[None], axis=-1)
    x = x[np.all(np.abs(d - delta) > 1e-3, axis=1) & np.all(d > 0.1, axis=1)]
    w = point_field(x, s, rho, delta, cutoff="smooth")
    np.testing.assert_allclose(
        w, -_fd_grad(lambda y: point_potential(y, s, rho, delta, cutoff="smooth"), x),
        rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(w, _explicit_sum(x, s, rho, delta, smooth=True), rtol=1e-10,
                               atol=1e-12)
    # approaching delta from inside: field and potential -> 0 (hard: the field jumps)
    centre = np.zeros((1, dim))
    u = np.zeros(dim)
    u[0] = 1.0
    for eps in (1e-2, 1e-3):
        xin = (delta - eps) * u[None]
        assert np.linalg.norm(point_field(xin, centre, rho, delta, cutoff="smooth")) < \
            20 * rho * eps**2 / delta**4
        assert 0.0 < point_potential(xin, centre, rho, delta, cutoff="smooth")[0] < \
            2 * rho * eps**3 / delta**4  # P ~ (4/3) rho eps^3 / delta^4
        assert np.linalg.norm(point_field(xin, centre, rho, delta)) > 0.9 * rho / delta**2
    assert np.all(point_field((delta + 1e-3) * u[None], centre, rho, delta, "smooth") == 0.0)
    # near the obstacle the taper is 1 - O((r / delta)^2): Newtonian
    near = 0.01 * u[None]
    np.testing.assert_allclose(point_field(near, centre, rho, delta, "smooth"),
                               point_field(near, centre, rho, delta), rtol=1e-4)


def test_obstacle_field_smooth_is_the_negative_gradient():
    box = _box2d()
    f = ObstacleField([box], 0.5, 1.0, n_points=500, radius=0.1, cutoff="smooth")
    y = np.array([[2.2, 0.4], [0.5, 0.9], [-0.9, -0.2]])
    np.testing.assert_allclose(f.field(y), -_fd_grad(f.potential, y), rtol=1e-5, atol=1e-8)
    with pytest.raises(ValueError, match="cutoff"):
        ObstacleField([box], 0.5, 1.0, cutoff="soft")


# ----------------------------------------------------------------------------- surface form
def _box2d() -> Box:
    return Box("b", [0.5, -0.2], [1.0, 0.6], euler_deg=[0.0, 0.0, 20.0])


@pytest.mark.parametrize("obstacle", [_box2d(), Box("b3", [0.0, 0.0, 0.5], [0.8, 0.5, 0.4],
                                                     euler_deg=[10.0, 0.0, 30.0]),
                                      Sphere("s", [0.0, 0.0, 0.0], 0.7)])
def test_surface_field_is_negative_gradient(obstacle):
    f = ObstacleField([obstacle], rho=0.5, delta=2.5, n_points=800)
    rng = np.random.default_rng(4)
    dim = obstacle.dim
    x = obstacle.center + rng.normal(0.0, 1.5, (200, dim))
    pts = f._sets[0].points
    dist = np.linalg.norm(x[:, None] - pts[None], axis=-1)
    # away from the surface (quadrature points) and from the cut-off sphere around each point
    keep = (obstacle.signed_distance(x) > 0.3) & np.all(np.abs(dist - 2.5) > 1e-3, axis=1)
    x = x[keep][:25]
    assert len(x) >= 10
    np.testing.assert_allclose(f.field(x), -_fd_grad(f.potential, x), rtol=1e-5, atol=1e-7)


def test_field_is_zero_beyond_delta():
    box = _box2d()
    f = ObstacleField([box], rho=0.5, delta=1.0, n_points=500)
    far = np.array([[5.0, 5.0], [-3.0, 0.0]])
    assert np.all(f.field(far) == 0.0)
    assert np.all(f.potential(far) == 0.0)
    near = np.array([[0.5, 0.8]])
    assert np.linalg.norm(f.field(near)) > 0


def test_sphere_quadrature_converges_to_point_charge():
    """A uniformly charged sphere acts outside like the charge rho at its centre (Gauss)."""
    c = np.array([0.3, -0.2, 1.0])
    sph = Sphere("s", c, 0.8)
    rng = np.random.default_rng(5)
    u = rng.normal(size=(20, 3))
    x = c + (1.2 + rng.uniform(0, 1.0, (20, 1))) * u / np.linalg.norm(u, axis=1, keepdims=True)
    exact = point_field(x, c[None], 0.5, 100.0)
    errs = []
    for n in (50, 200, 800, 3200):
        w = ObstacleField([sph], 0.5, 100.0, n_points=n, radius=0.0).field(x)
        errs.append(np.abs(w - exact).max() / np.abs(exact).max())
    assert all(b < a for a, b in zip(errs[:-1], errs[1:], strict=True)), errs
    assert errs[-1] < 1e-3, errs


def _segment_field(x: np.ndarray, a: np.ndarray, b: np.ndarray, lam: float) -> np.ndarray:
    """Exact integral over the 2-D segment a -> b of lam (x - beta) / |x - beta|^3 ds."""
    L = np.linalg.norm(b - a)
    t = (b - a) / L
    n = np.array([-t[1], t[0]])
    rel = x - a
    s0 = rel @ t  # along the segment
    h = rel @ n  # signed perpendicular offset
    u1, u2 = -s0, L - s0  # beta = a + s t, u = s - s0
    r1, r2 = np.sqrt(h * h + u1 * u1), np.sqrt(h * h + u2 * u2)
    along = 1.0 / r2 - 1.0 / r1  # int -u / r^3 du
    perp = (u2 / r2 - u1 / r1) / h  # int h / r^3 du
    return lam * (along[:, None] * t + perp[:, None] * n)


def test_rectangle_quadrature_converges_to_exact_line_integral():
    box = _box2d()
    R = box.rotation
    h = box.half_sizes
    corners = box.center + np.array([[-h[0], -h[1]], [h[0], -h[1]], [h[0], h[1]],
                                     [-h[0], h[1]]]) @ R.T
    perimeter = 4.0 * (h[0] + h[1])
    rho = 0.5
    rng = np.random.default_rng(6)
    x = box.center + rng.uniform(-2.5, 2.5, (300, 2))
    x = x[box.signed_distance(x) > 0.2][:30]
    exact = sum(_segment_field(x, corners[k], corners[(k + 1) % 4], rho / perimeter)
                for k in range(4))
    errs = []
    for n in (40, 160, 640, 2560):
        w = ObstacleField([box], rho, 100.0, n_points=n, radius=0.0).field(x)
        errs.append(np.abs(w - exact).max() / np.abs(exact).max())
    assert all(b < a for a, b in zip(errs[:-1], errs[1:], strict=True)), errs
    assert errs[-1] < 1e-3, errs


def test_box3d_quadrature_converges_to_fine_reference():
    box = Box("b", [0.0, 0.0, 0.0], [0.6, 0.4, 0.3], euler_deg=[0.0, 15.0, 40.0])
    rng = np.random.default_rng(7)
    x = rng.uniform(-1.5, 1.5, (200, 3))
    x = x[box.signed_distance(x) > 0.3][:15]
    ref = ObstacleField([box], 0.5, 100.0, n_points=60000, radius=0.0).field(x)
    errs = [np.abs(ObstacleField([box], 0.5, 100.0, n_points=n, radius=0.0).field(x) - ref)
            .max() / np.abs(ref).max() for n in (100, 400, 1600)]
    assert all(b < a for a, b in zip(errs[:-1], errs[1:], strict=True)), errs
    assert errs[-1] < 5e-3, errs


# ----------------------------------------------------------------------------- ObstacleField
def test_models_point_and_auto():
    pt = PointObstacle("p", [1.0, 2.0])
    box = _box2d()
    x = np.array([[0.0, 1.0], [2.5, 1.5]])
    auto = ObstacleField([pt, box], 0.5, 3.0, model="auto", n_points=400)
    assert auto.point_names == ["p"] and [s.name for s in auto.surfaces] == ["b"]
    expect = point_field(x, np.array([[1.0, 2.0]]), 0.5, 3.0) + \
        ObstacleField([box], 0.5, 3.0, n_points=400).field(x)
    np.testing.assert_allclose(auto.field(x), expect)
    as_points = ObstacleField([pt, box], 0.5, 3.0, model="point")
    np.testing.assert_allclose(as_points.field(x), point_field(
        x, np.array([[1.0, 2.0], box.center]), 0.5, 3.0))
    # a zero-radius point obstacle has no boundary measure: "surface" falls back to eq. (25)
    surf = ObstacleField([pt], 0.5, 3.0, model="surface")
    assert surf.point_names == ["p"]


def test_agent_radius_keeps_the_body_off_the_boundary():
    """With an agent radius r the kernel distance is |x - beta| - r: infinite where the ball
    touches the boundary (corners too), still -grad of its potential, and eq. (26) for r = 0."""
    box = _box2d()
    f = ObstacleField([box], 0.5, 3.0, n_points=4000, radius=0.15)
    g = ObstacleField([box], 0.5, 3.0, n_points=4000, radius=0.0)
    assert f.surfaces[0].radius == pytest.approx(0.15)
    rng = np.random.default_rng(9)
    x = box.center + rng.uniform(-2.0, 2.0, (400, 2))
    x = x[box.signed_distance(x) > 0.3][:20]
    np.testing.assert_allclose(f.field(x), -_fd_grad(f.potential, x), rtol=1e-5, atol=1e-7)
    assert np.all(f.potential(x) > g.potential(x))
    # along the diagonal out of a corner, the potential blows up at the grown boundary
    R, h = box.rotation, box.half_sizes
    corner = box.center + R @ h
    out = R @ (h / np.linalg.norm(h))
    p_near = lambda gap: (corner + (0.15 + gap) * out)[None]  # noqa: E731
    gaps = [0.3, 0.1, 0.01, 1e-3]
    pot = [f.potential(p_near(gp))[0] for gp in gaps]
    mag = [np.linalg.norm(f.field(p_near(gp))) for gp in gaps]
    # grows like log(1 / gap) at a corner
    assert all(b > a for a, b in zip(pot[:-1], pot[1:], strict=True))
    assert mag[-1] > 100 * mag[0]  # and the field like 1 / gap
    # the margin is added
    m = ObstacleField([Box("m", [0.0, 0.0], [0.5, 0.5], margin=0.1)], 0.5, 3.0, radius=0.15)
    assert m.surfaces[0].radius == pytest.approx(0.25)


def test_moving_obstacles_translate_their_points():
    box = Box("b", [0.0, 0.0], [0.5, 0.3], velocity=[1.0, 0.0])
    f = ObstacleField([box], 0.5, 2.0, n_points=400)
    x = np.array([[2.0, 0.5], [1.2, -0.7]])
    moved = box.translated(np.array([1.0, 0.2]))
    fresh = ObstacleField([moved], 0.5, 2.0, n_points=400)
    np.testing.assert_allclose(f.field(x, [moved]), fresh.field(x), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(f.potential(x, [moved]), fresh.potential(x), rtol=1e-12)
    np.testing.assert_allclose(f.field(x, [box]), f.field(x))  # same object: not moved
    pt = PointObstacle("p", [0.0, 0.0])
    g = ObstacleField([pt], 0.5, 3.0)
    np.testing.assert_allclose(g.field(x, [PointObstacle("p", [1.0, 1.0])]),
                               point_field(x, np.array([[1.0, 1.0]]), 0.5, 3.0))


def test_broad_phase_matches_dense():
    boxes = [Box(f"b{k}", [3.0 * k, 0.0], [0.5, 0.4]) for k in range(4)]
    rng = np.random.default_rng(8)
    x = rng.uniform([-2.0, -3.0], [12.0, 3.0], (300, 2))
    x = x[np.min([b.signed_distance(x) for b in boxes], axis=0) > 0.05]
    f = ObstacleField(boxes, 0.5, 1.5, n_points=500)
    dense = f.field(x)
    f.dense_limit = 1000  # force the per-obstacle broad phase
    np.testing.assert_allclose(f.field(x), dense, rtol=1e-10, atol=1e-12)
