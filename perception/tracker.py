"""The 30 Hz pose tracker of arm 2's camera: noisy, held, occludable estimates of the gripper and objects.

This module owns the camera's *estimates* of the gripper TCP and of the objects: :class:`Tracker`
turns their true poses (from a MuJoCo state) into measurements refreshed at ``rate_hz`` and held
in between, with pixel noise, depth noise growing with distance and a little orientation noise,
lost when out of the image or occluded (:class:`TrackerParams`, :class:`PoseEstimate`), and
:func:`ibvs_points_w` turns the estimates into the image points of the camera arm's visual
servoing (:func:`control.ibvs.camera_arm_qdot`). Seed 000 (``shared/seeds/000_80c938c3b46de820.txt``)
§III-E: "the goal of the vision system is to retrieve the object and gripper poses required by
the shared control framework"; §IV: "the poses of the gripper and of the target object in the
camera frame were reconstructed by feeding the model-based ViSP tracker with the segmented
location of some fiducial markers acquired at 30 Hz" (no equation). The camera's intrinsics and
pose are :mod:`perception.cameras`'s.

Imports: ``control``, ``scenes`` and ``perception`` only (never ``server`` or ``webui``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import mujoco
import numpy as np
import numpy.typing as npt

from control.rotations import exp_so3, matrix_to_quat, quat_to_matrix
from perception.cameras import CAMERA, camera_id, camera_intrinsics, camera_pose
from perception.errors import ParameterError, UnknownNameError
from scenes import Scene

__all__ = ["PoseEstimate", "Tracker", "TrackerParams", "TrackerState", "ibvs_points_w"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrackerParams:
    """Noise and rate of the simulated pose tracker (seed 000 §IV: fiducials at 30 Hz).

    - ``rate_hz`` (> 0): refresh rate; estimates are held in between.
    - ``pixel_noise_px`` (≥ 0): σ of the image position of a target, per axis.
    - ``depth_noise_m``, ``depth_noise_per_m`` (≥ 0): σ_Z = a + b Z² (m) — the error of a depth
      read from the apparent size of a target grows with the square of its distance.
    - ``rotation_noise_rad`` (≥ 0): σ of each component of the orientation error (rotation
      vector, in the target frame).
    - ``border_px`` (≥ 0): a target whose image position is within this of the border is lost.
    - ``occlusion``: lose a target when the ray from the camera to its centre first hits
      another geom.
    - ``dropout_probability`` ∈ [0, 1): chance that a visible target is missed at a refresh.
    - ``width_px``, ``height_px``: the tracker's image size (pixel noise is in these pixels).
    """

    rate_hz: float = 30.0
    pixel_noise_px: float = 0.7
    depth_noise_m: float = 0.002
    depth_noise_per_m: float = 0.005
    rotation_noise_rad: float = math.radians(0.5)
    border_px: float = 0.0
    occlusion: bool = True
    dropout_probability: float = 0.0
    width_px: int = 320
    height_px: int = 240

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ParameterError(f"rate_hz must be finite and in (0, inf) Hz, got {self.rate_hz!r}")
        for name in ("pixel_noise_px", "depth_noise_m", "depth_noise_per_m", "rotation_noise_rad", "border_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ParameterError(f"{name} must be finite and in [0, inf), got {v!r}")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ParameterError(f"dropout_probability must be in [0, 1), got {self.dropout_probability!r}")
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v > 0):
                raise ParameterError(f"{name} must be a positive int, got {v!r}")


class PoseEstimate(NamedTuple):
    """The tracker's estimate of one target, in W.

    ``p_w`` (3,) m and ``quat_wxyz`` (4,) of the target frame (the gripper TCP site, or an
    object's body frame), NaN until the target has been seen once; ``visible``: seen at the last
    refresh (else the pose is held from ``t_meas_s``); ``t_meas_s``: time of the measurement
    (−inf if never seen); ``xy``: (2,) normalised image position of the target's centre at the
    last refresh (NaN when out of view).
    """

    p_w: FloatArray
    quat_wxyz: FloatArray
    visible: bool
    t_meas_s: float
    xy: FloatArray


#: the numbers of one packed estimate (:func:`pack_estimates`): p_w 3, quat_wxyz 4, visible, t_meas_s, xy 2
_PACKED = 11


def pack_estimates(estimates: dict[str, PoseEstimate]) -> tuple[tuple[str, ...], FloatArray]:
    """``(names, (n, 11) array)`` of ``estimates``, each row ``p_w, quat_wxyz, visible, t_meas_s, xy``.

    A camera-arm result crosses a process and goes into the trial record as a pickle at 30 Hz:
    one array pickles and unpickles in a fraction of the time of a dict of named tuples of three
    small arrays each (``CameraStep``'s and :class:`TrackerState`'s ``__reduce__``).
    """
    names = tuple(estimates)
    out = np.empty((len(names), _PACKED))
    for i, e in enumerate(estimates.values()):
        row = out[i]
        row[0:3] = e.p_w
        row[3:7] = e.quat_wxyz
        row[7] = e.visible
        row[8] = e.t_meas_s
        row[9:11] = e.xy
    return names, out


def unpack_estimates(names: tuple[str, ...], packed: FloatArray | bytes) -> dict[str, PoseEstimate]:
    """The inverse of :func:`pack_estimates` (``packed`` as an array or its bytes). The estimates'
    arrays are writable views of one fresh copy of ``packed``."""
    a = np.frombuffer(packed, dtype=np.float64) if isinstance(packed, bytes) else np.asarray(packed, np.float64)
    a = a.reshape(len(names), _PACKED).copy()
    return {n: PoseEstimate(r[0:3], r[3:7], bool(r[7]), float(r[8]), r[9:11]) for n, r in zip(names, a, strict=True)}


class TrackerState(NamedTuple):
    """A :class:`Tracker`'s mutable state: its noise generator, sample clock and held estimates.

    Pickles with its estimates packed (:func:`pack_estimates`)."""

    rng: dict[str, Any]
    k: int
    next_t: float
    last_refresh_s: float
    estimates: dict[str, PoseEstimate]

    def __reduce__(self) -> tuple[Any, ...]:
        names, packed = pack_estimates(self.estimates)  # (as bytes: numpy's own array pickling costs more)
        return _tracker_state, (self.rng, self.k, self.next_t, self.last_refresh_s, names, packed.tobytes())


def _tracker_state(
    rng: dict[str, Any], k: int, next_t: float, last_refresh_s: float, names: tuple[str, ...], packed: bytes
) -> TrackerState:
    return TrackerState(rng, k, next_t, last_refresh_s, unpack_estimates(names, packed))


_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)


class Tracker:
    """Camera estimates of the gripper TCP and of the objects, refreshed at ``rate_hz``.

    ``update(t, data)`` refreshes when ``t`` has reached the next sample time ``k / rate_hz``
    and returns the held estimates otherwise (keys ``"gripper"`` and the object names). At a
    refresh, for each target with centre ``p_c = (X, Y, Z)`` in C:

    - lost if ``Z`` ≤ the near plane, its pixel ``(u, v)`` is outside the image shrunk by
      ``border_px``, it is occluded (``mj_ray`` from the camera), or a random dropout;
    - else ``x̂ = X/Z + n_x``, ``ŷ = Y/Z + n_y`` with ``σ = pixel_noise_px / f``,
      ``Ẑ = Z + n_Z`` with ``σ_Z = a + b Z²``, ``p̂_c = Ẑ (x̂, ŷ, 1)``,
      ``R̂ = R exp([n_θ]×)``; the frame origin moves with the centre (the estimate is the
      true pose shifted by ``p̂_c − p_c`` rotated into W). The camera pose is known exactly
      (arm 2's kinematics).

    Seeded: the same seed and the same calls give the same estimates.
    """

    def __init__(self, scene: Scene, params: TrackerParams | None = None, *, seed: int = 0, camera: str = CAMERA):
        self.scene = scene
        self.params = params or TrackerParams()
        self.camera = camera
        self.K = camera_intrinsics(scene, self.params.width_px, self.params.height_px, camera)
        self._rng = np.random.default_rng(seed)
        m = scene.mj_model
        self.near_m = float(m.vis.map.znear * m.stat.extent)
        self._camera_body = int(m.cam_bodyid[camera_id(scene, camera)])
        gripper_site = scene.gripper_arm.tcp_site_id
        gripper_body = int(m.site_bodyid[gripper_site])
        self._targets: dict[str, tuple[str, int, frozenset[int]]] = {
            "gripper": ("site", gripper_site, frozenset(_subtree_geoms(m, gripper_body)))
        }
        for obj in scene.objects:
            self._targets[obj.name] = ("body", obj.body_id, frozenset(obj.geom_ids))
        self._centres_b = {o.name: _body_centre(m, o.geom_ids) for o in scene.objects}
        self._period = 1.0 / self.params.rate_hz
        self._next_t = -math.inf
        self._k = 0
        self.estimates: dict[str, PoseEstimate] = {
            name: PoseEstimate(_NAN3, _NAN4, False, -math.inf, np.full(2, np.nan)) for name in self._targets
        }
        self.last_refresh_s = -math.inf
        self._geomid = np.zeros(1, dtype=np.int32)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._targets)

    def state(self) -> TrackerState:
        """Everything :meth:`update` changes (picklable): a job carries it in and out."""
        return TrackerState(
            rng=dict(self._rng.bit_generator.state),
            k=self._k,
            next_t=self._next_t,
            last_refresh_s=self.last_refresh_s,
            estimates=dict(self.estimates),
        )

    def restore(self, state: TrackerState) -> None:
        """Continue from ``state`` (of a tracker of the same scene and parameters)."""
        self._rng.bit_generator.state = state.rng
        self._k = state.k
        self._next_t = state.next_t
        self.last_refresh_s = state.last_refresh_s
        self.estimates = dict(state.estimates)

    def update(self, t: float, data: mujoco.MjData) -> dict[str, PoseEstimate]:
        """The estimates at time ``t`` (s); refreshes from ``data`` at most every ``1/rate_hz``."""
        if t + 1e-9 < self._next_t:
            return self.estimates
        # next sample time on the fixed grid k / rate (skip samples missed by a slow caller)
        self._k = max(self._k + 1, int(math.floor(t / self._period + 1e-9)) + 1)
        self._next_t = self._k * self._period
        self.last_refresh_s = t
        T_wc = camera_pose(self.scene, data, self.camera)
        R_wc, t_wc = T_wc[:3, :3], T_wc[:3, 3]
        new = {}
        for name, (kind, idx, own) in self._targets.items():
            if kind == "site":
                p = np.array(data.site_xpos[idx], dtype=np.float64)
                R = np.asarray(data.site_xmat[idx], dtype=np.float64).reshape(3, 3).copy()
                centre = p
            else:
                p = np.array(data.xpos[idx], dtype=np.float64)
                R = quat_to_matrix(data.xquat[idx])
                centre = p + R @ self._centres_b[name]
            est = self._measure(data, t, R_wc, t_wc, p, R, centre, own)
            new[name] = est if est is not None else self.estimates[name]._replace(visible=False, xy=np.full(2, np.nan))
        self.estimates = new
        return new

    def _measure(
        self,
        data: mujoco.MjData,
        t: float,
        R_wc: FloatArray,
        t_wc: FloatArray,
        p: FloatArray,
        R: FloatArray,
        centre: FloatArray,
        own: frozenset[int],
    ) -> PoseEstimate | None:
        prm, K = self.params, self.K
        X, Y, Z = ((centre - t_wc) @ R_wc).tolist()
        if Z <= self.near_m:
            return None
        x, y = X / Z, Y / Z
        u, v = K.cx_px + K.fx_px * x, K.cy_px + K.fy_px * y
        b = prm.border_px
        if not (b - 0.5 <= u <= K.width_px - 0.5 - b and b - 0.5 <= v <= K.height_px - 0.5 - b):
            return None
        if prm.occlusion and self._occluded(data, t_wc, centre, own):
            return None
        rng = self._rng
        if prm.dropout_probability > 0.0 and rng.random() < prm.dropout_probability:
            return None
        xh = x + rng.normal(0.0, prm.pixel_noise_px / K.fx_px)
        yh = y + rng.normal(0.0, prm.pixel_noise_px / K.fy_px)
        Zh = Z + rng.normal(0.0, prm.depth_noise_m + prm.depth_noise_per_m * Z * Z)
        shift_c = np.array([xh * Zh - X, yh * Zh - Y, Zh - Z])
        p_hat = p + R_wc @ shift_c
        R_hat = R @ exp_so3(rng.normal(0.0, prm.rotation_noise_rad, 3)) if prm.rotation_noise_rad > 0.0 else R
        return PoseEstimate(p_hat, matrix_to_quat(R_hat), True, t, np.array([xh, yh]))

    def _occluded(self, data: mujoco.MjData, cam: FloatArray, centre: FloatArray, own: frozenset[int]) -> bool:
        vec = centre - cam  # ray parameter 1 at the centre
        dist = mujoco.mj_ray(self.scene.mj_model, data, cam, vec, None, 1, self._camera_body, self._geomid)
        return bool(0.0 <= dist < 1.0 - 1e-6 and int(self._geomid[0]) not in own)


def _subtree_geoms(m: mujoco.MjModel, root: int) -> list[int]:
    bodies = {root}
    for b in range(m.nbody):  # parents precede children in MuJoCo's body order
        if int(m.body_parentid[b]) in bodies and b != 0:
            bodies.add(b)
    return [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies]


def _body_centre(m: mujoco.MjModel, geoms: tuple[int, ...]) -> FloatArray:
    """Centre (3,) m in the body frame of a body's geoms (mean of their positions)."""
    return np.mean([np.asarray(m.geom_pos[g], dtype=np.float64) for g in geoms], axis=0)


def ibvs_points_w(
    scene: Scene,
    estimates: dict[str, PoseEstimate],
    target: str,
    *,
    gripper_offset_m: float = 0.08,
    gripper_prior_w: npt.ArrayLike | None = None,
) -> FloatArray:
    """Points (N, 3) m in W for :func:`control.ibvs.camera_arm_qdot` from tracker estimates.

    The gripper gives its TCP and a point ``gripper_offset_m`` back along its approach axis
    (−z of the TCP frame, toward the wrist: the gripper body); ``target`` (an object name) gives
    its centre (its geoms' mean position carried by the estimated body pose). A target never
    seen gives no row, except the gripper when ``gripper_prior_w`` (3,) m is given (e.g. the TCP
    from arm 1's forward kinematics: at the cell's home pose the gripper is beside the camera,
    out of view). Raises :class:`~perception.errors.UnknownNameError` (a ``KeyError``) for an unknown target.
    """
    if target not in estimates or target == "gripper":
        raise UnknownNameError(f"unknown target {target!r}; objects: {[n for n in estimates if n != 'gripper']}")
    pts: list[FloatArray] = []
    g = estimates["gripper"]
    if np.all(np.isfinite(g.p_w)):
        Rg = quat_to_matrix(g.quat_wxyz)
        pts += [g.p_w, g.p_w - gripper_offset_m * Rg[:, 2]]
    elif gripper_prior_w is not None:
        prior = np.asarray(gripper_prior_w, dtype=np.float64)
        if prior.shape != (3,):
            raise ParameterError(f"gripper_prior_w must have shape (3,), got {prior.shape}")
        pts.append(prior)
    o = estimates[target]
    if np.all(np.isfinite(o.p_w)):
        centre_b = _body_centre(scene.mj_model, scene.object(target).geom_ids)
        pts.append(o.p_w + quat_to_matrix(o.quat_wxyz) @ centre_b)
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)
