"""Tests of the clamped uniform cubic B-spline (seed 000, eq. 1 and Appendix B)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BSpline

from control import bspline as bs
from control.errors import ParameterError, ShapeError

N_VALUES = (4, 5, 6, 8, 13)
RNG = np.random.default_rng(0)


def _params_and_points(n: int, seed: int = 1) -> tuple[bs.BSplineParams, np.ndarray]:
    rng = np.random.default_rng(seed)
    return bs.BSplineParams(n), rng.normal(scale=0.3, size=(n, 3))


def _samples(params: bs.BSplineParams, count: int = 200, seed: int = 2) -> np.ndarray:
    """Both ends, every knot, points just beside the interior knots, and random samples."""
    rng = np.random.default_rng(seed)
    interior = params.knots[4 : params.n_control_points]
    return np.concatenate([[0.0, 1.0], interior, interior - 1e-12, interior + 1e-12, rng.uniform(0.0, 1.0, count)])


def _away_from_knots(params: bs.BSplineParams, u: np.ndarray, margin: float) -> np.ndarray:
    d = np.min(np.abs(u[:, None] - params.knots[None, 3 : params.n_control_points + 1]), axis=1)
    return u[d > margin]


# --- parameters and knots ---------------------------------------------------------------------


def test_knot_vector_is_clamped_uniform() -> None:
    np.testing.assert_array_equal(bs.knot_vector(4), [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_allclose(bs.knot_vector(8), [0, 0, 0, 0, 0.2, 0.4, 0.6, 0.8, 1, 1, 1, 1], rtol=0, atol=1e-16)
    for n in N_VALUES:
        t = bs.knot_vector(n)
        assert t.shape == (n + 4,)
        assert np.all(np.diff(t) >= 0.0)
        np.testing.assert_array_equal(t[:4], 0.0)
        np.testing.assert_array_equal(t[-4:], 1.0)
        np.testing.assert_allclose(np.diff(t[3 : n + 1]), 1.0 / (n - 3), rtol=1e-12)


def test_params_validation_and_value_semantics() -> None:
    for bad in (3, 0, -5, 4.0, "8", True, None):
        with pytest.raises(ParameterError, match="n_control_points"):
            bs.BSplineParams(bad)  # type: ignore[arg-type]
    p = bs.BSplineParams(np.int64(8))  # type: ignore[arg-type]
    assert p.n_control_points == 8 and isinstance(p.n_control_points, int)
    assert p.degree == 3 and p.n_spans == 5
    assert p == bs.BSplineParams(8) and hash(p) == hash(bs.BSplineParams(8))
    assert p != bs.BSplineParams(9)
    with pytest.raises(ValueError):
        p.knots[4] = 0.5  # read-only
    with pytest.raises(AttributeError):
        p.n_control_points = 9  # type: ignore[misc]


def test_input_validation() -> None:
    params, X = _params_and_points(8)
    u = np.linspace(0.0, 1.0, 5)
    for bad_u in (np.array([0.5, 1.0 + 1e-15]), np.array([-1e-300]), np.array([np.nan]), np.array([np.inf])):
        with pytest.raises(ParameterError, match=r"\[0, 1\]"):
            bs.position(params, X, bad_u)
    with pytest.raises(ShapeError, match=r"\(S,\)"):
        bs.position(params, X, u[None])
    with pytest.raises(ShapeError, match=r"\(8, 3\)"):
        bs.position(params, X[:-1], u)
    with pytest.raises(ParameterError, match="order"):
        bs.design_matrix(params, u, order=3)
    with pytest.raises(ParameterError, match="u_current"):
        bs.first_free_control_point(params, 1.5)
    with pytest.raises(ParameterError, match="u_current"):
        bs.first_free_control_point(params, float("nan"))
    assert bs.position(params, X, np.zeros(0)).shape == (0, 3)


# --- span search ------------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
def test_find_span(n: int) -> None:
    params = bs.BSplineParams(n)
    t = params.knots
    u = _samples(params)
    k = bs.find_span(params, u)
    assert k.shape == u.shape and k.dtype.kind == "i"
    assert np.all((k >= 3) & (k <= n - 1))
    inside = u < 1.0
    assert np.all(t[k[inside]] <= u[inside]) and np.all(u[inside] < t[k[inside] + 1])
    assert bs.find_span(params, np.array([0.0]))[0] == 3
    assert bs.find_span(params, np.array([1.0]))[0] == n - 1
    # exactly at an interior knot t_k: span k (right-continuous); just below: span k − 1
    for kk in range(4, n):
        assert bs.find_span(params, np.array([t[kk]]))[0] == kk
        assert bs.find_span(params, np.array([np.nextafter(t[kk], 0.0)]))[0] == kk - 1


# --- basis functions --------------------------------------------------------------------------


@pytest.mark.parametrize("n", N_VALUES)
def test_agrees_with_scipy(n: int) -> None:
    params, X = _params_and_points(n)
    u = _samples(params)
    eye = BSpline(params.knots, np.eye(n), 3)
    curve = BSpline(params.knots, X, 3)
    np.testing.assert_allclose(
        bs.design_matrix(params, u), BSpline.design_matrix(u, params.knots, 3).toarray(), rtol=0, atol=2e-15
    )
    derivs = bs.position_derivatives(params, X, u, order=2)
    for nu in range(3):
        scale = float(n - 3) ** nu  # the ν-th derivative scales with (1/h)^ν
        ref_B = eye.derivative(nu)(u) if nu else eye(u)
        np.testing.assert_allclose(bs.design_matrix(params, u, nu), ref_B, rtol=0, atol=1e-14 * scale)
        ref_g = curve.derivative(nu)(u) if nu else curve(u)
        np.testing.assert_allclose(derivs[nu], ref_g, rtol=0, atol=1e-14 * scale)


@pytest.mark.parametrize("n", N_VALUES)
def test_de_boor_cox_reference_kernel(n: int) -> None:
    params = bs.BSplineParams(n)
    u = _samples(params)
    span = bs.find_span(params, u)
    ders = bs.de_boor_cox_derivatives(params.knots, span, u, 3)
    assert ders.shape == (4, u.size, 4)
    eye = BSpline(params.knots, np.eye(n), 3)
    cols = span[:, None] - 3 + np.arange(4)
    for nu in range(4):
        ref = (eye.derivative(nu)(u) if nu else eye(u))[np.arange(u.size)[:, None], cols]
        np.testing.assert_allclose(ders[nu], ref, rtol=0, atol=1e-13 * float(n - 3) ** nu)
    # the fast tabulated path equals the direct algorithm
    lb = bs.basis_functions(params, u, order=2)
    np.testing.assert_array_equal(lb.span, span)
    np.testing.assert_array_equal(lb.first, span - 3)
    for nu in range(3):
        np.testing.assert_allclose(lb.values[nu], ders[nu], rtol=0, atol=1e-13 * float(n - 3) ** nu)
    with pytest.raises(ParameterError):
        bs.de_boor_cox_derivatives(params.knots, span, u, 4)


@pytest.mark.parametrize("n", N_VALUES)
def test_partition_of_unity_and_non_negative(n: int) -> None:
    params = bs.BSplineParams(n)
    u = _samples(params)
    B = bs.design_matrix(params, u)
    np.testing.assert_allclose(B.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    assert B.min() >= 0.0  # exactly (Bernstein form with non-negative coefficients)
    assert B.max() <= 1.0 + 1e-15
    for nu in (1, 2):
        # Σ_i B_i ≡ 1, so the derivatives sum to 0
        np.testing.assert_allclose(bs.design_matrix(params, u, nu).sum(axis=1), 0.0, atol=1e-12 * float(n - 3) ** nu)
    assert np.count_nonzero(B, axis=1).max() <= 4


@pytest.mark.parametrize("n", N_VALUES)
def test_interpolates_end_points(n: int) -> None:
    params, X = _params_and_points(n)
    g = bs.position(params, X, np.array([0.0, 1.0]))
    np.testing.assert_allclose(g[0], X[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(g[1], X[-1], rtol=0, atol=1e-15)
    # clamped ends: the end tangents point along the end legs of the control polygon
    d = bs.position_derivatives(params, X, np.array([0.0, 1.0]), order=1)[1]
    # γ'(0) = 3 (x_1 − x_0)/(t_4 − t_1), γ'(1) = 3 (x_{n−1} − x_{n−2})/(t_{n+2} − t_{n−1}), both spans h
    h = 1.0 / (n - 3)
    np.testing.assert_allclose(d[0], 3.0 / h * (X[1] - X[0]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d[1], 3.0 / h * (X[-1] - X[-2]), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", N_VALUES)
def test_design_matrix_times_points_equals_evaluation(n: int) -> None:
    params, X = _params_and_points(n)
    u = _samples(params)
    derivs = bs.position_derivatives(params, X, u, order=2)
    np.testing.assert_array_equal(bs.position(params, X, u), derivs[0])
    for nu in range(3):
        np.testing.assert_allclose(bs.design_matrix(params, u, nu) @ X, derivs[nu], rtol=0, atol=1e-13 * (n - 3) ** nu)


@pytest.mark.parametrize("n", (5, 8, 13))
def test_second_derivative_is_continuous_across_knots(n: int) -> None:
    params, X = _params_and_points(n)
    eps = 1e-10
    jumps_3rd = []
    for tk in params.knots[4:n]:
        left, right = bs.position_derivatives(params, X, np.array([tk - eps, tk + eps]), order=2).transpose(1, 0, 2)
        scale = np.abs(bs.position_derivatives(params, X, np.linspace(0, 1, 101), order=2)).max(axis=(1, 2))
        for nu in range(3):
            # C²: the one-sided values agree up to the slope of the next derivative times 2ε
            assert np.abs(left[nu] - right[nu]).max() <= 2e-7 * scale[nu] + 1e-12, (tk, nu)
        # ...but the cubic is not C³: its third derivative jumps at a (generic) knot
        uu = np.array([tk - eps, tk + eps])
        span = bs.find_span(params, uu)
        d3 = bs.de_boor_cox_derivatives(params.knots, span, uu, 3)[3]  # (2, 4)
        jumps_3rd.append(np.abs(d3[0] @ X[span[0] - 3 : span[0] + 1] - d3[1] @ X[span[1] - 3 : span[1] + 1]).max())
    assert min(jumps_3rd) > 1e-3


@pytest.mark.parametrize("n", (4, 8, 13))
def test_derivatives_match_finite_differences(n: int) -> None:
    params, X = _params_and_points(n)
    h = 1e-6
    u = _away_from_knots(params, RNG.uniform(2 * h, 1 - 2 * h, 300), 2 * h)
    d = bs.position_derivatives(params, X, u, order=2)
    fd1 = (bs.position(params, X, u + h) - bs.position(params, X, u - h)) / (2 * h)
    d_plus = bs.position_derivatives(params, X, u + h, order=2)
    d_minus = bs.position_derivatives(params, X, u - h, order=2)
    fd2 = (d_plus[1] - d_minus[1]) / (2 * h)
    # truncation h²/6 |γ'''| plus rounding ε |γ|/h: both far below these bounds
    np.testing.assert_allclose(fd1, d[1], rtol=0, atol=1e-8 * np.abs(d[1]).max())
    np.testing.assert_allclose(fd2, d[2], rtol=0, atol=1e-7 * np.abs(d[2]).max())
    B1 = bs.design_matrix(params, u, 1)
    fdB = (bs.design_matrix(params, u + h) - bs.design_matrix(params, u - h)) / (2 * h)
    np.testing.assert_allclose(fdB, B1, rtol=0, atol=1e-7 * np.abs(B1).max())


# --- local support ----------------------------------------------------------------------------


@pytest.mark.parametrize("n", (4, 6, 9))
def test_local_support(n: int) -> None:
    params, X = _params_and_points(n)
    t = params.knots
    u = np.unique(np.concatenate([np.linspace(0.0, 1.0, 2001), t]))
    g = bs.position(params, X, u)
    for i in range(n):
        X2 = X.copy()
        X2[i] += (0.1, -0.2, 0.3)
        g2 = bs.position(params, X2, u)
        changed = np.any(g2 != g, axis=1)
        inside = (u >= t[i]) & (u <= t[i + 4])
        # outside the support of B_i nothing moves, bit for bit
        assert not np.any(changed & ~inside), i
        # inside it the point moves by B_i(u) times the displacement
        Bi = bs.design_matrix(params, u)[:, i]
        np.testing.assert_allclose(g2 - g, Bi[:, None] * np.array([0.1, -0.2, 0.3]), rtol=0, atol=1e-15)
        assert np.all(changed[inside & (Bi > 1e-12)])


def test_influencing_control_points() -> None:
    params = bs.BSplineParams(8)
    u = _samples(params)
    idx = bs.influencing_control_points(params, u)
    assert idx.shape == (u.size, 4)
    np.testing.assert_array_equal(idx[:, 0], bs.find_span(params, u) - 3)
    B = bs.design_matrix(params, u)
    rows = np.arange(u.size)[:, None]
    # every non-zero basis value is among the four listed control points
    mask = np.zeros_like(B, dtype=bool)
    mask[rows, idx] = True
    assert np.all(B[~mask] == 0.0)
    np.testing.assert_allclose(B[rows, idx].sum(axis=1), 1.0, atol=1e-15)


@pytest.mark.parametrize("n", (4, 5, 8, 13))
def test_first_free_control_point_never_moves_the_past(n: int) -> None:
    params, X = _params_and_points(n)
    t = params.knots
    u_grid = np.linspace(0.0, 1.0, 1001)
    assert bs.first_free_control_point(params, 0.0) == 4
    assert bs.first_free_control_point(params, 1.0) == n
    rng = np.random.default_rng(5)
    for u_c in np.concatenate([[0.0, 1.0], t[4:n], rng.uniform(0.0, 1.0, 20)]):
        f = bs.first_free_control_point(params, float(u_c))
        k = int(bs.find_span(params, np.array([u_c]))[0])
        assert f == k + 1 and 4 <= f <= n
        X2 = X.copy()
        X2[f:] += rng.normal(size=(n - f, 3))
        past = u_grid[u_grid < t[k + 1]]
        at = np.array([u_c])
        # the current pose and the whole current span (and everything before) are untouched
        np.testing.assert_array_equal(bs.position(params, X2, past), bs.position(params, X, past))
        np.testing.assert_array_equal(
            bs.position_derivatives(params, X2, at, order=2), bs.position_derivatives(params, X, at, order=2)
        )
        if f < n and t[k] < u_c:
            # ...while the control point just before the first free one does move the current pose
            X3 = X.copy()
            X3[f - 1] += 1.0
            assert np.all(bs.position(params, X3, at) != bs.position(params, X, at))
