"""The session's perception: scan the cell, detect grasps, label them, publish the result.

Seed 001 §3.1: at the start of a task the gripper arm's wrist RGB-D camera scans the cell
(``perception.scan``), grasp candidates are detected on the merged cloud and filtered
(``perception.grasps``), and the same cloud is shown to the operator. This module runs that
pipeline for one session and publishes an immutable :class:`PerceptionState`:

- ``run(data, sync=True)`` computes it at once (``lockstep``/``fast``: deterministic, the tick
  that applies the request takes the time); ``sync=False`` runs it on a worker thread
  (``realtime``: the loop keeps ticking, guidance starts when the candidates are ready).
- Object centres (what mode ``fixed`` points at) are estimated from the cloud: the non-table
  points are clustered (DBSCAN) and each cluster's box centre, from the table up to its top,
  is the object's centre. Clusters are named after the nearest object of the cell, the way an
  operator names what he sees; only the name comes from the simulation.
- ``drop_moved(positions, held)``: once an object is held or has been moved (picked,
  pushed) its candidates are stale; they are removed and ``seq`` increments (a real cell would rescan; ``scan``
  does).

Both results are cached on disk by ``perception.scan`` (keyed by the scene's content and the
object layout); the grasp set is cached here under the scan's key.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import time
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from control.rotations import matrix_to_quat
from scenes import Scene

logger = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

DISPLAY_POINTS_MAX = 40_000
FIXTURE_MARGIN_M = 0.02  # points this close to a fixed fixture of the cell (the bin) are not objects
OBJECT_MIN_POINTS = 40
OBJECT_MIN_HEIGHT_M = 0.008
MOVED_M = 0.02  # an object displaced this far from its scanned pose has stale candidates
GRASP_CACHE_VERSION = "2"  # bump when the detector or the fixture mask changes


def _ro(a: Any, dtype: Any = np.float64) -> NDArray[Any]:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class PerceptionState:
    """What the session knows from its scan (immutable; arrays read-only)."""

    seq: int = 0
    status: str = "none"  # none | scanning | detecting | ready | failed
    progress: float = 0.0
    message: str = ""
    points: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 3), np.float32), repr=False)
    grasp_p: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)  # (N, 3)
    grasp_R: FloatArray = field(default_factory=lambda: np.zeros((0, 3, 3)), repr=False)  # (N, 3, 3)
    scores: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    widths_m: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    grasp_object: tuple[str | None, ...] = ()
    object_centres: dict[str, FloatArray] = field(default_factory=dict)
    scanned_positions: dict[str, FloatArray] = field(default_factory=dict, repr=False)
    report: dict[str, Any] = field(default_factory=dict, repr=False)

    def grasp_set_id(self) -> str:
        """A content id of the grasp set (the candidates' poses and objects): 12 hex digits."""
        h = hashlib.sha1(np.ascontiguousarray(self.grasp_p).tobytes())
        h.update(np.ascontiguousarray(self.grasp_R).tobytes())
        h.update(repr(self.grasp_object).encode())
        return h.hexdigest()[:12]

    def grasps_message(self) -> dict[str, Any]:
        """The wire ``grasps`` message (docs/protocol.md)."""
        cands = [
            {
                "position": self.grasp_p[i].tolist(),
                "wxyz": matrix_to_quat(self.grasp_R[i]).tolist(),
                "score": float(self.scores[i]),
                "width_m": float(self.widths_m[i]),
                "object": self.grasp_object[i],
            }
            for i in range(len(self.grasp_p))
        ]
        return {
            "type": "grasps",
            "seq": self.seq,
            "status": self.status,
            "candidates": cands,
            "objects": {k: v.tolist() for k, v in self.object_centres.items()},
        }

    def wire_status(self) -> dict[str, Any]:
        return {"status": self.status, "progress": self.progress, "message": self.message, "seq": self.seq}


def grasp_params() -> Any:
    """The detector's parameters; ``$TELEOP_GRASP_MAX_TILT_DEG`` limits the approach tilt from
    straight down (default 45°; used by the study ablation in docs/studies.md)."""
    from perception.grasp_params import GraspParams

    tilt = os.environ.get("TELEOP_GRASP_MAX_TILT_DEG")
    if tilt:
        import math

        return GraspParams(max_approach_tilt_rad=math.radians(float(tilt)))
    return GraspParams()


def cache_dir() -> Path:
    env = os.environ.get("TELEOP_CONSOLE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "teleop-console"


def _object_positions(scene: Scene, data: mujoco.MjData, present: tuple[str, ...]) -> dict[str, FloatArray]:
    return {o.name: _ro(data.xpos[o.body_id]) for o in scene.objects if o.name in present}


def fixture_mask(scene: Scene, data: mujoco.MjData, points: FloatArray) -> NDArray[np.bool_]:
    """True for points on the cell's fixed fixtures (the bin's geoms, by their boxes + a margin).

    The bin is part of the cell, known from the scene description like the table; a real cell's
    grasp planner masks it the same way (GPD would otherwise propose grasps on its walls).
    """
    m = scene.mj_model
    mask = np.zeros(len(points), dtype=bool)
    for g in range(m.ngeom):
        if int(m.geom_bodyid[g]) != scene.bin_body_id:
            continue
        R = np.asarray(data.geom_xmat[g]).reshape(3, 3)
        local = (points - data.geom_xpos[g]) @ R
        half = np.asarray(m.geom_size[g][:3]) + FIXTURE_MARGIN_M
        mask |= np.all(np.abs(local) <= half, axis=1)
    return mask


def estimate_objects(
    points: FloatArray, scene: Scene, data: mujoco.MjData, present: tuple[str, ...]
) -> tuple[dict[str, FloatArray], NDArray[np.int_], list[str]]:
    """Cluster the non-table points; return centres by object name, point labels and cluster names.

    A cluster's centre is the middle of its axis-aligned box, from the table plane z = 0 to its
    highest point. Label −1: table or noise.
    """
    import open3d as o3d

    above = points[:, 2] > 0.004
    labels = np.full(len(points), -1, dtype=int)
    names: list[str] = []
    centres: dict[str, FloatArray] = {}
    if not np.any(above):
        return centres, labels, names
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[above]))
    lab = np.asarray(pc.cluster_dbscan(eps=0.012, min_points=15, print_progress=False))
    labels[above] = lab
    truth = {o.name: np.mean(data.geom_xpos[list(o.geom_ids)], axis=0) for o in scene.objects if o.name in present}
    for k in range(int(lab.max()) + 1 if len(lab) else 0):
        pts = points[labels == k]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if len(pts) < OBJECT_MIN_POINTS or hi[2] < OBJECT_MIN_HEIGHT_M:  # table noise, not an object
            labels[labels == k] = -1
            names.append("")
            continue
        c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] / 2])
        best = min(truth, key=lambda n: float(np.linalg.norm(truth[n][:2] - c[:2])), default=None)
        name = best if best is not None and np.linalg.norm(truth[best][:2] - c[:2]) < 0.10 else f"cluster_{k}"
        names.append(name)
        if name in centres:  # two clusters of one object (occlusion): merge their boxes
            name = f"{name}#{k}"
        centres[name] = _ro(c)
    return centres, labels, names


def moved_objects(
    scanned_positions: dict[str, FloatArray], positions: dict[str, FloatArray], held: frozenset[str]
) -> frozenset[str]:
    """The objects moved more than ``MOVED_M`` since the scan, or held (the moved-object check job)."""
    moved = {
        n
        for n, p0 in scanned_positions.items()
        if n in positions and float(np.linalg.norm(positions[n] - p0)) > MOVED_M
    }
    return frozenset(moved | set(held))


def scan_job(
    scene_name: str,
    qpos: FloatArray,
    present: tuple[str, ...],
    mocap: tuple[FloatArray, FloatArray] | None = None,
    *,
    progress: Any,
) -> dict[str, Any]:
    """Scan the layout ``qpos`` (and the mocap bodies' poses ``mocap``: the bin where a reset put
    it, the box fixture) and detect grasps (the perception job); the fields of a ready state.

    ``progress((status, fraction, message))`` reports the stages.
    """
    import perception.grasps as G
    import perception.scan as S
    from server.jobs import scene as job_scene

    scene = job_scene(scene_name)
    data = mujoco.MjData(scene.mj_model)
    data.qpos[:] = qpos
    if mocap is not None:
        data.mocap_pos[:], data.mocap_quat[:] = mocap
    mujoco.mj_forward(scene.mj_model, data)
    t0 = time.perf_counter()
    progress(("scanning", 0.0, "scanning the cell"))

    def step(i: int, n: int, msg: str) -> None:
        progress(("scanning", 0.8 * i / max(n, 1), msg))

    res = S.scan(scene, data, progress=step)
    keep = ~fixture_mask(scene, data, np.asarray(res.points, dtype=float))
    points = np.asarray(res.points, dtype=float)[keep]
    normals = np.asarray(res.normals, dtype=float)[keep]
    progress(("detecting", 0.85, f"{len(points)} points; detecting grasps"))
    gs = _grasps_cached(scene, res.cache_key, points, normals, G, data.site_xpos[scene.bin_site_id])
    centres, labels, cluster_names = estimate_objects(points, scene, data, present)
    grasp_object = _label_grasps(gs.positions, gs.rotations, points, labels, cluster_names)
    rng = np.random.default_rng(0)
    shown = points if len(points) <= DISPLAY_POINTS_MAX else points[rng.choice(len(points), DISPLAY_POINTS_MAX)]
    report = {
        "scan_s": res.duration_s,
        "from_cache": bool(res.from_cache),
        "n_points": len(points),
        "registration_error": dict(res.registration_error),
        "views": [
            {"index": v.index, "fitness": float(v.fitness), "inlier_rmse_m": float(v.inlier_rmse_m)} for v in res.views
        ],
        "total_s": time.perf_counter() - t0,
    }
    return {
        "status": "ready",
        "progress": 1.0,
        "message": f"{len(gs.positions)} grasp candidates on {len(set(grasp_object) - {None})} objects",
        "points": _ro(shown, np.float32),
        "grasp_p": _ro(gs.positions.reshape(-1, 3)),
        "grasp_R": _ro(gs.rotations.reshape(-1, 3, 3)),
        "scores": _ro(gs.scores),
        "widths_m": _ro(gs.widths_m),
        "grasp_object": tuple(grasp_object),
        "object_centres": centres,
        "scanned_positions": _object_positions(scene, data, present),
        "report": report,
    }


class PerceptionRunner:
    """Runs scan + grasps for one cell as jobs; publishes :class:`PerceptionState` in ``self.state``.

    Single-threaded: the cell's tick calls every method, and job results arrive on the tick.
    """

    def __init__(self, scene: Scene, jobs: Any) -> None:
        self.scene = scene
        self.jobs = jobs
        self.state = PerceptionState()
        self._seq = 0
        self._generation = 0

    # ---------------------------------------------------------------- public
    def clear(self) -> None:
        """Forget the result (the layout changed); a running job's result is discarded."""
        self._generation += 1
        self._seq += 1
        self.state = PerceptionState(seq=self._seq)
        self.jobs.forget("scan")
        self.jobs.forget("moved")

    def run(self, data: mujoco.MjData, present: tuple[str, ...]) -> None:
        """Scan the layout in ``data`` and detect grasps (a job: synchronous outside realtime)."""
        from server.jobs import Job

        self._generation += 1
        gen = self._generation
        self.jobs.forget("scan")
        self._publish(gen, status="scanning", progress=0.0, message="scanning the cell")
        mocap = (np.array(data.mocap_pos, dtype=float), np.array(data.mocap_quat, dtype=float))
        job = Job(
            "scan", scan_job, (self.scene.name, np.array(data.qpos, dtype=float), tuple(present), mocap), progress=True
        )
        # appliers as partials, not lambdas: a job in flight is part of a trial's start state
        # (server.reexecute pickles it)
        self.jobs.submit(job, functools.partial(self._on_result, gen), functools.partial(self._on_progress, gen))

    @property
    def busy(self) -> bool:
        return self.state.status in ("scanning", "detecting")

    def check_moved(self, positions: dict[str, FloatArray], held: AbstractSet[str] | None = None) -> None:
        """Submit the moved-object check (:func:`moved_objects`); its result drops their candidates."""
        from server.jobs import Job

        st = self.state
        if st.status != "ready" or not st.grasp_object:
            return
        job = Job(
            "moved",
            moved_objects,
            (st.scanned_positions, {n: np.array(p, dtype=float) for n, p in positions.items()}, frozenset(held or ())),
        )
        self.jobs.submit(job, functools.partial(self.drop, st))

    def drop(self, st: PerceptionState, moved: Any) -> bool:
        """Remove the candidates of ``moved`` objects from ``st`` if it is still the current state."""
        if not isinstance(moved, frozenset) or self.state is not st or not moved:
            return False
        keep = [i for i, o in enumerate(st.grasp_object) if o not in moved]
        if len(keep) == len(st.grasp_object):
            return False
        self._seq += 1
        idx = np.array(keep, dtype=int)
        self.state = replace(
            st,
            seq=self._seq,
            grasp_p=_ro(st.grasp_p[idx].reshape(-1, 3)),
            grasp_R=_ro(st.grasp_R[idx].reshape(-1, 3, 3)),
            scores=_ro(st.scores[idx]),
            widths_m=_ro(st.widths_m[idx]),
            grasp_object=tuple(st.grasp_object[i] for i in keep),
            scanned_positions={n: p for n, p in st.scanned_positions.items() if n not in moved},
            message=f"{len(keep)} candidates ({', '.join(sorted(moved))} moved)",
        )
        return True

    def drop_moved(self, positions: dict[str, FloatArray], held: set[str] | None = None) -> bool:
        """Synchronous :meth:`check_moved` (tests): True if anything changed."""
        st = self.state
        if st.status != "ready" or not st.grasp_object:
            return False
        return self.drop(st, moved_objects(st.scanned_positions, positions, frozenset(held or ())))

    # ---------------------------------------------------------------- work
    def _publish(self, gen: int, **kw: Any) -> None:
        if gen != self._generation:
            return
        self._seq += 1
        self.state = replace(self.state, seq=self._seq, **kw)

    def _on_progress(self, gen: int, p: tuple[str, float, str]) -> None:
        self._publish(gen, status=p[0], progress=p[1], message=p[2])

    def _on_result(self, gen: int, res: Any) -> None:
        from server.jobs import JobFailed

        if isinstance(res, JobFailed):  # a failed scan must not kill the session: report it
            logger.error("perception failed: %s", res.message)
            self._publish(gen, status="failed", progress=0.0, message=res.message)
            return
        self._publish(gen, **res)
        if gen == self._generation:
            logger.info("perception ready in %.1f s: %s", res["report"]["total_s"], self.state.message)


def _grasps_cached(
    scene: Scene, scan_key: str, points: FloatArray, normals: FloatArray, G: Any, bin_centre_m: FloatArray
) -> Any:
    params = grasp_params()
    key = hashlib.sha1(f"{scan_key}:{GRASP_CACHE_VERSION}:{len(points)}:{params!r}".encode()).hexdigest()[:20]
    path = cache_dir() / "grasps" / f"{key}.npz"
    if path.exists():
        try:
            z = np.load(path, allow_pickle=False)
            return _Loaded(z["positions"], z["rotations"], z["scores"], z["widths_m"])
        except Exception:  # a corrupt cache file: recompute
            logger.warning("ignoring unreadable grasp cache %s", path)
    gs = G.grasp_candidates(points, normals, scene, params, bin_centre_m=bin_centre_m)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, positions=gs.positions, rotations=gs.rotations, scores=gs.scores, widths_m=gs.widths_m)
        os.replace(tmp, path)
    except OSError:
        logger.warning("cannot write the grasp cache %s", path)
    return gs


def _label_grasps(
    P: FloatArray, R: FloatArray, points: FloatArray, labels: NDArray[np.int_], names: list[str]
) -> list[str | None]:
    from scipy.spatial import cKDTree

    out: list[str | None] = []
    mask = labels >= 0
    if not np.any(mask) or len(P) == 0:
        return [None] * len(P)
    tree = cKDTree(points[mask])
    lab = labels[mask]
    for p, Rm in zip(P, R, strict=True):
        centre = p + Rm[:, 2] * 0.01  # between the fingers, a little past the TCP
        d, i = tree.query(centre)
        out.append(names[lab[i]] if d < 0.05 else None)
    return out


@dataclass(frozen=True)
class _Loaded:
    positions: FloatArray
    rotations: FloatArray
    scores: FloatArray
    widths_m: FloatArray
