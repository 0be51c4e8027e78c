"""Names of a record's per-tick columns (``docs/records.md``), shared by the writer and the exports.

Every segment's columns are :func:`base_columns` (the same for every mode), then ``H_<term>``
for each term of the mode's constraint cost, then ``obj_<name>_…`` poses of the objects present,
then the mode's own cue columns (``Mode.record_columns``). Groups, in W and SI units:

- a pose ``<prefix>``: ``<prefix>_p_x, _p_y, _p_z`` (m) and ``<prefix>_q_w, _q_x, _q_y, _q_z``
  (unit quaternion, scalar first): ``hand`` (the operator's hand), ``master`` (the handle),
  ``slave`` (the gripper's TCP), ``obj_<name>`` (each object's body);
- a wrench ``<prefix>``: ``<prefix>_fx, _fy, _fz`` (N) and ``<prefix>_tx, _ty, _tz`` (N m):
  ``tau`` (the feedback on the master), ``tau_c`` (its constraint cue part), ``tau_g`` (its
  guidance part), ``hand_wrench`` (the operator's hand force and torque on the handle, τ_h);
- joints: ``q1``…``q6`` (the gripper arm), ``cam_q1``…``cam_q6`` (the camera arm), rad;
- ``vib_0``…``vib_3`` (bracelet levels 0..1), ``H``, ``gripper_width_m``, and flags as 0/1:
  ``clutch``, ``estop``, ``hold`` (watchdog), ``decoupled``, ``collision`` (the gripper arm
  touches the environment or a non-task object, ``server.metrics``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

POSE_SUFFIXES = ("p_x", "p_y", "p_z", "q_w", "q_x", "q_y", "q_z")
WRENCH_SUFFIXES = ("fx", "fy", "fz", "tx", "ty", "tz")
POSES = ("hand", "master", "slave")
WRENCHES = ("tau", "tau_c", "tau_g", "hand_wrench")
FLAGS = ("clutch", "estop", "hold", "decoupled", "collision")


def pose(prefix: str) -> list[str]:
    return [f"{prefix}_{s}" for s in POSE_SUFFIXES]


def wrench(prefix: str) -> list[str]:
    return [f"{prefix}_{s}" for s in WRENCH_SUFFIXES]


def base_columns() -> list[str]:
    cols = [f"q{i}" for i in range(1, 7)] + [f"cam_q{i}" for i in range(1, 7)]
    for p in POSES:
        cols += pose(p)
    for w in WRENCHES:
        cols += wrench(w)
    cols += [f"vib_{i}" for i in range(4)] + ["H", "gripper_width_m", *FLAGS]
    return cols


def segment_columns(h_terms: Iterable[str], objects: Iterable[str], mode_columns: Sequence[str]) -> list[str]:
    """The columns of a segment (module docstring)."""
    cols = base_columns() + [f"H_{k}" for k in h_terms]
    for name in objects:
        cols += pose(f"obj_{name}")
    return cols + [f"mode_{c}" for c in mode_columns]


def poses_in(columns: Sequence[str]) -> list[str]:
    """The pose prefixes a segment's columns hold (``hand``, ``master``, ``slave``, ``obj_<name>``...)."""
    have = set(columns)
    out = []
    for c in columns:
        if c.endswith("_p_x"):
            prefix = c[: -len("_p_x")]
            if all(f"{prefix}_{s}" in have for s in POSE_SUFFIXES):
                out.append(prefix)
    return out


def wrenches_in(columns: Sequence[str]) -> list[str]:
    have = set(columns)
    return [w for w in WRENCHES if all(f"{w}_{s}" in have for s in WRENCH_SUFFIXES)]
