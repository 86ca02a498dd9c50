"""The compiled active-set solve (mjformation.qp.active_set): its answers are the QP's
minimiser (KKT conditions, a 1e-10 OSQP solve), and its failures are reported, not returned."""

import numpy as np
import pytest
import scipy.sparse as sp

from mjformation.qp.active_set import DEPENDENT, MAX_PASSES, SOLVED, ActiveSetQp
from mjformation.qp.osqp import OsqpQp, osqp_settings

INF = np.inf


def tight(P: np.ndarray, g, A: np.ndarray, l, u) -> np.ndarray:
    qp = OsqpQp(sp.triu(sp.csc_matrix(P), format="csc"), g, sp.csc_matrix(A), l, u,
                osqp_settings(eps_abs=1e-10, eps_rel=1e-10, max_iter=200000))
    sol = qp.solve()
    assert sol.trusted
    return sol.x


def random_qp(rng, n: int, m: int, dense: bool):
    """min 1/2 z'Hz + g'z s.t. l <= A z <= u: H diagonal or dense SPD, one box row per
    variable and m general rows, some two-sided, feasible at z = 0."""
    if dense:
        Q = rng.normal(size=(n, n))
        H = Q @ Q.T + n * np.eye(n)
    else:
        H = np.diag(rng.uniform(0.5, 3.0, n))
    g = rng.normal(scale=3.0, size=n)
    G = rng.normal(size=(m, n))
    A = np.vstack([np.eye(n), G])
    l = np.concatenate([-np.ones(n), -rng.uniform(0.1, 1.0, m)])
    u = np.concatenate([np.ones(n), np.where(rng.random(m) < 0.3, rng.uniform(0.1, 1.0, m), INF)])
    return H, g, A, l, u


def coo(A: np.ndarray):
    r, c = np.nonzero(A)
    return r, c, A[r, c]


def check_kkt(A, H, g, l, u, z, y, tol=1e-7):
    az = A @ z
    assert np.all(az >= l - tol) and np.all(az <= u + tol)
    # OSQP's convention: y <= 0 on l-active rows, >= 0 on u-active ones, 0 on inactive ones
    assert np.all(y[az > l + 1e-6] >= -tol) and np.all(y[az < u - 1e-6] <= tol)
    np.testing.assert_allclose(H @ z + g + A.T @ y, 0.0, atol=1e-8 * max(1.0, np.abs(y).max()))


@pytest.mark.parametrize("dense", [False, True])
def test_random_qps_match_osqp(dense):
    """From OSQP's optimal active set: one pass, flagged, the minimiser. From an empty guess
    (the iteration may cycle on such QPs: then it says so, MAX_PASSES): every SOLVED answer is
    the minimiser too, with its violation as stated."""
    rng = np.random.default_rng(7)
    from_empty = 0
    for _ in range(40):
        n, m = int(rng.integers(2, 8)), int(rng.integers(1, 10))
        H, g, A, l, u = random_qp(rng, n, m, dense)
        r, c, v = coo(A)
        Hinv = np.linalg.inv(H)
        qp = ActiveSetQp(r, c, A.shape, 0, Hinv if dense else np.diag(Hinv),
                         H if dense else np.diag(H))
        z_ref = tight(H, g, A, l, u)
        az = A @ z_ref
        lo, hi = np.abs(az - l) < 1e-7, np.abs(az - u) < 1e-7
        if np.linalg.matrix_rank(A[lo | hi]) < (lo | hi).sum():
            continue  # (a degenerate vertex: more active rows than variables)
        res = qp.solve(v, g, l, u, hi.astype(float) - lo)
        assert res.status == SOLVED and res.passes == 1 and res.first
        np.testing.assert_allclose(res.z, z_ref, atol=1e-6)
        check_kkt(A, H, g, l, u, res.z, res.y)
        res = qp.solve(v, g, l, u, np.zeros(len(l)), max_passes=30)
        assert res.status in (SOLVED, MAX_PASSES, DEPENDENT)
        if res.status == SOLVED:
            from_empty += 1
            assert res.first == (res.passes == 1)
            np.testing.assert_allclose(res.z, z_ref, atol=1e-6)
            check_kkt(A, H, g, l, u, res.z, res.y)
            az = A @ res.z
            assert res.violation == pytest.approx(
                max(0.0, np.max(np.maximum(l - az, az - u))), abs=1e-12)
        else:
            assert res.violation == INF
    assert from_empty >= 15


def test_a_dependent_active_set_is_reported():
    """Two copies of one row both held: the KKT matrix is singular; status DEPENDENT, never
    NaN."""
    g = np.array([-3.0, 0.0])
    A = np.array([[1.0, 0.0], [1.0, 0.0]])
    l, u = np.array([-INF, -INF]), np.array([1.0, 1.0])
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(2), np.ones(2))
    res = qp.solve(v, g, l, u, np.ones(2))  # (both u-active)
    assert res.status == DEPENDENT and np.all(np.isfinite(res.z))


def test_twins_are_never_held_together():
    """Rows 0 and 1 are parallel (coefficients 1 and 3 on z_0): from an empty guess both are
    violated; only the binding one (l / c larger) is added, and the answer is OSQP's."""
    H, g = np.eye(2), np.array([2.0, -1.0])  # unconstrained z_0 = -2
    A = np.array([[1.0, 0.0], [3.0, 0.0], [0.0, 1.0]])
    l, u = np.array([-0.5, -0.9, -INF]), np.array([INF, INF, 0.5])
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(2), np.ones(2),
                     twins=(np.array([0]), np.array([1]), 1.0, 3.0))
    res = qp.solve(v, g, l, u, np.zeros(3))
    assert res.status == SOLVED
    assert not (res.y[0] < 0 and res.y[1] < 0)
    np.testing.assert_allclose(res.z, [-0.3, 0.5], atol=1e-12)  # -0.9 / 3 > -0.5 binds
    np.testing.assert_allclose(res.z, tight(H, g, A, l, u), atol=1e-6)


def test_a_pass_limit_is_reported():
    rng = np.random.default_rng(3)
    H, g, A, l, u = random_qp(rng, 6, 8, False)
    g *= 20.0  # far outside the box: many rows to add
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, 1.0 / np.diag(H), np.diag(H))
    res = qp.solve(v, g, l, u, np.zeros(len(l)), max_passes=1)
    assert res.status == MAX_PASSES


@pytest.mark.parametrize("crossing", [True, False])
def test_plane_offsets(crossing):
    """z = [a0, a1, b0, b1, mu]: a separating plane at x = -mu between a's two points
    (-mu - a_j >= 1/4) and b's (mu + b_j >= 1/4); mu has no cost. Crossing costs (a wants +1,
    b wants -1) hold mu in the active rows (solved by the KKT system with C_mu: the plane at 0,
    a = -1/4, b = 1/4); otherwise no row is active and mu goes midway into its interval."""
    s = 1.0 if crossing else -1.0
    Hw = np.eye(4)
    g = np.array([-s, -s, s, s, 0.0])
    A = np.array([[-1.0, 0, 0, 0, -1.0], [0, -1.0, 0, 0, -1.0],
                  [0, 0, 1.0, 0, 1.0], [0, 0, 0, 1.0, 1.0]])
    l, u = np.full(4, 0.25), np.full(4, INF)
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(4), np.ones(4), mu_rows=np.array([[0, 1, 2, 3]]),
                     mu_coef=np.array([[-1.0, -1.0, 1.0, 1.0]]), mu_col0=4)
    res = qp.solve(v, g, l, u, np.zeros(4))
    assert res.status == SOLVED and res.violation <= 1e-12
    H = np.zeros((5, 5))
    H[:4, :4] = Hw
    check_kkt(A, H, g, l, u, res.z, res.y)
    if crossing:
        np.testing.assert_allclose(res.z, [-0.25, -0.25, 0.25, 0.25, 0.0], atol=1e-12)
    else:
        np.testing.assert_allclose(res.z[:4], [-1.0, -1.0, 1.0, 1.0], atol=1e-12)
        assert res.z[4] == pytest.approx(0.0) and np.all(res.y == 0.0)  # midway in [-3/4, 3/4]


def test_a_nan_row_is_never_solved():
    """A NaN entry in a row the guess does not hold (e.g. from a broken geometry query): the
    answer is not trusted (no SOLVED with the row ignored)."""
    g = np.array([-1.0, 0.0])
    A = np.array([[1.0, 0.0], [0.0, np.nan]])
    l, u = np.array([-INF, -1.0]), np.array([0.5, 1.0])
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(2), np.ones(2))
    res = qp.solve(v, g, l, u, np.array([1.0, 0.0]))
    assert res.status != SOLVED and res.violation == INF
    # a NaN bound (max() in the kernel would drop it) and a NaN cost
    A = np.eye(2)
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(2), np.ones(2))
    res = qp.solve(v, np.array([-5.0, 0.0]), np.full(2, -INF), np.array([0.5, np.nan]),
                   np.array([1.0, 0.0]))
    assert res.status != SOLVED
    res = qp.solve(v, np.array([-5.0, np.nan]), np.full(2, -INF), np.full(2, 0.5),
                   np.array([1.0, 1.0]))
    assert res.status != SOLVED


def test_guess_rows_with_infinite_bounds_are_not_held():
    """A row the multipliers mark whose bound is now infinite (an emptied slot) is left out:
    the answer is the unconstrained minimiser, in one pass."""
    H, g = np.eye(2), np.array([-1.0, 2.0])
    A = np.eye(2)
    l, u = np.array([-INF, -INF]), np.array([INF, 5.0])
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(2), np.ones(2))
    res = qp.solve(v, g, l, u, np.array([1.0, 0.0]))  # row 0 "u-active", but u_0 = inf
    assert res.status == SOLVED and res.passes == 1 and res.first
    np.testing.assert_allclose(res.z, [1.0, -2.0], atol=1e-15)
    check_kkt(A, H, g, l, u, res.z, res.y)


def test_a_multiplier_cap_makes_the_set_dependent():
    """cap_scale bounds |lam| by cap_scale max(1, |g|): a solve above it is 'dependent'
    (the controllers' rule for a nearly singular set), below it the same solve is kept."""
    g = np.array([-100.0])
    A = np.array([[1.0]])
    l, u = np.array([-INF]), np.array([0.0])
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(1), np.ones(1))
    assert qp.solve(v, g, l, u, np.ones(1), cap_scale=0.5).status == DEPENDENT  # lam 100
    res = qp.solve(v, g, l, u, np.ones(1), cap_scale=2.0)
    assert res.status == SOLVED and res.y[0] == pytest.approx(100.0)


def test_a_held_twin_is_released_for_the_binding_one():
    """The guess holds twin row 0 (coefficient 1); row 1 (coefficient 3, parallel) is then
    violated and binds harder (l / c larger): row 0 is released, row 1 held, never both."""
    H, g = np.eye(2), np.array([2.0, -1.0])
    A = np.array([[1.0, 0.0], [3.0, 0.0], [0.0, 1.0]])
    l, u = np.array([-0.5, -0.9, -INF]), np.array([INF, INF, 0.5])
    r, c, v = coo(A)
    qp = ActiveSetQp(r, c, A.shape, 0, np.ones(2), np.ones(2),
                     twins=(np.array([0]), np.array([1]), 1.0, 3.0))
    res = qp.solve(v, g, l, u, np.array([-1.0, 0.0, 0.0]))  # row 0 l-active
    assert res.status == SOLVED and res.passes > 1 and not res.first
    assert res.y[0] == 0.0 and res.y[1] < 0.0
    np.testing.assert_allclose(res.z, tight(H, g, A, l, u), atol=1e-6)
