"""The MCAP messages of a record's columns: their JSON schemas (Foxglove's and ours) and layouts.

A segment's columns (``records.columns``) feed these channels, each message JSON:

- ``<prefix>/tf``: ``foxglove.FrameTransforms``, one message per tick with a transform from
  ``world`` to each pose of the columns (child frames ``hand``, ``master``, ``slave``,
  ``obj_<name>``), rotation ``x, y, z, w`` (the record stores ``w`` first). One message for all
  the poses, not one channel per pose: the ``mcap`` writer costs about 15 µs a message, and a
  60 s trial at 1 kHz with one message per pose was 660,000 messages (15 s to export);
- ``<prefix>/cues``: ``teleop.Cues``: the wrenches as ``{force, torque}``, ``vibration`` [4],
  ``H``, ``H_terms`` (the ``H_<term>`` columns), ``gripper_width_m``, ``flags`` (0/1 as recorded),
  ``mode`` (the ``mode_<name>`` columns);
- ``<prefix>/joints``: ``teleop.Joints``: ``q`` [6], ``cam_q`` [6];
- ``<prefix>/events``: ``teleop.Event``: ``tick``, ``kind``, ``data``.

A message holds the fields its segment records. A :class:`Layout` is a ``%``-format template of
one channel's message for one segment, filled with ``(sec, nsec[, tick], *values)`` per tick:
building JSON text this way costs a fraction of ``json.dumps`` of a dict.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from records import columns as rc

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
_NUM = {"type": "number"}
_VEC3 = {"type": "object", "title": "foxglove.Vector3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_WRENCH = {"type": "object", "properties": {"force": _VEC3, "torque": _VEC3}}
_NUMBERS = {"type": "array", "items": _NUM}
_NAMED_NUMBERS = {"type": "object", "additionalProperties": _NUM}
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose in a reference frame",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {
                "title": "foxglove.Pose",
                "type": "object",
                "properties": {
                    "position": _VEC3,
                    "orientation": {
                        "title": "foxglove.Quaternion",
                        "type": "object",
                        "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM},
                    },
                },
            },
        },
    },
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms",
        "description": "An array of FrameTransform messages (here: every pose of one tick, from world)",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "transforms": {
                "type": "array",
                "items": {
                    "title": "foxglove.FrameTransform",
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "parent_frame_id": {"type": "string"},
                        "child_frame_id": {"type": "string"},
                        "translation": _VEC3,
                        "rotation": {
                            "title": "foxglove.Quaternion",
                            "type": "object",
                            "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM},
                        },
                    },
                },
            },
        },
    },
    "teleop.Cues": {
        "title": "teleop.Cues",
        "description": "The haptic cues of one tick (N, N m; vibration levels 0..1; flags 0/1)",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "tick": {"type": "integer"},
            **{w: _WRENCH for w in rc.WRENCHES},
            "vibration": _NUMBERS,
            "H": _NUM,
            "H_terms": _NAMED_NUMBERS,
            "gripper_width_m": _NUM,
            "flags": {"type": "object", "properties": {f: _NUM for f in rc.FLAGS}},
            "mode": _NAMED_NUMBERS,
        },
    },
    "teleop.Joints": {
        "title": "teleop.Joints",
        "description": "Joint angles (rad) of the gripper arm (q) and the camera arm (cam_q)",
        "type": "object",
        "properties": {"timestamp": _TIME, "tick": {"type": "integer"}, "q": _NUMBERS, "cam_q": _NUMBERS},
    },
    "teleop.Event": {
        "title": "teleop.Event",
        "description": "A trial event or an applied command",
        "type": "object",
        "properties": {"timestamp": _TIME, "tick": {"type": "integer"}, "kind": {"type": "string"}, "data": {}},
    },
}


class Col(int):
    """A leaf of a message layout: the index of the segment column that fills it."""


class TimeCol(Col):
    """A leaf filled with the tick's integer ``sec`` or ``nsec`` (virtual columns after the segment's)."""


@dataclass(frozen=True)
class Layout:
    """How one channel's messages are made from one segment's rows: ``fast % (sec, nsec[, tick], *values)``."""

    topic: str
    schema: str
    fast: str  # values formatted %.9g (a float32 read back exactly); all values finite
    slow: str  # values as pre-formatted text (non-finite ones as null)
    cols: NDArray[np.intp]
    with_tick: bool


def _render(obj: Any, leaf: str, cols: list[int]) -> str:
    if isinstance(obj, TimeCol):
        cols.append(int(obj))
        return "%d" if leaf != "%s" else "%s"
    if isinstance(obj, Col):
        cols.append(int(obj))
        return leaf
    if isinstance(obj, dict):
        return (
            "{"
            + ",".join(json.dumps(k).replace("%", "%%") + ":" + _render(v, leaf, cols) for k, v in obj.items())
            + "}"
        )
    if isinstance(obj, list):
        return "[" + ",".join(_render(v, leaf, cols) for v in obj) + "]"
    return json.dumps(obj).replace("%", "%%")


def _layout(topic: str, schema: str, body: dict[str, Any], with_tick: bool) -> Layout:
    head = '{"timestamp":{"sec":%d,"nsec":%d}' + (',"tick":%d' if with_tick else "")
    cols: list[int] = []
    rest = _render(body, "%.9g", cols)[1:]
    slow = _render(body, "%s", [])[1:]
    return Layout(topic, schema, head + "," + rest, head + "," + slow, np.array(cols, np.intp), with_tick)


def message_layouts(columns: Sequence[str], prefix: str) -> list[Layout]:
    """The channels a segment with ``columns`` feeds and how (module docstring, MCAP)."""
    ix = {c: Col(i) for i, c in enumerate(columns)}
    sec, nsec = TimeCol(len(columns)), TimeCol(len(columns) + 1)  # (see TimeCol)
    out = []
    transforms = []
    for p in rc.poses_in(columns):
        c = {s: ix[f"{p}_{s}"] for s in rc.POSE_SUFFIXES}
        transforms.append(
            {
                "timestamp": {"sec": sec, "nsec": nsec},
                "parent_frame_id": "world",
                "child_frame_id": p,
                "translation": {"x": c["p_x"], "y": c["p_y"], "z": c["p_z"]},
                "rotation": {"x": c["q_x"], "y": c["q_y"], "z": c["q_z"], "w": c["q_w"]},  # wxyz → xyzw
            }
        )
    if transforms:
        out.append(_layout(f"{prefix}/tf", "foxglove.FrameTransforms", {"transforms": transforms}, False))
    cues: dict[str, Any] = {}
    for w in rc.wrenches_in(columns):
        c = {s: ix[f"{w}_{s}"] for s in rc.WRENCH_SUFFIXES}
        cues[w] = {
            "force": {"x": c["fx"], "y": c["fy"], "z": c["fz"]},
            "torque": {"x": c["tx"], "y": c["ty"], "z": c["tz"]},
        }
    vib = [f"vib_{i}" for i in range(4)]
    if all(v in ix for v in vib):
        cues["vibration"] = [ix[v] for v in vib]
    for k in ("H", "gripper_width_m"):
        if k in ix:
            cues[k] = ix[k]
    h_terms = {c[2:]: ix[c] for c in columns if c.startswith("H_")}
    if h_terms:
        cues["H_terms"] = h_terms
    flags = {f: ix[f] for f in rc.FLAGS if f in ix}
    if flags:
        cues["flags"] = flags
    mode = {c[5:]: ix[c] for c in columns if c.startswith("mode_")}
    if mode:
        cues["mode"] = mode
    if cues:
        out.append(_layout(f"{prefix}/cues", "teleop.Cues", cues, True))
    joints = {}
    for name, cols in (("q", [f"q{i}" for i in range(1, 7)]), ("cam_q", [f"cam_q{i}" for i in range(1, 7)])):
        if all(c in ix for c in cols):
            joints[name] = [ix[c] for c in cols]
    if joints:
        out.append(_layout(f"{prefix}/joints", "teleop.Joints", joints, True))
    return out


def json_number(v: float) -> str:
    """A value as JSON: ``%.9g`` (a float32 read back exactly), null if not finite."""
    return f"{v:.9g}" if math.isfinite(v) else "null"
