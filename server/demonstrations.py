"""Demonstrations for mode ``learned`` (seed 003 §IV): a recorded trial turned into ``(s, ξ)``.

A demonstration is a recorded trial (tagged ``demonstration``, the assistance switched off). Its
record gives, per tick, the master handle's pose and the objects' poses. :func:`demonstration_of`
keeps the stretch from the first motion (the trial metrics' definition, ``server.metrics``: the
gripper 2 mm or 1° away from its pose at the trial's start) to the first closing of the gripper
(a ``gripper`` command ``close``, or a width at or below :data:`CLOSE_WIDTH_M`; without one, the
end of the record), and resamples the handle's pose features (``control.learned.pose_features``:
position and the world-frame rotation vector from the rest orientation) to ``T`` steps.

The context ``s`` is the target object's position at the end of that stretch: the object the
operator selected (a ``select_object`` command before it), else the object nearest to the gripper,
horizontally, as the cell picks it. It is the object's true pose (the simulation's); the camera
arm's estimate is in the record too (the ``job`` blobs), not used here.

Mode ``coaching`` (seed 004) reads its taught paths the same way (tag :data:`TAUGHT_TAG`) with
``until="end"``: the stretch runs from the first motion to the last (the handle's last sample
more than 2 mm from where it came to rest), whatever the gripper did, since a transport path is
taught holding the object.

A demonstration shorter than :data:`MIN_DURATION_S` or with a gripper path shorter than
:data:`MIN_PATH_M` is refused with why (:class:`DemonstrationRejected`).

What a mode learns on top of its demonstrations and that should outlive its cell (mode coaching's
learned path) is kept in the store by :func:`keep` and read back by :func:`stored_kept`, under the
key the mode derives from the demonstrations (``Mode.kept_key_of``).
"""

from __future__ import annotations

import hashlib
import logging
import pickle
import sqlite3
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol

import numpy as np
import numpy.typing as npt

from control.learned import pose_features, resample
from control.rotations import quat_to_matrix
from records.errors import RecordError, UnknownDataset
from records.reader import Record, Segment, read_record
from records.store import Store, TrialQuery
from server.errors import BadMessage, ModeUnavailable
from server.metrics import MOTION_M, MOTION_RAD

FloatArray = npt.NDArray[np.float64]
logger = logging.getLogger(__name__)

MIN_DURATION_S = 0.5
MIN_PATH_M = 0.05
CLOSE_WIDTH_M = 0.05  # a width command at or below this closes the gripper on an object
#: the handle's rest orientation: the gripper pointing down (π about y), the cell's home pose
R_REST = quat_to_matrix((0.0, 0.0, 1.0, 0.0))


StretchEnd = Literal["close", "end"]
"""Where a demonstration's stretch ends: at the gripper's first closing (seed 003) or at the last motion (seed 004)."""


class DemonstrationRejected(BadMessage):
    """A recorded trial that cannot be a demonstration (too short, no motion, no object); says why."""


@dataclass(frozen=True)
class Demonstration:
    """One demonstration: ``s`` (3,) the target's position (m, W), ``X`` (T, 6) the handle's pose
    features at T uniform steps, ``duration_s`` from the first motion to the gripper's closing."""

    trial_id: str
    target: str
    s: FloatArray
    X: FloatArray
    duration_s: float
    path_m: float


def _cols(seg: Segment, prefix: str) -> FloatArray:
    return np.stack(
        [seg.column(f"{prefix}_{c}").astype(np.float64) for c in ("p_x", "p_y", "p_z", "q_w", "q_x", "q_y", "q_z")],
        axis=1,
    )


def _closing_tick(rec: Record, after: int) -> int | None:
    for tick, kind, data in rec.events:
        if kind != "command" or data.get("type") != "gripper" or int(tick) < after:
            continue
        w = data.get("width_m")
        if data.get("command") == "close" or (w is not None and float(w) <= CLOSE_WIDTH_M):
            return int(tick)
    return None


def _selected(rec: Record, before: int) -> str | None:
    chosen = None
    for tick, kind, data in rec.events:
        if kind == "command" and data.get("type") == "select_object" and int(tick) <= before:
            chosen = str(data.get("object"))
    return chosen


def demonstration_of(
    rec: Record, T: int = 200, R_rest: npt.ArrayLike = R_REST, until: StretchEnd = "close"
) -> Demonstration:
    """The demonstration a trial's record holds (module docstring); raises :class:`DemonstrationRejected`."""
    tid = str(rec.meta.get("id"))
    segs = [s for s in rec.segments if len(s.ticks)]
    if not segs:
        raise DemonstrationRejected(f"trial {tid}: its record has no rows")
    seg = segs[0]  # a demonstration is one mode (the first segment; a mode switch ends it)
    slave = _cols(seg, "slave")
    p0, R0 = slave[0, :3], quat_to_matrix(slave[0, 3:])
    moved = np.linalg.norm(slave[:, :3] - p0, axis=1) > MOTION_M
    for k in np.flatnonzero(~moved):  # the angle only where the position has not told yet
        Rk = quat_to_matrix(slave[k, 3:])
        c = (np.trace(R0.T @ Rk) - 1.0) / 2.0
        if np.arccos(np.clip(c, -1.0, 1.0)) > MOTION_RAD:
            moved[k] = True
    if not moved.any():
        raise DemonstrationRejected(f"trial {tid}: the gripper never moved")
    i0 = int(np.argmax(moved))
    if until == "end":
        handle = _cols(seg, "master")[:, :3]
        away = np.flatnonzero(np.linalg.norm(handle - handle[-1], axis=1) > MOTION_M)
        i1 = len(seg.ticks) - 1 if not len(away) else min(len(seg.ticks) - 1, int(away[-1]) + 1)
    else:
        close = _closing_tick(rec, int(seg.ticks[i0]))
        i1 = len(seg.ticks) - 1 if close is None else int(np.searchsorted(seg.ticks, close, side="right")) - 1
    i1 = max(i0, min(i1, len(seg.ticks) - 1))
    duration = float(seg.t[i1] - seg.t[i0])
    path = float(np.linalg.norm(np.diff(slave[i0 : i1 + 1, :3], axis=0), axis=1).sum())
    if duration < MIN_DURATION_S or path < MIN_PATH_M:
        to = "the last motion" if until == "end" else "the gripper's closing"
        raise DemonstrationRejected(
            f"trial {tid}: a demonstration needs at least {MIN_DURATION_S:g} s and {MIN_PATH_M * 100:g} cm of "
            f"gripper path from the first motion to {to}; this one has {duration:.2f} s "
            f"and {path * 100:.1f} cm"
        )
    objects = [c[len("obj_") : -len("_p_x")] for c in seg.columns if c.startswith("obj_") and c.endswith("_p_x")]
    if not objects:
        raise DemonstrationRejected(f"trial {tid}: no object on the table")
    target = _selected(rec, int(seg.ticks[i1]))
    if target not in objects:
        p_end = slave[i1, :3]
        dist = [float(np.linalg.norm(_cols(seg, f"obj_{o}")[i1, :2] - p_end[:2])) for o in objects]
        target = objects[int(np.argmin(dist))]
    s = _cols(seg, f"obj_{target}")[i1, :3]
    master = _cols(seg, "master")[i0 : i1 + 1]
    feats = np.stack([pose_features(m[:3], quat_to_matrix(m[3:]), R_rest) for m in master])
    X = resample(seg.t[i0 : i1 + 1], feats, T)
    return Demonstration(trial_id=tid, target=target, s=s, X=X, duration_s=duration, path_m=path)


@dataclass(frozen=True, eq=False)
class DemonstrationSet:
    """The dataset D a mode ``learned`` execution runs on: ``S`` (N, 3) contexts, ``X`` (N, T, 6)
    the resampled pose features, ``durations_s`` (N,), the trials' ids and a ``version``: the first
    12 hex digits of the SHA-1 of the sorted ids and T, so that the same demonstrations give the
    same version in every session and a change of the set (or of T) a new one. ``dataset`` names the store's
    dataset it was drawn from (``{"name", "version"}``, the dataset's own numbered version), None
    for every tagged trial of the scene."""

    S: FloatArray
    X: FloatArray
    durations_s: FloatArray
    trial_ids: tuple[str, ...]
    version: str
    dataset: dict[str, Any] | None = None

    @property
    def n(self) -> int:
        return len(self.trial_ids)

    @classmethod
    def of(cls, demos: Iterable[Demonstration], dataset: dict[str, Any] | None = None) -> DemonstrationSet:
        ds = sorted(demos, key=lambda d: d.trial_id)
        if not ds:
            raise DemonstrationRejected("no demonstrations")
        ids = tuple(d.trial_id for d in ds)
        return cls(
            S=np.stack([d.s for d in ds]),
            X=np.stack([d.X for d in ds]),
            durations_s=np.array([d.duration_s for d in ds]),
            trial_ids=ids,
            version=hashlib.sha1("\n".join((*ids, f"T={ds[0].X.shape[0]}")).encode()).hexdigest()[:12],
            dataset=None if dataset is None else dict(dataset),
        )


TAG = "demonstration"
TAUGHT_TAG = "taught_path"  # mode coaching's taught paths (seed 004 §2)
Cache = dict[tuple[str, int, str], Demonstration | str]


def load(
    store: Store,
    scene: str,
    T: int,
    cache: Cache,
    executions_of: str = "",
    *,
    tag: str = TAG,
    until: StretchEnd = "close",
    among: Collection[str] | None = None,
) -> tuple[list[Demonstration], dict[str, str]]:
    """The usable demonstrations of ``scene`` in ``store`` (trials tagged ``tag`` and, when
    ``among`` is given, among those ids (a dataset's trials), finished,
    recorded with the assistance switched off, or aggregated executions: trials that started in
    mode ``executions_of``, whose cue was on) and, by trial id, why each other tagged one was
    refused. ``cache`` keeps what a finished record gave (a demonstration or the reason), by id,
    ``T`` and ``until``; a record that cannot be read yet (still being written) is tried again next time."""
    usable: list[Demonstration] = []
    refused: dict[str, str] = {}
    for tid in store.trial_ids(TrialQuery(tag=(tag,))):
        if among is not None and tid not in among:
            continue
        row = store.get_trial(tid)
        if row.get("scene") != scene:
            continue
        if row.get("status") == "recording":
            refused[tid] = "still recording"
            continue
        got = cache.get((tid, T, until))
        if got is None:
            execution = bool(executions_of) and row.get("mode") == executions_of
            if not execution and any(bool(v) for v in (row.get("assistance") or {}).values()):
                got = "recorded with the assistance on (a demonstration needs it all off: τ = 0)"
            else:
                try:
                    got = demonstration_of(read_record(Path(row["record_path"])), T, until=until)
                except DemonstrationRejected as exc:
                    got = exc.message
                except (OSError, RecordError) as exc:
                    refused[tid] = f"its record cannot be read ({exc})"
                    continue
            cache[(tid, T, until)] = got
        if isinstance(got, str):
            refused[tid] = got
        else:
            usable.append(got)
    return usable, refused


class DemonstrationMode(Protocol):
    """What :func:`for_mode` reads of a mode class (``server.modes.base.Mode``)."""

    name: ClassVar[str]
    demonstration_tag: ClassVar[str]
    demonstration_until: ClassVar[StretchEnd]
    demonstration_noun: ClassVar[str]


def for_mode(
    store: Store,
    scene: str,
    mode: type[DemonstrationMode],
    T: int,
    cache: Cache,
    dataset: tuple[str, int | None] | None = None,
) -> DemonstrationSet:
    """The usable demonstrations of ``mode`` (its tag and stretch end, resampled to ``T``; with
    ``dataset`` (name, version or None for its latest) only the store dataset's trials), or
    :class:`~server.errors.ModeUnavailable` saying how many tagged trials there are and why each
    was refused; a dataset the store lacks is ``unknown_dataset``."""
    among: set[str] | None = None
    source: dict[str, Any] | None = None
    if dataset is not None:
        try:
            ds = store.dataset(*dataset)
        except UnknownDataset as exc:
            raise BadMessage(f"{exc.message} (GET /datasets lists them)", code="unknown_dataset") from None
        among = set(ds["trials"])
        source = {"name": ds["name"], "version": int(ds["version"])}
    usable, refused = load(
        store,
        scene,
        T,
        cache,
        executions_of=mode.name,
        tag=mode.demonstration_tag,
        until=mode.demonstration_until,
        among=among,
    )
    if usable:
        return DemonstrationSet.of(usable, dataset=source)
    why = "; ".join(f"{tid}: {reason}" for tid, reason in list(refused.items())[:5])
    more = f" (and {len(refused) - 5} more)" if len(refused) > 5 else ""
    end = "the last motion" if mode.demonstration_until == "end" else "the gripper's closing"
    of = "" if source is None else f" among the trials of dataset {source['name']!r} (version {source['version']})"
    raise ModeUnavailable(
        f"mode {mode.name!r} needs {mode.demonstration_noun}: trials of scene {scene!r}{of} tagged "
        f"{mode.demonstration_tag!r}, recorded with the assistance switched off (tune assist_constraints, "
        f"assist_guidance and assist_mode_cue false), from the first motion to {end}; "
        + (f"{len(refused)} tagged trial(s) refused: {why}{more}" if refused else "there are none")
    )


class KeepingMode(Protocol):
    """What :func:`stored_kept` reads of a mode class (``server.modes.base.Mode``)."""

    needs_demonstrations: ClassVar[bool]

    @classmethod
    def kept_key_of(cls, demos: DemonstrationSet) -> str | None: ...


def stored_kept(
    store: Store, scene: str, demos: DemonstrationSet, modes: Mapping[str, type[KeepingMode]]
) -> list[tuple[str, bytes]]:
    """``(mode, pickled)`` for each of ``modes`` whose instance on ``demos`` kept something in the
    store (``Mode.kept_key_of``: mode coaching's learned path under its dataset's version)."""
    out = []
    for name, m in modes.items():
        key = m.kept_key_of(demos) if m.needs_demonstrations else None
        if key is None:
            continue
        try:
            blob = store.kept(scene, name, key)
        except sqlite3.Error as exc:
            logger.error("cannot read what mode %s kept: %s", name, exc)
            continue
        if blob is not None:
            out.append((name, blob))
    return out


def keep(store: Store, scene: str, mode: str, key: str, kept: Any) -> None:
    """Store what a cell's mode kept (``Mode.kept``) under its ``Mode.kept_key``, pickled."""
    try:
        store.put_kept(scene, mode, key, pickle.dumps(kept, protocol=pickle.HIGHEST_PROTOCOL))
    except (sqlite3.Error, pickle.PicklingError) as exc:
        logger.error("cannot keep what mode %s learned: %s", mode, exc)


__all__ = [
    "DemonstrationMode",
    "KeepingMode",
    "keep",
    "stored_kept",
    "for_mode",
    "CLOSE_WIDTH_M",
    "TAG",
    "TAUGHT_TAG",
    "Cache",
    "StretchEnd",
    "load",
    "DemonstrationSet",
    "MIN_DURATION_S",
    "MIN_PATH_M",
    "R_REST",
    "Demonstration",
    "DemonstrationRejected",
    "demonstration_of",
]
