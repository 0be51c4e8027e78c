"""Clamped uniform cubic B-spline position trajectory ``γ(x, u)`` (seed 000, eq. 1 and Appendix B).

Seed 000 is ``shared/seeds/000_80c938c3b46de820.txt`` (§III-A). The orientation curve on the same
knots is :mod:`control.quatspline`.

Notation
--------
- ``n ≥ 4`` control points ``x_i`` (3,) m, ``i = 0, ..., n − 1``, stacked as ``X`` (n, 3).
  (The seed numbers them ``x_0 ... x_n``: its ``n`` is our ``n − 1``.)
- Degree ``p = 3`` (cubic), ``m = n − 3`` knot spans of equal length ``h = 1/m`` in ``u``.
- Knot vector (n + 4,), clamped (end knots of multiplicity ``p + 1 = 4``) and uniform inside::

      t = (0, 0, 0, 0, 1/m, 2/m, ..., (m − 1)/m, 1, 1, 1, 1),

  i.e. ``t_0 = ... = t_3 = 0``, ``t_{3+j} = j/m`` (``j = 0..m``), ``t_n = ... = t_{n+3} = 1``.
- Knot span ``k ∈ {3, ..., n − 1}`` of ``u ∈ [0, 1]``: ``t_k ≤ u < t_{k+1}``; ``u = 1`` belongs to the
  last span ``k = n − 1`` (so every ``u`` in [0, 1], including both ends, has a non-empty span).
- Basis functions ``B_i`` (Cox–de Boor recursion, The NURBS Book, eq. 2.5)::

      B_{i,0}(u) = 1 if t_i ≤ u < t_{i+1} else 0,
      B_{i,p}(u) = (u − t_i)/(t_{i+p} − t_i) B_{i,p−1}(u) + (t_{i+p+1} − u)/(t_{i+p+1} − t_{i+1}) B_{i+1,p−1}(u)

  (0/0 := 0), ``B_i = B_{i,3}``. ``B_i ≥ 0``, ``Σ_i B_i ≡ 1``, ``B_i`` is zero outside
  ``[t_i, t_{i+4})`` (the last span is closed: ``B_{n−1}(1) = 1``) and C² (simple interior knots
  of a cubic). On span ``k`` only the four functions
  ``B_{k−3}, ..., B_k`` are non-zero; they are called the *local basis* ``N_r = B_{k−3+r}``, ``r = 0..3``.

Equations
---------
- Seed 000, eq. 1: ``γ(x, u) = Σ_{i=0}^{n−1} B_i(u) x_i`` (3,) m, ``u ∈ [0, 1]``. In matrix form
  ``γ(u) = B(u) X`` with the design matrix ``B(u)`` (S, n) of rows ``[B_0(u), ..., B_{n−1}(u)]``.
  Derivatives in ``u``: ``γ^{(ν)}(u) = B^{(ν)}(u) X`` (m per unit of ``u``, per ``u²``); in time,
  ``γ̇ = γ' u̇`` and ``γ̈ = γ'' u̇² + γ' ü``.
- Seed 000, Appendix B: ``∂γ(x, u)/∂x_i = B_i(u) I_3`` (3, 3), so ``∂γ/∂x = B(u) ⊗ I_3`` (3, 3n) for
  the stacked ``x = vec(Xᵀ)``; with ``X`` (n, 3) kept as a matrix this is just ``γ = B X``, and a
  control-point velocity ``Ẋ`` (n, 3) m/s moves the samples by ``γ̇(u) = B(u) Ẋ``. The text's matrix
  (``diag(B_i, B_i, B_i)``) is split over two garbled lines in the extraction; "no more than 4 basis
  functions are not null for each knot span" is the local basis above.

Implementation: on each span the local basis is a cubic polynomial. Its Taylor coefficients at
the span start, ``N_r^{(d)}(t_k)/d!`` for ``d = 0..3``, come from the de Boor–Cox derivative
algorithm (The NURBS Book A2.3, :func:`de_boor_cox_derivatives`) once, when the parameters are
built, and are converted to the Bernstein (Bézier) form in ``τ = (u − t_k)/(t_{k+1} − t_k)`` (for
the basis and for its first two derivatives). The Bézier coefficients of the basis are ≥ 0 and the
Bernstein polynomials are ≥ 0, so every evaluated ``B_i(u)`` is ≥ 0 exactly and vanishes exactly at
the far end of its support. Evaluating ``S`` samples is then a span search and one matrix product:
about 20 µs for 50 samples and all three orders, against about 60 µs for running A2.3 on every call
and 40 µs for ``scipy.interpolate.BSpline.design_matrix`` (``BSpline(t, I, 3)(u)`` gives the dense
basis of one order in about 5 µs, but neither the spans nor the local indices). The tests check
both this path and A2.3 against scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError

__all__ = [
    "BSplineParams",
    "LocalBasis",
    "basis_functions",
    "de_boor_cox_derivatives",
    "design_matrix",
    "find_span",
    "first_free_control_point",
    "influencing_control_points",
    "knot_vector",
    "position",
    "position_derivatives",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

_DEGREE = 3
_MAX_ORDER = 2
_LOCAL = np.arange(_DEGREE + 1)


def knot_vector(n_control_points: int) -> FloatArray:
    """Clamped uniform knot vector ``t`` (n + 4,) of a cubic B-spline with ``n ≥ 4`` control points.

    ``t = (0, 0, 0, 0, 1/m, ..., (m − 1)/m, 1, 1, 1, 1)`` with ``m = n − 3`` spans (module docstring).
    """
    n = _check_n(n_control_points)
    m = n - _DEGREE
    inner = np.arange(m + 1, dtype=np.float64) / m
    inner[-1] = 1.0
    return np.concatenate([np.zeros(_DEGREE), inner, np.ones(_DEGREE)])


def _check_n(n: object) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or int(n) < _DEGREE + 1:
        raise ParameterError(f"n_control_points must be an int >= {_DEGREE + 1} (cubic B-spline), got {n!r}")
    return int(n)


def de_boor_cox_derivatives(knots: npt.ArrayLike, span: npt.ArrayLike, u: npt.ArrayLike, order: int) -> FloatArray:
    """Local basis and its derivatives by the de Boor–Cox algorithm (The NURBS Book, A2.2 and A2.3).

    ``knots`` (n + 4,), ``span`` (S,) int with ``t_k ≤ u < t_{k+1}`` (``t_k < t_{k+1}``), ``u`` (S,),
    ``order`` in 0..3. Returns ``ders`` (order + 1, S, 4): ``ders[ν, s, r] = d^ν B_{k−3+r}/du^ν (u_s)``,
    vectorised over the samples. The triangular table ``ndu`` holds the basis functions of degree
    0..3 (upper triangle) and the knot differences (lower triangle); the derivatives follow from
    ``B'_{i,p} = p (B_{i,p−1}/(t_{i+p} − t_i) − B_{i+1,p−1}/(t_{i+p+1} − t_{i+1}))`` applied ν times.
    A reference kernel: :class:`BSplineParams` tabulates it once per span for the fast path.
    """
    t = np.asarray(knots, dtype=np.float64)
    k = np.asarray(span, dtype=np.intp)
    x = np.asarray(u, dtype=np.float64)
    p = _DEGREE
    if not 0 <= order <= p:
        raise ParameterError(f"order must be in 0..{p}, got {order!r}")
    S = x.shape[0]
    ndu = np.empty((p + 1, p + 1, S))
    left = np.empty((p + 1, S))
    right = np.empty((p + 1, S))
    ndu[0, 0] = 1.0
    for j in range(1, p + 1):
        left[j] = x - t[k + 1 - j]
        right[j] = t[k + j] - x
        saved = np.zeros(S)
        for r in range(j):
            ndu[j, r] = right[r + 1] + left[j - r]  # knot difference t_{k+r+1} − t_{k+1−j+r} > 0
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j, j] = saved
    ders = np.zeros((order + 1, p + 1, S))
    ders[0] = ndu[:, p]
    for r in range(p + 1):
        s1, s2 = 0, 1
        a = np.zeros((2, p + 1, S))
        a[0, 0] = 1.0
        for kk in range(1, order + 1):
            d = np.zeros(S)
            rk, pk = r - kk, p - kk
            if r >= kk:
                a[s2, 0] = a[s1, 0] / ndu[pk + 1, rk]
                d = a[s2, 0] * ndu[rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = kk - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2, j] = (a[s1, j] - a[s1, j - 1]) / ndu[pk + 1, rk + j]
                d = d + a[s2, j] * ndu[rk + j, pk]
            if r <= pk:
                a[s2, kk] = -a[s1, kk - 1] / ndu[pk + 1, r]
                d = d + a[s2, kk] * ndu[r, pk]
            ders[kk, r] = d
            s1, s2 = s2, s1
    factor = float(p)
    for kk in range(1, order + 1):
        ders[kk] *= factor  # p! / (p − kk)!
        factor *= p - kk
    return ders.transpose(0, 2, 1).copy()


@dataclass(frozen=True)
class BSplineParams:
    """A clamped uniform cubic B-spline on ``u ∈ [0, 1]`` with ``n_control_points`` control points.

    - ``n_control_points`` (int, ≥ 4): ``n``; ``n − 3`` knot spans of length ``1/(n − 3)`` in ``u``.
    - ``degree`` (class constant): 3.
    - ``knots`` (derived, (n + 4,), read-only): :func:`knot_vector`.

    Shared by the position curve (this module) and the orientation curve (:mod:`control.quatspline`).
    """

    degree: ClassVar[int] = _DEGREE

    n_control_points: int

    knots: FloatArray = field(init=False, repr=False, compare=False)
    # _coef[4 (k − 3) + c, 4 ν + r]: d^ν N_r/du^ν (u) = Σ_c _coef[4 (k − 3) + c, 4 ν + r] b_c(τ) on
    # span k, with the cubic Bernstein polynomials b_c(τ) = C(3, c) τ^c (1 − τ)^{3−c} of
    # τ = (u − t_k)/(t_{k+1} − t_k); with Z (S, 4 (n − 3)) holding b_c(τ) in the four columns of the
    # span of each sample, Z @ _coef is every local basis function and derivative at once
    _coef: FloatArray = field(init=False, repr=False, compare=False)
    _inv_h: FloatArray = field(init=False, repr=False, compare=False)  # 1/(t_{k+1} − t_k) per span
    # the interior knots t_4 .. t_{n−1} (n − 4,): span k = 3 + #(interior knots ≤ u)
    _interior: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = _check_n(self.n_control_points)
        object.__setattr__(self, "n_control_points", n)
        t = knot_vector(n)
        t.setflags(write=False)
        object.__setattr__(self, "knots", t)
        interior = t[_DEGREE + 1 : n].copy()
        interior.setflags(write=False)
        object.__setattr__(self, "_interior", interior)
        spans = np.arange(_DEGREE, n)
        h = t[spans + 1] - t[spans]
        # Taylor coefficients at the left end of each span: N_r^{(d)}(t_k) / d!, d = 0..3
        taylor = de_boor_cox_derivatives(t, spans, t[spans], _DEGREE)  # (4 orders, m, 4 local)
        taylor /= np.array([math.factorial(d) for d in range(_DEGREE + 1)])[:, None, None]
        # power → Bernstein: for p(τ) = Σ_j α_j τ^j, b_c = Σ_{j ≤ c} C(c, j)/C(3, j) α_j
        to_bernstein = np.array(
            [[math.comb(c, j) / math.comb(_DEGREE, j) if j <= c else 0.0 for j in range(4)] for c in range(4)]
        )
        coef = np.zeros((n - _DEGREE, _DEGREE + 1, _MAX_ORDER + 1, _DEGREE + 1))  # (span, c, ν, r)
        for nu in range(_MAX_ORDER + 1):
            alpha = np.zeros((n - _DEGREE, _DEGREE + 1, _DEGREE + 1))  # (span, j, r): power coefficients in τ
            for j in range(_DEGREE + 1 - nu):
                # d^ν/du^ν Σ_d a_d Δ^d = Σ_j a_{j+ν} (j+ν)!/j! Δ^j, and Δ = h τ
                alpha[:, j, :] = taylor[j + nu] * (math.factorial(j + nu) / math.factorial(j)) * h[:, None] ** j
            coef[:, :, nu, :] = np.einsum("cj,sjr->scr", to_bernstein, alpha)
        # The Bézier coefficients of B-spline basis functions are convex combinations (knot
        # insertion), hence ≥ 0: remove the rounding so that every evaluated B_i(u) is ≥ 0.
        values = coef[:, :, 0, :]
        values[values < 1e-14] = 0.0
        table = coef.reshape((n - _DEGREE) * (_DEGREE + 1), (_MAX_ORDER + 1) * (_DEGREE + 1))
        table.setflags(write=False)
        inv_h = 1.0 / h
        inv_h.setflags(write=False)
        object.__setattr__(self, "_inv_h", inv_h)
        object.__setattr__(self, "_coef", table)

    @property
    def n_spans(self) -> int:
        """Number of knot spans ``n − 3``."""
        return self.n_control_points - _DEGREE


class LocalBasis(NamedTuple):
    """Non-zero basis functions at ``S`` samples (:func:`basis_functions`).

    ``span`` (S,) int: knot span ``k`` (``t_k ≤ u < t_{k+1}``, ``k ∈ 3..n−1``); ``first`` (S,) int:
    ``k − 3``, the first of the four control points that influence the sample; ``values``
    (order + 1, S, 4): ``values[ν, s, r] = d^ν B_{first_s + r}/du^ν (u_s)`` (1/u^ν).
    """

    span: IntArray
    first: IntArray
    values: FloatArray


def _check_u(u: npt.ArrayLike) -> FloatArray:
    x = np.asarray(u, dtype=np.float64)
    if x.ndim != 1:
        raise ShapeError(f"u must have shape (S,), got {x.shape}")
    if x.size and not (x.min() >= 0.0 and x.max() <= 1.0):
        raise ParameterError(f"u must be finite and in [0, 1], got values in [{x.min()}, {x.max()}]")
    return x


def _check_order(order: int) -> int:
    if isinstance(order, bool) or order not in range(_MAX_ORDER + 1):
        raise ParameterError(f"order must be one of 0, 1, 2, got {order!r}")
    return int(order)


def _spans(params: BSplineParams, x: FloatArray) -> IntArray:
    # 3 + the number of interior knots t_4..t_{n−1} that are ≤ u: t_k ≤ u < t_{k+1}, and u = 1
    # (beyond every interior knot) lands in the last span n − 1 without a special case.
    span: IntArray = np.searchsorted(params._interior, x, side="right") + _DEGREE
    return span


def find_span(params: BSplineParams, u: npt.ArrayLike) -> IntArray:
    """Knot span ``k`` (S,) int of each ``u`` (S,) in [0, 1]: ``t_k ≤ u < t_{k+1}``, ``k ∈ 3..n−1``.

    A binary search on the interior knots ``t_4..t_{n−1}`` (``searchsorted``, so it agrees with the
    knot values to the last bit): ``k = 3 + #{j : t_j ≤ u, 4 ≤ j ≤ n − 1}``, which puts ``u = 0`` in
    span 3 and ``u = 1`` in the last span ``n − 1``.
    """
    return _spans(params, _check_u(u))


def _local_basis(params: BSplineParams, x: FloatArray, order: int) -> LocalBasis:
    S = x.shape[0]
    span = _spans(params, x)
    first = span - _DEGREE
    tau = np.minimum((x - params.knots[span]) * params._inv_h[first], 1.0)
    sig = 1.0 - tau
    bern = np.empty((S, _DEGREE + 1))  # cubic Bernstein polynomials of τ, each ≥ 0
    np.multiply(sig, sig, out=bern[:, 0])
    np.multiply(tau, tau, out=bern[:, 3])
    np.multiply(bern[:, 0], 3.0 * tau, out=bern[:, 1])
    np.multiply(bern[:, 3], 3.0 * sig, out=bern[:, 2])
    bern[:, 0] *= sig
    bern[:, 3] *= tau
    Z = np.zeros((S, params._coef.shape[0]))
    Z[np.arange(S)[:, None], (_DEGREE + 1) * first[:, None] + _LOCAL] = bern
    # all orders at once (the same product whatever ``order``, so results agree bit for bit)
    values = (Z @ params._coef).reshape(S, _MAX_ORDER + 1, _DEGREE + 1)[:, : order + 1]
    return LocalBasis(span=span, first=first, values=values.transpose(1, 0, 2))


def basis_functions(params: BSplineParams, u: npt.ArrayLike, order: int = 0) -> LocalBasis:
    """The four non-zero basis functions at each ``u`` (S,) and their derivatives up to ``order`` (≤ 2).

    Returns a :class:`LocalBasis`: ``values[ν, s, r] = d^ν B_{k−3+r}/du^ν (u_s)`` (order + 1, S, 4)
    with ``k`` the span of ``u_s``. At an interior knot the right-hand span is used; the basis is C²
    there, so the values and both derivatives are the same from either side.
    """
    return _local_basis(params, _check_u(u), _check_order(order))


def design_matrix(params: BSplineParams, u: npt.ArrayLike, order: int = 0) -> FloatArray:
    """Design matrix ``B^{(ν)}(u)`` (S, n): ``B[s, i] = d^ν B_i/du^ν (u_s)`` (seed 000, Appendix B).

    ``γ^{(ν)}(u) = B^{(ν)}(u) X`` for control points ``X`` (n, 3), so ``B = ∂γ/∂x`` (per coordinate)
    is the Jacobian of the samples with respect to the control points, for the pseudo-inverse of
    seed 000 eq. 10. At most four entries of each row are non-zero (local support).
    """
    x = _check_u(u)
    lb = _local_basis(params, x, _check_order(order))
    out = np.zeros((x.shape[0], params.n_control_points))
    out[np.arange(x.shape[0])[:, None], lb.first[:, None] + _LOCAL] = lb.values[order]
    return out


def _check_points(params: BSplineParams, X: npt.ArrayLike) -> FloatArray:
    Xa = np.asarray(X, dtype=np.float64)
    n = params.n_control_points
    if Xa.shape != (n, 3):
        raise ShapeError(f"control points X must have shape ({n}, 3) (n_control_points, xyz), got {Xa.shape}")
    return Xa


def position(params: BSplineParams, X: npt.ArrayLike, u: npt.ArrayLike) -> FloatArray:
    """Positions ``γ(x, u)`` (S, 3) m at ``u`` (S,) of the spline with control points ``X`` (n, 3) m.

    Seed 000, eq. 1: ``γ(u) = Σ_i B_i(u) x_i``, evaluated on the local basis
    (``Σ_{r=0}^{3} B_{k−3+r}(u) x_{k−3+r}``). ``γ(0) = x_0`` and ``γ(1) = x_{n−1}`` (clamped knots).
    """
    return position_derivatives(params, X, u, order=0)[0]


def position_derivatives(params: BSplineParams, X: npt.ArrayLike, u: npt.ArrayLike, order: int = 2) -> FloatArray:
    """``γ, γ', ..., γ^{(order)}`` (order + 1, S, 3) at ``u`` (S,) for control points ``X`` (n, 3) m.

    ``γ^{(ν)}(u) = Σ_i B_i^{(ν)}(u) x_i`` (m/u^ν); ``order ≤ 2``. ``γ`` is C² in ``u`` (cubic with
    simple interior knots). In time: ``γ̇ = γ' u̇``, ``γ̈ = γ'' u̇² + γ' ü``.
    """
    Xa = _check_points(params, X)
    lb = _local_basis(params, _check_u(u), _check_order(order))
    Xg = Xa[lb.first[:, None] + _LOCAL]  # (S, 4, 3)
    v = lb.values[..., None]  # (order + 1, S, 4, 1)
    # the four products summed in a fixed order, so every order gives the same bits
    out: FloatArray = v[:, :, 0] * Xg[:, 0] + v[:, :, 1] * Xg[:, 1] + v[:, :, 2] * Xg[:, 2] + v[:, :, 3] * Xg[:, 3]
    return out


def influencing_control_points(params: BSplineParams, u: npt.ArrayLike) -> IntArray:
    """Indices (S, 4) of the control points whose basis functions may be non-zero at each ``u`` (S,).

    Row ``s`` is ``k − 3, ..., k`` for the span ``k`` of ``u_s`` (local support: ``B_i`` vanishes
    outside ``[t_i, t_{i+4})``). Moving any other control point leaves ``γ(u_s)`` unchanged. (At an
    interior knot ``u = t_k`` the last of them, ``B_k``, is itself 0 there.)
    """
    span = find_span(params, u)
    out: IntArray = (span - _DEGREE)[:, None] + _LOCAL
    return out


def first_free_control_point(params: BSplineParams, u_current: float) -> int:
    """First control point that may move without moving the pose at or before the current knot span.

    With ``k`` the span of ``u_current`` (``t_k ≤ u_current < t_{k+1}``), returns ``k + 1``: the
    basis functions ``B_i``, ``i ≥ k + 1``, vanish on ``[0, t_{k+1})`` (their support starts at
    ``t_i ≥ t_{k+1}``), so moving ``x_i`` (or ``p_i`` of :mod:`control.quatspline`) for ``i ≥ k + 1``
    never changes the trajectory on the current span nor before it — in particular not the robot's
    current pose, velocity and acceleration — "only the control points after the current knot span
    move" (seed 000 §III-B: the mapping (6) applies to ``i ≥ j_k``). The result is in
    ``4 .. n``; ``n`` means that no control point is free (``u_current`` in the last span).
    ``x_0`` is never free (seed 000: ``k_H,0 = 0``).
    """
    try:
        uc = float(u_current)
    except (TypeError, ValueError):
        raise ParameterError(f"u_current must be a float in [0, 1], got {u_current!r}") from None
    if not 0.0 <= uc <= 1.0:
        raise ParameterError(f"u_current must be finite and in [0, 1], got {u_current!r}")
    return int(_spans(params, np.array([uc]))[0]) + 1
