"""Raw parallel-jaw grasp candidates on the segmented cloud (seed 001 §3.1; GPD, ten Pas et al. 2017).

This module owns :func:`detect_grasps`, a geometric (non-learned) GPD for the gripper of arm 1,
following ``shared/notes/references.md`` §2 (atenpas/gpd ``candidate/*.cpp``), and its stages:
local frames, hand orientations, the collision-free depth, the closing region, the antipodal
test and score, the refinement and the suppression of near-duplicates. It runs steps 1-2 (table
and objects) of :mod:`perception.segmentation` on the cloud, then steps 3-8 below; its output, a
:class:`~perception.grasp_set.GraspSet` (frame S in :mod:`perception.grasp_set`), is what the
seed 001 §3.1 filter of :mod:`perception.grasps` reduces to the N_g candidates.

3. **Samples and local frames.** ``num_samples`` points, spread over the clusters. Over the
   normals within ``frame_radius_m`` of a sample, ``M = Σ n nᵀ``: the largest eigenvector is the
   surface normal n (flipped to agree with the mean normal), the smallest the curvature axis a.
   On a flat patch (middle eigenvalue below ``flat_ratio`` of the largest) the axis is
   undefined, so ``n_flat_axes`` axes are spread over the tangent plane from its horizontal
   direction (an addition to GPD, which takes an arbitrary eigenvector there).
4. **Hand orientations.** With ``b = a × n`` (sign chosen so that b points up), the hand is
   rotated about the axis: ``θ ∈ linspace(−π/2, π/2, n_rotations + 1)[:-1]``,
   approach ``z = −cos θ n + sin θ b``, closing ``x = sin θ n + cos θ b``, ``y = z × x`` (GPD's
   ``F·Ry(π)·Rz(θ)`` written in the TCP convention of :mod:`perception.grasp_set`). Orientations
   whose approach is more than ``max_approach_tilt_rad`` from straight down are dropped (arm 1
   reaches from above).
5. **Collision-free depth.** In the hand frame at the sample, ``n_placements`` shifts ``c`` of the
   open hand along the closing axis keep the sample between the fingers. The fingers sweep in
   along the approach axis and the palm/wrist footprint sweeps behind them, so the deepest
   collision-free fingertip position is closed-form (GPD's "deepen" loop):
   ``t* = min(z_min(left finger column), z_min(right finger column), z_min(palm footprint) + L) − m``
   with ``L`` the finger length and ``m = collision_margin_m``; it is further bounded so that
   no part of the hand comes closer than ``table_clearance_m`` to the table plane.
6. **Closing region.** Points between the fingers, within the finger breadth, with
   ``t* − L < z < t*``; at least ``min_depth_m`` of object between the fingers and no point of
   another cluster (a hand around two objects). Width = its extent along the closing axis.
7. **Antipodal test and score** (references §2, non-learned score): FULL needs at least
   ``min_contact_points`` points within ``contact_band_m`` of each extreme whose normals are
   within ``contact_cone_rad`` of ∓x, with overlapping extents, and force closure
   (``max(θ_l, θ_r) < atan μ``); then
   ``score = 0.4 q_ap + 0.2 q_n + 0.15 q_d + 0.1 q_c + 0.05 q_w + 0.1 q_a`` with
   ``q_ap = clip(1 − max(θ_l, θ_r)/atan μ)`` (friction cone, ``θ_l = ∠(−n_l, d)``,
   ``θ_r = ∠(−n_r, −d)``, ``d`` between the mean contacts), ``q_n = min(n_l, n_r)/30``
   (support), ``q_d`` depth, ``q_c`` centring, ``q_w`` width and ``q_a = −z·ĝ_up`` the
   top-down approach prior. HALF (GPD's one-sided candidates: the other face unseen, its extent
   a straight edge of the points) are scored × ``half_score_factor`` and kept only on clusters
   without any FULL candidate (a scan that missed a face).
8. **Refinement** (an addition to GPD): the best placement of each orientation is re-centred
   on the closing region (symmetric closing), turned about its approach axis onto the mean
   contact normals (at most ``contact_cone_rad``), re-centred, and shifted along y so that the
   finger breadth lies on the object; each step is kept only where the hand still passes every
   test. Near-duplicates (within ``nms_distance_m`` and ``nms_angle_rad``) are suppressed.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from perception.errors import GraspError
from perception.grasp_params import GraspParams, HandGeometry
from perception.grasp_set import R_TOP_DOWN, GraspSet, canonical_flip, grasp_angle
from perception.segmentation import TablePlane, check_cloud, cluster_objects, segment_table

__all__ = ["detect_grasps"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int_]

_UP = np.array([0.0, 0.0, 1.0])
_FAR = 1e3  # coordinate of the padding point: outside every region of the hand


def _local_frames(
    P: FloatArray, Nm: FloatArray, tree: cKDTree, samples: IntArray, radius: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Normals (S, 3), curvature axes (S, 3) and eigenvalue ratio λ2/λ1 (S,) at the samples (step 3)."""
    nbrs = tree.query_ball_point(P[samples], radius, return_sorted=False)
    lens = np.array([len(x) for x in nbrs])
    flat = np.concatenate([np.asarray(x, dtype=np.int_) for x in nbrs])
    owner = np.repeat(np.arange(len(samples)), lens)
    Nn = Nm[flat]
    S = len(samples)
    M = np.zeros((S, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            v = np.bincount(owner, weights=Nn[:, a] * Nn[:, b], minlength=S)
            M[:, a, b] = v
            M[:, b, a] = v
    mean = np.stack([np.bincount(owner, weights=Nn[:, a], minlength=S) for a in range(3)], axis=1)
    w, V = np.linalg.eigh(M)  # ascending
    normal = V[:, :, 2]
    normal *= np.where(np.einsum("sj,sj->s", normal, mean) < 0.0, -1.0, 1.0)[:, None]
    axis = V[:, :, 0]
    ratio = w[:, 1] / np.maximum(w[:, 2], 1e-12)
    return normal, axis, ratio


def _orientations(normal: FloatArray, axis: FloatArray, flat: bool, prm: GraspParams, up: FloatArray) -> FloatArray:
    """Hand rotations (O, 3, 3) world-from-TCP at one sample (step 4), before the tilt filter."""
    n = normal
    if flat:
        t0 = np.cross(up, n)
        if np.linalg.norm(t0) < 1e-6:
            t0 = np.cross(n, np.array([1.0, 0.0, 0.0]))
        t0 /= np.linalg.norm(t0)
        t1 = np.cross(n, t0)
        phi = np.arange(prm.n_flat_axes) * (math.pi / prm.n_flat_axes)
        axes = np.cos(phi)[:, None] * t0 + np.sin(phi)[:, None] * t1
    else:
        a = axis - (axis @ n) * n
        axes = (a / max(float(np.linalg.norm(a)), 1e-12))[None, :]
    b = np.cross(axes, n)
    b *= np.where(b @ up < 0.0, -1.0, 1.0)[:, None]  # b up: θ = −π/2 approaches from above
    theta = np.linspace(-0.5 * math.pi, 0.5 * math.pi, prm.n_rotations + 1)[:-1]
    ct, st = np.cos(theta)[None, :, None], np.sin(theta)[None, :, None]
    z = -ct * n + st * b[:, None, :]
    x = st * n + ct * b[:, None, :]
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=-1).reshape(-1, 3, 3)
    return R


class _HandEval(NamedTuple):
    """Per (orientation, placement) results of :func:`_evaluate_hands` (O, K) each."""

    ok: npt.NDArray[np.bool_]  # FULL or HALF
    full: npt.NDArray[np.bool_]
    score: FloatArray
    t: FloatArray  # fingertip position along z (m, from the sample)
    width: FloatArray
    mid: FloatArray  # middle of the closing region along x (m, from the hand centre c)
    y_lo: FloatArray  # extent along y of the object between the fingers, over the palm's breadth
    y_hi: FloatArray
    psi: FloatArray  # angle about z from x to the mean antipodal contact-normal direction (rad)


def _evaluate_hands(
    X: FloatArray,
    Y: FloatArray,
    Z: FloatArray,
    NX: FloatArray,
    NY: FloatArray,
    NZ: FloatArray,
    LAB: IntArray,
    own: int,
    c: FloatArray,
    t_table: FloatArray,
    hand: HandGeometry,
    prm: GraspParams,
    up_z: FloatArray,
) -> _HandEval:
    """Hands at placements ``c`` (O, K) on the points (O, n) in the sample's hand axes (steps 5-7).

    ``X, Y, Z`` (O, n) m point coordinates and ``NX, NY, NZ`` (O, n) unit normals in the hand
    axes (origin at the sample); ``LAB`` (O, n) their cluster labels and ``own`` the sample's (a
    hand whose closing region holds points of another object is rejected: it would grasp two);
    ``t_table`` (O, K) the table bound on the fingertip position; ``up_z`` (O,) the cosine of the
    approach with straight down.
    """
    m = prm.collision_margin_m
    h = 0.5 * hand.max_opening_m
    fw, L = hand.finger_width_m, hand.finger_length_m
    half_b = 0.5 * hand.finger_breadth_m
    inf = np.inf
    O, K = c.shape
    # stage 1 on every (orientation, placement): collision-free depth and the closing region
    # (float32 here: this stage is most of the detector's time; 1e-7 relative is far below 1 mm)
    x = X.astype(np.float32)[:, None, :] - c.astype(np.float32)[:, :, None]  # (O, K, n)
    ax = np.abs(x)
    ay = np.abs(Y)[:, None, :]
    z = Z.astype(np.float32)[:, None, :]
    zf = np.where(ay < half_b + m, z, np.float32(inf))  # z of the points in the finger slab
    # both finger columns at once: |x| within [h − m, h + fw + m]
    z_fingers = np.where((ax >= h - m) & (ax <= h + fw + m), zf, np.float32(inf)).min(axis=2)
    zp = np.where(ay < hand.palm_half_breadth_m + m, z, np.float32(inf))
    z_palm = np.where(ax <= hand.palm_half_width_m + m, zp, np.float32(inf)).min(axis=2)
    t = np.minimum(np.minimum(z_fingers, z_palm + L) - m, t_table)
    t32 = t.astype(np.float32)[:, :, None]
    closing = (ay < half_b) & (ax < h - m) & (z > t32 - L) & (z < t32)
    count = closing.sum(axis=2)
    z_top = np.where(closing, z, np.float32(inf)).min(axis=2).astype(np.float64)
    depth = t - z_top
    ok = np.isfinite(t) & (count >= prm.min_contact_points) & (depth >= prm.min_depth_m)
    score = np.full((O, K), -1.0)
    width = np.zeros((O, K))
    mid = np.zeros((O, K))
    y_lo = np.zeros((O, K))
    y_hi = np.zeros((O, K))
    psi = np.zeros((O, K))
    is_full = np.zeros((O, K), dtype=bool)
    oi, ki = np.nonzero(ok)
    if len(oi) == 0:
        return _HandEval(ok=ok, full=is_full, score=score, t=t, width=width, mid=mid, y_lo=y_lo, y_hi=y_hi, psi=psi)
    # stage 2 on the hands that hold something: antipodal test and score (F rows)
    xs, cs = X[oi] - c[oi, ki][:, None], closing[oi, ki]  # (F, n)
    ys, zs = Y[oi], Z[oi]
    nxs, nys, nzs = NX[oi], NY[oi], NZ[oi]
    cnt = count[oi, ki]
    xmin = np.where(cs, xs, inf).min(axis=1)
    xmax = np.where(cs, xs, -inf).max(axis=1)
    cos_c = math.cos(prm.contact_cone_rad)
    cl = cs & (xs < (xmin + prm.contact_band_m)[:, None]) & (nxs < -cos_c)
    cr = cs & (xs > (xmax - prm.contact_band_m)[:, None]) & (nxs > cos_c)
    n_l, n_r = cl.sum(axis=1), cr.sum(axis=1)

    def extent(mask: npt.NDArray[np.bool_], v: FloatArray) -> tuple[FloatArray, FloatArray]:
        return np.where(mask, v, inf).min(axis=1), np.where(mask, v, -inf).max(axis=1)

    yl0, yl1 = extent(cl, ys)
    yr0, yr1 = extent(cr, ys)
    zl0, zl1 = extent(cl, zs)
    zr0, zr1 = extent(cr, zs)
    overlap = (np.minimum(yl1, yr1) >= np.maximum(yl0, yr0)) & (np.minimum(zl1, zr1) >= np.maximum(zl0, zr0))
    foreign = (cs & (LAB[oi] != own) & (LAB[oi] >= 0)).any(axis=1)
    side_l, side_r = n_l >= prm.min_contact_points, n_r >= prm.min_contact_points
    full = side_l & side_r & overlap & ~foreign
    fl, fr = cl.astype(np.float64), cr.astype(np.float64)
    inv_l, inv_r = 1.0 / np.maximum(n_l, 1), 1.0 / np.maximum(n_r, 1)

    def row_sums(wt: FloatArray, *cols: FloatArray) -> FloatArray:
        return np.stack([np.einsum("fn,fn->f", wt, v) for v in cols], axis=1)  # (F, len(cols))

    # mean contact points and mean normals of each side (F, 3)
    c_l = row_sums(fl, xs, ys, zs) * inv_l[:, None]
    c_r = row_sums(fr, xs, ys, zs) * inv_r[:, None]
    m_l = row_sums(fl, nxs, nys, nzs)
    m_r = row_sums(fr, nxs, nys, nzs)
    m_l /= np.maximum(np.linalg.norm(m_l, axis=1), 1e-12)[:, None]
    m_r /= np.maximum(np.linalg.norm(m_r, axis=1), 1e-12)[:, None]
    # d = (c_r − c_l)/‖·‖ between the mean contacts, θ_l = ∠(−n_l, d), θ_r = ∠(−n_r, −d)
    d = c_r - c_l
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    cos_l = np.clip(-np.einsum("fj,fj->f", m_l, d), -1.0, 1.0)
    cos_r = np.clip(np.einsum("fj,fj->f", m_r, d), -1.0, 1.0)
    theta = np.maximum(np.arccos(cos_l), np.arccos(cos_r))
    cone = math.atan(prm.friction_coef)
    full &= theta < cone  # force closure: q_ap > 0
    # HALF (GPD): one side antipodal, the other side unobserved (its extent from the points,
    # e.g. a top face); the observed mean normal against the closing axis
    theta_half = np.arccos(np.clip(np.where(side_l, -m_l[:, 0], m_r[:, 0]), -1.0, 1.0))
    # and on the unseen side a straight edge across the finger breadth (not a corner)
    band_l = cs & (xs < (xmin + prm.contact_band_m)[:, None])
    band_r = cs & (xs > (xmax - prm.contact_band_m)[:, None])
    bl0, bl1 = extent(band_l, ys)
    br0, br1 = extent(band_r, ys)
    edge = np.where(side_l, br1 - br0, bl1 - bl0) >= 0.75 * hand.finger_breadth_m - 2.0 * prm.contact_band_m
    # ... that ends inside the gap (not where the closing region is cut off under a finger)
    inner = h - m - 2.0 * prm.contact_band_m
    edge &= np.where(side_l, xmax < inner, xmin > -inner)
    # ... and not where the tilted fingertip plane cuts the object (the edge well behind the tips)
    zbl = np.where(band_l, zs, -inf).max(axis=1)
    zbr = np.where(band_r, zs, -inf).max(axis=1)
    edge &= np.where(side_l, zbr, zbl) <= t[oi, ki] - prm.min_depth_m
    half = prm.half_grasps & (side_l ^ side_r) & ~foreign & (theta_half < cone) & edge
    theta = np.where(full, theta, theta_half)
    good = full | half
    wid = np.where(good, xmax - xmin, 0.0)
    q_ap = np.clip(1.0 - theta / cone, 0.0, 1.0)
    q_n = np.clip(np.minimum(n_l, n_r) / prm.support_points, 0.0, 1.0)
    q_d = np.clip((depth[oi, ki] - prm.min_depth_m) / max(L - prm.min_depth_m, 1e-9), 0.0, 1.0)
    centroid = np.einsum("fn,fn->f", cs.astype(np.float64), xs) / np.maximum(cnt, 1)
    q_c = np.clip(1.0 - np.abs(centroid) / h, 0.0, 1.0)
    q_w = np.clip(1.0 - wid / hand.max_opening_m, 0.0, 1.0)
    q_a = np.clip(up_z[oi], 0.0, 1.0)
    w = prm.score_weights
    sc = w[0] * q_ap + w[1] * q_n + w[2] * q_d + w[3] * q_c + w[4] * q_w + w[5] * q_a
    ok[oi, ki] = good
    score[oi, ki] = np.where(full, sc, np.where(half, prm.half_score_factor * sc, -1.0))
    is_full[oi, ki] = full
    width[oi, ki] = wid
    mid[oi, ki] = np.where(good, 0.5 * (xmin + xmax), 0.0)
    tf = t[oi, ki][:, None]
    wide = (np.abs(xs) < h - m) & (zs > tf - L) & (zs < tf) & (np.abs(ys) < hand.palm_half_breadth_m) & (LAB[oi] == own)
    y_lo[oi, ki] = np.where(good, np.where(wide, ys, inf).min(axis=1), 0.0)
    y_hi[oi, ki] = np.where(good, np.where(wide, ys, -inf).max(axis=1), 0.0)
    n_dir = m_r - m_l  # +x for a perfectly antipodal pair
    psi[oi, ki] = np.where(good, np.arctan2(n_dir[:, 1], n_dir[:, 0]), 0.0)
    return _HandEval(ok=ok, full=is_full, score=score, t=t, width=width, mid=mid, y_lo=y_lo, y_hi=y_hi, psi=psi)


def _table_bound(
    R: FloatArray,
    hs: float,
    plane_n: FloatArray,
    c: FloatArray,
    hand: HandGeometry,
    clearance: float,
    sy: FloatArray | float = 0.0,
) -> FloatArray:
    """Largest fingertip position t (O, K) keeping the whole hand ``clearance`` above the table.

    ``R`` (O, 3, 3) hand rotations; ``hs`` the sample's height above the plane (m); ``c`` (O, K)
    placements along x and ``sy`` shifts along y. The hand's lowest point is linear in ``t``
    along the approach (which points down).
    """
    u = np.einsum("oji,j->oi", R, plane_n)  # plane normal in hand axes (O, 3)
    h = 0.5 * hand.max_opening_m
    fw, L, tip = hand.finger_width_m, hand.finger_length_m, hand.tip_offset_m
    # boxes in TCP coordinates: left finger, right finger (open), palm
    centres = np.array(
        [
            [-h - 0.5 * fw, 0.0, tip - 0.5 * L],
            [h + 0.5 * fw, 0.0, tip - 0.5 * L],
            [0.0, 0.0, tip - L - 0.5 * hand.palm_depth_m],
        ]
    )
    halves = np.array(
        [
            [0.5 * fw, 0.5 * hand.finger_breadth_m, 0.5 * L],
            [0.5 * fw, 0.5 * hand.finger_breadth_m, 0.5 * L],
            [hand.palm_half_width_m, hand.palm_half_breadth_m, 0.5 * hand.palm_depth_m],
        ]
    )
    low = (centres @ u.T - np.abs(halves) @ np.abs(u).T).min(axis=0)  # (O,): min over the boxes of u·q
    # height(q) = hs + u·((c, 0, t − tip) + q) ≥ clearance, with u_z < 0
    uz = u[:, 2]
    return tip + (hs + u[:, 0][:, None] * c + u[:, 1][:, None] * sy + low[:, None] - clearance) / (-uz[:, None])


def _nms(pos: FloatArray, rot: FloatArray, score: FloatArray, dist: float, ang: float) -> IntArray:
    """Indices kept by greedy suppression of near-duplicates (within ``dist`` and ``ang``), best first."""
    order = np.argsort(-score, kind="stable")
    tree = cKDTree(pos)
    removed = np.zeros(len(pos), dtype=bool)
    keep: list[int] = []
    for i in order:
        if removed[i]:
            continue
        keep.append(int(i))
        nb = np.asarray(tree.query_ball_point(pos[i], dist), dtype=np.int_)
        nb = nb[~removed[nb]]
        if len(nb):
            th = grasp_angle(rot[i][None], rot[nb])
            removed[nb[th < ang]] = True
    return np.array(keep, dtype=np.int_)


def _allocate_samples(labels: IntArray, num: int, gen: np.random.Generator) -> IntArray:
    """Sample indices spread over the clusters: proportional to size, at least a fair share each."""
    ids = [int(k) for k in np.unique(labels) if k >= 0]
    if not ids:
        return np.zeros(0, dtype=np.int_)
    sizes = np.array([(labels == k).sum() for k in ids], dtype=float)
    share = np.maximum(np.round(num * sizes / sizes.sum()), math.ceil(num / (2 * len(ids))))
    out = []
    for k, s in zip(ids, share, strict=True):
        members = np.flatnonzero(labels == k)
        out.append(gen.choice(members, size=int(min(s, len(members))), replace=False))
    return np.sort(np.concatenate(out))


class _Nearby(NamedTuple):
    """The points around one sample in the axes of O hand orientations, padded to n (O, n) each:
    coordinates ``X, Y, Z`` (m, from the sample), unit normals ``NX, NY, NZ``, cluster ``LAB``."""

    X: FloatArray
    Y: FloatArray
    Z: FloatArray
    NX: FloatArray
    NY: FloatArray
    NZ: FloatArray
    LAB: IntArray

    def rows(self, i: IntArray) -> _Nearby:
        return _Nearby(self.X[i], self.Y[i], self.Z[i], self.NX[i], self.NY[i], self.NZ[i], self.LAB[i])


def _gather(Pc: FloatArray, Nc: FloatArray, Lc: IntArray, R: FloatArray, reach: tuple[float, float, float]) -> _Nearby:
    """``Pc`` (n, 3) points relative to the sample, ``Nc`` (n, 3) normals, ``Lc`` (n,) labels, in
    the axes of ``R`` (O, 3, 3), keeping those within ``reach`` = (|x|, |y|, z max), padded per
    orientation with a far point (label −1)."""
    L_ = Pc @ R  # (O, n, 3): p_h = Rᵀ (p − s)
    NL = Nc @ R
    rx, ry, rz = reach
    relevant = (np.abs(L_[:, :, 0]) < rx) & (np.abs(L_[:, :, 1]) < ry) & (L_[:, :, 2] < rz)
    cnt = relevant.sum(axis=1)
    width = max(int(cnt.max()), 1)
    order = np.argsort(~relevant, axis=1, kind="stable")[:, :width]
    pad = np.arange(width)[None, :] >= cnt[:, None]
    G = np.take_along_axis(L_, order[:, :, None], axis=1)
    G[pad] = _FAR
    GN = np.take_along_axis(NL, order[:, :, None], axis=1)
    GN[pad] = 0.0
    LAB = Lc[order]
    LAB[pad] = -1
    return _Nearby(G[:, :, 0], G[:, :, 1], G[:, :, 2], GN[:, :, 0], GN[:, :, 1], GN[:, :, 2], LAB)


def _select_nearby(use: npt.NDArray[np.bool_], new: _Nearby, old: _Nearby) -> _Nearby:
    """Rows of ``new`` where ``use`` (O,), else of ``old``, padded to a common width."""
    n = max(new.X.shape[1], old.X.shape[1])
    out = []
    for a1, a0, fill in zip(new, old, (_FAR, _FAR, _FAR, 0.0, 0.0, 0.0, -1), strict=True):
        p1 = np.pad(a1, ((0, 0), (0, n - a1.shape[1])), constant_values=fill)
        p0 = np.pad(a0, ((0, 0), (0, n - a0.shape[1])), constant_values=fill)
        out.append(np.where(use[:, None], p1, p0))
    return _Nearby(*out)


def _evaluate_at(
    near: _Nearby,
    R: FloatArray,
    c: FloatArray,
    sy: FloatArray,
    down: FloatArray,
    own: int,
    hs: float,
    plane: TablePlane | None,
    hand: HandGeometry,
    prm: GraspParams,
) -> _HandEval:
    """:func:`_evaluate_hands` at x-placements ``c`` (O, K) and y-shifts ``sy`` (O,) of the hands
    ``R`` (O, 3, 3) at a sample ``hs`` m above the table ``plane`` (None: no table)."""
    if plane is not None:
        t_tab = _table_bound(R, hs, plane.normal, c, hand, prm.table_clearance_m, sy[:, None])
    else:
        t_tab = np.full(c.shape, np.inf)
    Y = near.Y - sy[:, None]
    return _evaluate_hands(near.X, Y, near.Z, near.NX, near.NY, near.NZ, near.LAB, own, c, t_tab, hand, prm, down)


def detect_grasps(
    points: npt.ArrayLike,
    normals: npt.ArrayLike,
    hand: HandGeometry,
    params: GraspParams | None = None,
    rng: np.random.Generator | int | None = None,
) -> GraspSet:
    """Raw GPD-style grasp candidates on a cloud (steps 1-2 of :mod:`perception.segmentation`, then
    the module docstring's steps 3-8; GPD, ten Pas et al. 2017).

    ``points`` (N, 3) m and ``normals`` (N, 3) (outward, any length > 0) in W, +z up;
    ``hand`` the gripper; ``rng`` a generator or seed (default 0: deterministic). Returns the
    candidates sorted by decreasing score, π-flips canonicalised toward
    :data:`~perception.grasp_set.R_TOP_DOWN`, with ``q = None``. Raises :class:`GraspError` on
    invalid input.
    """
    prm = params or GraspParams()
    if not isinstance(hand, HandGeometry):
        raise GraspError(f"hand must be a HandGeometry, got {type(hand).__name__}")
    P_all, N_all = check_cloud(points, normals)
    if len(P_all) < prm.min_contact_points:
        raise GraspError(f"the cloud needs at least {prm.min_contact_points} points, got {len(P_all)}")
    gen = np.random.default_rng(0 if rng is None else rng)

    plane = segment_table(P_all, prm, gen) if prm.detect_table else None
    if plane is not None:
        height = P_all @ plane.normal + plane.offset_m
        obj = height > prm.table_threshold_m
        up = plane.normal
    else:
        obj = np.ones(len(P_all), dtype=bool)
        up = _UP
    P, Nm = P_all[obj], N_all[obj]
    labels = cluster_objects(P, prm)
    n_clusters = int(labels.max()) + 1 if len(labels) else 0
    centroids = np.array([P[labels == k].mean(axis=0) for k in range(n_clusters)]).reshape(-1, 3)
    empty = GraspSet(
        positions=np.zeros((0, 3)),
        rotations=np.zeros((0, 3, 3)),
        widths_m=np.zeros(0),
        scores=np.zeros(0),
        cluster=np.zeros(0, dtype=np.int_),
        cluster_centroids=centroids,
    )
    samples = _allocate_samples(labels, prm.num_samples, gen)
    if len(samples) == 0:
        return empty
    tree = cKDTree(P)
    normal, axis, ratio = _local_frames(P, Nm, tree, samples, prm.frame_radius_m)
    crops = tree.query_ball_point(P[samples], prm.crop_radius_m, return_sorted=False)

    h = 0.5 * hand.max_opening_m
    half_b = 0.5 * hand.finger_breadth_m
    m = prm.collision_margin_m
    shift = h - 0.5 * hand.finger_width_m - m  # largest placement |c|: the sample stays between the fingers
    max_sy = half_b  # largest shift of the hand along y in the refinement
    reach = (
        shift + h + hand.finger_width_m + m,
        max(hand.palm_half_breadth_m, half_b) + m + max_sy,
        hand.finger_length_m,
    )
    c_grid = np.linspace(-shift, shift, prm.n_placements)
    cos_tilt = math.cos(prm.max_approach_tilt_rad)
    max_psi = prm.contact_cone_rad

    out_p: list[FloatArray] = []
    out_R: list[FloatArray] = []
    out_w: list[FloatArray] = []
    out_s: list[FloatArray] = []
    out_c: list[IntArray] = []
    out_f: list[npt.NDArray[np.bool_]] = []
    for k, si in enumerate(samples):
        R = _orientations(normal[k], axis[k], bool(ratio[k] < prm.flat_ratio), prm, up)
        down = -(R[:, :, 2] @ up)  # cosine of the approach with straight down
        keep = down >= cos_tilt
        if not np.any(keep):
            continue
        R, down = R[keep], down[keep]
        idx = np.asarray(crops[k], dtype=np.int_)
        s = P[si]
        Pc, Nc, Lc = P[idx] - s, Nm[idx], labels[idx]
        own = int(labels[si])
        hs = float(s @ plane.normal + plane.offset_m) if plane is not None else 0.0
        ctx = (own, hs, plane, hand, prm)

        near = _gather(Pc, Nc, Lc, R, reach)
        O = len(R)
        ev = _evaluate_at(near, R, np.broadcast_to(c_grid, (O, prm.n_placements)), np.zeros(O), down, *ctx)
        good = ev.ok.any(axis=1)
        if not np.any(good):
            continue
        o_idx = np.flatnonzero(good)
        best = np.argmax(ev.score[o_idx], axis=1)
        F = len(o_idx)
        # the current hand of each candidate: rotation, centre (c, sy), and its evaluation
        Rf, near_f, dz = R[o_idx], near.rows(o_idx), down[o_idx]
        cf, syf = c_grid[best].copy(), np.zeros(F)
        tf, wf, sf = ev.t[o_idx, best], ev.width[o_idx, best], ev.score[o_idx, best]
        ff = ev.full[o_idx, best]
        mid, psi = ev.mid[o_idx, best], ev.psi[o_idx, best]
        ylo, yhi = ev.y_lo[o_idx, best], ev.y_hi[o_idx, best]
        # refinement: re-centre along x (symmetric closing), turn about the approach axis onto
        # the contact normals, re-centre along x, shift along y to put the fingers' breadth on
        # the object; each step is kept only where the new hand passes every test
        for step in ("x", "yaw", "x", "y"):
            R1, near1, c1, sy1 = Rf, near_f, cf, syf
            if step == "x":
                c1 = np.clip(cf + mid, -shift, shift)
            elif step == "y":
                broad = yhi - ylo >= 2.0 * half_b
                target = np.where(
                    broad, np.clip(0.0, ylo + half_b, np.maximum(yhi - half_b, ylo + half_b)), 0.5 * (ylo + yhi)
                )
                sy1 = np.clip(syf + target, -max_sy, max_sy)
            else:
                a = np.clip(psi, -max_psi, max_psi)
                ca, sa = np.cos(a), np.sin(a)
                Rz = np.zeros((F, 3, 3))
                Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = ca, -sa, sa, ca, 1.0
                R1 = Rf @ Rz
                # the same hand centre, in the turned axes
                c1 = np.clip(ca * cf + sa * syf, -shift, shift)
                sy1 = np.clip(-sa * cf + ca * syf, -max_sy, max_sy)
                near1 = _gather(Pc, Nc, Lc, R1, reach)
            e1 = _evaluate_at(near1, R1, c1[:, None], sy1, dz, *ctx)
            use = e1.ok[:, 0] & (e1.full[:, 0] | ~ff)  # never trade a FULL hand for a HALF one
            if not np.any(use):
                continue
            u3 = use[:, None, None]
            Rf = np.where(u3, R1, Rf)
            if step == "yaw":
                near_f = _select_nearby(use, near1, near_f)
            cf, syf = np.where(use, c1, cf), np.where(use, sy1, syf)
            tf, wf, sf = (
                np.where(use, e1.t[:, 0], tf),
                np.where(use, e1.width[:, 0], wf),
                np.where(use, e1.score[:, 0], sf),
            )
            mid, psi = np.where(use, e1.mid[:, 0], mid), np.where(use, e1.psi[:, 0], psi)
            ff = np.where(use, e1.full[:, 0], ff)
            ylo, yhi = np.where(use, e1.y_lo[:, 0], ylo), np.where(use, e1.y_hi[:, 0], yhi)
        local_tcp = np.stack([cf, syf, tf - hand.tip_offset_m], axis=1)
        out_p.append(s + np.einsum("oij,oj->oi", Rf, local_tcp))
        out_R.append(Rf)
        out_w.append(wf)
        out_s.append(sf)
        out_c.append(np.full(F, own, dtype=np.int_))
        out_f.append(ff)
    if not out_p:
        return empty
    pos = np.concatenate(out_p)
    rot = canonical_flip(np.concatenate(out_R), R_TOP_DOWN)
    wid = np.concatenate(out_w)
    sco = np.concatenate(out_s)
    clu = np.concatenate(out_c)
    full = np.concatenate(out_f)
    # HALF candidates only on clusters without a FULL one (e.g. an object seen from one side)
    keep = full | ~np.isin(clu, np.unique(clu[full]))
    pos, rot, wid, sco, clu = pos[keep], rot[keep], wid[keep], sco[keep], clu[keep]
    keep_idx = _nms(pos, rot, sco, prm.nms_distance_m, prm.nms_angle_rad)
    return GraspSet(
        positions=pos[keep_idx],
        rotations=rot[keep_idx],
        widths_m=wid[keep_idx],
        scores=sco[keep_idx],
        cluster=clu[keep_idx],
        cluster_centroids=centroids,
    )
