"""The disk cache of the scan of seed 001 §3.1: a content key, atomic writes, bounded size.

This module owns how a scan is kept between runs: :func:`cache_key` (what determines a scan:
the scan's code, the scene's MJCF and compiled model, the object layout and the parameters),
:func:`save_scan` / :func:`load_scan` (one ``<key>.npz`` per scan, written atomically, read back as a
:class:`perception.scan_result.ScanResult` with ``from_cache=True``), the eviction of all but
the newest :data:`CACHE_MAX_ENTRIES` entries and :func:`default_cache_dir`. No seed equation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
import os
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import open3d as o3d

from perception.errors import ScanError
from perception.scan_params import ScanParams
from perception.scan_result import ScanResult, ViewReport
from scenes import Scene

__all__ = [
    "CACHE_MAX_ENTRIES",
    "FORMAT_VERSION",
    "SOURCE_MODULES",
    "cache_key",
    "default_cache_dir",
    "load_scan",
    "save_scan",
]

#: Bump when the algorithm or the cache layout changes (part of the cache key).
FORMAT_VERSION = 1
#: At most this many scans are kept in the cache directory (the most recently written).
CACHE_MAX_ENTRIES = 32
#: The modules whose source is part of the cache key: the code of the scan (it was one module,
#: ``perception/scan.py``, until the scan was split by concept).
SOURCE_MODULES = (
    "perception.scan",
    "perception.scan_params",
    "perception.scan_result",
    "perception.scan_cache",
    "perception.workspace",
    "perception.viewpoints",
    "perception.depth",
    "perception.registration",
    "perception.scoring",
    "perception.cameras",
    "perception.geom_mesh",
    "control.camera_model",
    "control.ik",
)


def _source(module: str) -> bytes:
    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin is not None, module
    return Path(spec.origin).read_bytes()


def default_cache_dir() -> Path:
    """``$TELEOP_CONSOLE_CACHE/scans`` if the variable is set, else ``~/.cache/teleop-console/scans``."""
    root = os.environ.get("TELEOP_CONSOLE_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "teleop-console") / "scans"


_MODEL_FIELDS = (
    "geom_type",
    "geom_size",
    "geom_pos",
    "geom_quat",
    "geom_bodyid",
    "geom_dataid",
    "geom_group",
    "body_pos",
    "body_quat",
    "body_parentid",
    "jnt_type",
    "jnt_bodyid",
    "jnt_pos",
    "jnt_axis",
    "jnt_range",
    "jnt_qposadr",
    "cam_pos",
    "cam_quat",
    "cam_fovy",
    "cam_bodyid",
    "site_pos",
    "site_quat",
    "site_bodyid",
    "mesh_vert",
    "mesh_face",
)


def cache_key(scene: Scene, data: mujoco.MjData, params: ScanParams) -> str:
    """SHA-256 (hex, 32 chars) of what determines a scan.

    Hashes :data:`FORMAT_VERSION`, the source of the scan's modules (:data:`SOURCE_MODULES`), the
    mujoco and open3d versions, the MJCF text of the cell and arm files, the compiled model's
    geometry and kinematics arrays, ``data.qpos`` (rounded to 1e-9; the gripper arm's joints
    excluded, the scan sets them), the mocap bodies' poses (the bin and the box fixture) and the
    parameters.
    """
    h = hashlib.sha256()
    h.update(f"scan-v{FORMAT_VERSION}|{mujoco.__version__}|{o3d.__version__}|{scene.name}".encode())
    for name in SOURCE_MODULES:
        h.update(_source(name))
    for path in [scene.xml_path, *(scene.xml_path.parent.parent / f for f in scene.spec.arm_files)]:
        h.update(Path(path).read_bytes())
    m = scene.mj_model
    for name in _MODEL_FIELDS:
        a = np.ascontiguousarray(getattr(m, name))
        h.update(name.encode())
        h.update(a.tobytes())
    qpos = np.array(data.qpos, dtype=float)
    qpos[scene.gripper_arm.qpos_adr] = 0.0
    h.update(np.round(qpos, 9).tobytes())
    # the mocap bodies (the bin, which a reset may move; the box fixture)
    h.update(np.round(np.asarray(data.mocap_pos, dtype=float), 9).tobytes())
    h.update(np.round(np.asarray(data.mocap_quat, dtype=float), 9).tobytes())
    h.update(json.dumps(dataclasses.asdict(params), sort_keys=True, default=repr).encode())
    return h.hexdigest()[:32]


_VIEW_FLOATS = (
    "azimuth_rad",
    "elevation_rad",
    "distance_m",
    "fitness",
    "inlier_rmse_m",
    "plane_rmse_m",
    "pose_error_before_m",
    "pose_error_before_deg",
    "pose_error_after_m",
    "pose_error_after_deg",
)


def save_scan(path: Path, res: ScanResult) -> None:
    """Write ``res`` to ``path`` (``.npz``, atomically) and evict the oldest entries of its directory."""
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": FORMAT_VERSION,
        "cache_key": res.cache_key,
        "registration_error": res.registration_error,
        "timings_s": res.timings_s,
        "duration_s": res.duration_s,
        "notes": list(res.notes),
        "view_notes": [v.note for v in res.views],
    }
    arrays = {
        "points": res.points,
        "normals": res.normals,
        "camera_poses": res.camera_poses,
        "view_index": np.array([v.index for v in res.views], dtype=int),
        "view_q": np.array([v.q for v in res.views], dtype=float).reshape(-1, 6),
        "view_n_points": np.array([v.n_points for v in res.views], dtype=int),
        "view_floats": np.array([[getattr(v, f) for f in _VIEW_FLOATS] for v in res.views], dtype=float),
        "meta": np.array(json.dumps(meta)),
    }
    fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _evict(path.parent, keep=path)


def _evict(directory: Path, keep: Path) -> None:
    """Remove the least recently written entries beyond :data:`CACHE_MAX_ENTRIES` (a changed
    module, scene or layout makes a new key; the old entries are never read again)."""
    try:
        entries = sorted(directory.glob("*.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in entries[CACHE_MAX_ENTRIES:]:
            if old != keep:
                old.unlink(missing_ok=True)
    except OSError:  # another process evicting at the same time
        pass


def load_scan(path: Path, key: str) -> ScanResult:
    """The scan stored at ``path`` (``from_cache=True``); ``ScanError`` if it is stale or of another key."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("format") != FORMAT_VERSION or meta.get("cache_key") != key:
            raise ScanError("stale cache entry")
        views = []
        for k in range(len(z["view_index"])):
            fl = dict(zip(_VIEW_FLOATS, (float(x) for x in z["view_floats"][k]), strict=True))
            q = np.array(z["view_q"][k])
            q.setflags(write=False)
            views.append(
                ViewReport(
                    index=int(z["view_index"][k]),
                    q=q,
                    n_points=int(z["view_n_points"][k]),
                    note=meta["view_notes"][k],
                    **fl,  # type: ignore[arg-type]
                )
            )
        return ScanResult(
            points=np.array(z["points"]),
            normals=np.array(z["normals"]),
            views=tuple(views),
            registration_error={k: float(v) for k, v in meta["registration_error"].items()},
            duration_s=float(meta["duration_s"]),
            from_cache=True,
            cache_key=key,
            camera_poses=np.array(z["camera_poses"]),
            timings_s={k: float(v) for k, v in meta["timings_s"].items()},
            notes=tuple(meta["notes"]),
        )
