"""The MCAP messages of a record's columns: their JSON schemas (Foxglove's and ours) and layouts.

A segment's columns (``records.columns``) feed these channels, each message JSON:

- ``<prefix>/tf``: ``foxglove.FrameTransforms``, one message per tick with a transform from
  ``world`` to each pose of the columns (child frames ``hand``, ``master``, ``slave``,
  ``obj_<name>``), rotation ``x, y, z, w`` (the record stores ``w`` first). One message for all
  the poses, not one channel per pose: the ``mcap`` writer costs about 15 µs a message, and a
  60 s trial at 1 kHz with one message per pose was 660,000 messages (15 s to export);
- ``<prefix>/cues``: ``teleop.Cues``: the wrenches as ``{force, torque}``, ``vibration`` [4],
  ``H``, ``H_terms`` (the ``H_<term>`` columns), ``gripper_width_m``, ``flags`` (0/1 as recorded),
  ``mode`` (the ``mode_<name>`` columns), and the joints ``q`` [6] and ``cam_q`` [6] (rad; a
  channel of their own was a third more messages, at the writer's cost a message);
- ``<prefix>/events``: ``teleop.Event``: ``tick``, ``kind``, ``data``.

A message holds the fields its segment records. A :class:`Layout` is a bytes template of one
channel's message for one segment: ``%b`` for each value, in :attr:`Layout.cols` order, and
placeholders for the tick's ``sec``, ``nsec`` and ``tick``. :meth:`Layout.messages` fills it for
a block of rows: orjson writes the values' text for the whole block at once (float32 in its
shortest form, which reads back to the same float32; NaN and infinities as ``null``), then each
message is two or three ``bytes.replace`` and one ``%``: a fraction of the cost of formatting
each number in Python.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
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
        "description": "The haptic cues and the joints of one tick (N, N m; vibration 0..1; flags 0/1; rad)",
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
            "q": {**_NUMBERS, "description": "joint angles of the gripper arm, rad"},
            "cam_q": {**_NUMBERS, "description": "joint angles of the camera arm, rad"},
        },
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


class TimeCol(int):
    """A leaf filled with the tick's integer ``sec`` (0) or ``nsec`` (1)."""


_SEC, _NSEC, _TICK = b"\x01", b"\x02", b"\x03"  # (placeholders: never in JSON text)


@dataclass(frozen=True)
class Layout:
    """How one channel's messages are made from one segment's rows (module docstring)."""

    topic: str
    schema: str
    template: bytes  # %b per value (cols order); _SEC, _NSEC, _TICK where the tick's go
    cols: NDArray[np.intp]

    def messages(self, values: NDArray[np.float32], sec: list[int], nsec: list[int], ticks: list[int]) -> list[bytes]:
        """The messages of the rows ``values`` (n, segment columns) at ``sec``, ``nsec``, ``ticks``."""
        n = len(ticks)
        if n == 0:
            return []
        if self.cols.size:
            text = orjson.dumps(np.ascontiguousarray(values[:, self.cols]), option=orjson.OPT_SERIALIZE_NUMPY)
            rows: list[Any] = [tuple(r.split(b",")) for r in text[2:-2].split(b"],[")]
        else:
            rows = [()] * n
        t = self.template
        return [
            t.replace(_SEC, b"%d" % s).replace(_NSEC, b"%d" % ns).replace(_TICK, b"%d" % k) % r
            for s, ns, k, r in zip(sec, nsec, ticks, rows, strict=True)
        ]


def _render(obj: Any, cols: list[int]) -> str:
    if isinstance(obj, TimeCol):
        return (_SEC if obj == 0 else _NSEC).decode()
    if isinstance(obj, Col):
        cols.append(int(obj))
        return "%b"
    if isinstance(obj, dict):
        return "{" + ",".join(json.dumps(k).replace("%", "%%") + ":" + _render(v, cols) for k, v in obj.items()) + "}"
    if isinstance(obj, list):
        return "[" + ",".join(_render(v, cols) for v in obj) + "]"
    return json.dumps(obj).replace("%", "%%")


def _layout(topic: str, schema: str, body: dict[str, Any], with_tick: bool) -> Layout:
    head = {"timestamp": {"sec": TimeCol(0), "nsec": TimeCol(1)}}
    cols: list[int] = []
    text = _render({**head, **body}, cols)
    if with_tick:  # (after the timestamp, like the other fields' order)
        at = text.index("}") + 1
        text = text[:at] + ',"tick":' + _TICK.decode() + text[at:]
    return Layout(topic, schema, text.encode(), np.array(cols, np.intp))


def message_layouts(columns: Sequence[str], prefix: str) -> list[Layout]:
    """The channels a segment with ``columns`` feeds and how (module docstring, MCAP)."""
    ix = {c: Col(i) for i, c in enumerate(columns)}
    sec, nsec = TimeCol(0), TimeCol(1)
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
    for name, cols in (("q", [f"q{i}" for i in range(1, 7)]), ("cam_q", [f"cam_q{i}" for i in range(1, 7)])):
        if all(c in ix for c in cols):
            cues[name] = [ix[c] for c in cols]
    if cues:
        out.append(_layout(f"{prefix}/cues", "teleop.Cues", cues, True))
    return out
