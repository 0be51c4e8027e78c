"""The wire protocol of the console: every websocket message as a pydantic model.

Normative description: ``docs/protocol.md``; JSON Schema: ``docs/protocol.schema.json``
(regenerate with ``python -m server.protocol --schema > docs/protocol.schema.json``).

Conventions (``docs/conventions.md``): SI units (m, rad, s, N, N·m), world frame W,
quaternions (w, x, y, z).

Client → server messages are validated strictly: unknown fields, wrong JSON types
(``"1.0"`` or ``true`` for a number), wrong array lengths, NaN/Infinity literals and numbers
that overflow a double (``1e999``) are ``bad_message``; well-formed values outside their
range are ``out_of_range``; an unknown mode name is ``unknown_mode``. Integers are accepted
where floats are expected.
"""

from __future__ import annotations

import importlib
import json
import math
import sys
from collections.abc import Callable, Iterator
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from server.errors import BadMessage, ConsoleError, OutOfRange, UnknownMode

PROTOCOL_VERSION = 1

#: Stable wire error codes (``error.code``) and what each means.
ERROR_CODES: dict[str, str] = {
    "bad_message": "malformed JSON, not an object, missing or unknown type, unknown field, "
    "wrong type or array length, NaN/Infinity or an overflowing number",
    "out_of_range": "a well-formed value outside its allowed range",
    "not_controller": "a motion command from a client that does not hold control",
    "control_taken": "take_control while another client holds control",
    "wrong_clock": "a command the session's clock does not allow (step outside lockstep)",
    "unknown_session": "no session with this id",
    "unknown_scene": "no scene with this name",
    "unknown_mode": "no mode with this name",
    "mode_unavailable": "a mode that cannot be entered now (mode learned with no usable demonstrations, "
    "mode coaching with no taught path): "
    "the mode is not entered",
    "unknown_object": "no object with this name in the session's cell",
    "unknown_exercise": "trial_start with an exercise neither built in nor stored (GET /exercises)",
    "unknown_dataset": "mode with a dataset (or version) the store does not hold (GET /datasets)",
    "estop_engaged": "a motion command while the emergency stop is engaged",
    "rate_limited": "more than the allowed messages per second: the excess was dropped",
    "frame_too_large": "a websocket frame above the size limit: it was dropped",
    "unauthorized": "missing or wrong token, or a refused cross-origin request",
    "forbidden": "a trainee's token asking for another operator's session or data, or an instructor's action",
    "cell_crashed": "the session's cell process died; reset starts a fresh one",
    "session_closing": "the session is being closed",
    "recording_failed": "the trial's record could not be written (disk full, unwritable data directory): "
    "the loop goes on, the trial ends incomplete",
    "internal": "a server bug; the message says what failed",
}
ErrorCode = Literal[
    "bad_message",
    "out_of_range",
    "not_controller",
    "control_taken",
    "wrong_clock",
    "unknown_session",
    "unknown_scene",
    "unknown_mode",
    "mode_unavailable",
    "unknown_object",
    "unknown_exercise",
    "unknown_dataset",
    "estop_engaged",
    "rate_limited",
    "frame_too_large",
    "unauthorized",
    "forbidden",
    "cell_crashed",
    "session_closing",
    "recording_failed",
    "internal",
]

# Limits of client messages (SI units).
POSITION_LIMIT_M = 10.0
QUAT_NORM_MIN = 0.5
QUAT_NORM_MAX = 2.0
FORCE_LIMIT_N = 200.0
TORQUE_LIMIT_NM = 20.0
GRIPPER_WIDTH_MAX_M = 0.10
RATE_MIN_HZ = 1.0
RATE_MAX_HZ = 120.0
STEP_MAX = 100_000
SEED_MAX = 2**63 - 1
NAME_MAX_LEN = 64
TUNE_MAX_KEYS = 32


# --------------------------------------------------------------------------------------
# Field types
# --------------------------------------------------------------------------------------


def _as_tuple(v: Any) -> Any:
    """Accept a JSON array (list) or a numpy array where a fixed-length tuple is expected.

    Strict mode would otherwise accept only Python tuples; the elements are still checked
    strictly (numbers only, no strings or booleans).
    """
    if isinstance(v, list):
        return tuple(v)
    if not isinstance(v, (str, bytes, dict, tuple)) and hasattr(v, "tolist"):
        out = v.tolist()
        return tuple(out) if isinstance(out, list) else out
    return v


_Pos = Annotated[float, Field(ge=-POSITION_LIMIT_M, le=POSITION_LIMIT_M)]
Position = Annotated[tuple[_Pos, _Pos, _Pos], BeforeValidator(_as_tuple)]
Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_as_tuple)]
Vec4 = Annotated[tuple[float, float, float, float], BeforeValidator(_as_tuple)]
Vec6 = Annotated[tuple[float, float, float, float, float, float], BeforeValidator(_as_tuple)]


def _normalised_quaternion(q: tuple[float, float, float, float]) -> tuple[float, ...]:
    n = math.sqrt(sum(c * c for c in q))
    if not QUAT_NORM_MIN <= n <= QUAT_NORM_MAX:
        raise PydanticCustomError(
            "out_of_range", f"quaternion norm {n:.6g} outside [{QUAT_NORM_MIN:g}, {QUAT_NORM_MAX:g}]"
        )
    return tuple(c / n for c in q)


Quaternion = Annotated[Vec4, AfterValidator(_normalised_quaternion)]


def _norm_at_most(limit: float, unit: str) -> Callable[[tuple[float, ...]], tuple[float, ...]]:
    def check(v: tuple[float, ...]) -> tuple[float, ...]:
        n = math.sqrt(sum(c * c for c in v))
        if n > limit:
            raise PydanticCustomError("out_of_range", f"magnitude {n:.6g} {unit} above {limit:g} {unit}")
        return v

    return check


def _known_mode(name: str) -> str:
    # Lazy: server.modes imports every mode class (and control/); only a mode message needs it.
    names: tuple[str, ...] = tuple(importlib.import_module("server.modes").MODE_NAMES)
    if name not in names:
        raise PydanticCustomError("unknown_mode", f"unknown mode {name!r} (allowed: {', '.join(names)})")
    return name


# --------------------------------------------------------------------------------------
# Client → server
# --------------------------------------------------------------------------------------


class ClientModel(BaseModel):
    """Base of client → server messages: strict, frozen, no unknown fields, finite floats."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class TakeControl(ClientModel):
    """Ask for control of the slave. Reply: ``ack`` or ``error`` (``control_taken``; ``forbidden``
    for a trainee's ``override``)."""

    type: Literal["take_control"] = "take_control"
    override: bool = Field(
        default=False,
        description="the instructor takes control from whoever holds it (a trainee's token: forbidden)",
    )


class ReleaseControl(ClientModel):
    """Give control back. Reply: ``ack``."""

    type: Literal["release_control"] = "release_control"


class Ping(ClientModel):
    """Reply: ``pong``. Counts as a sign of life for the realtime watchdog."""

    type: Literal["ping"] = "ping"


class HandPose(ClientModel):
    """The operator's hand pose in the world frame W (controller only, fire-and-forget)."""

    type: Literal["hand_pose"] = "hand_pose"
    position: Position = Field(
        description="hand position p_W (x, y, z), m, each in [-10, 10]",
    )
    wxyz: Quaternion = Field(
        description="hand orientation, quaternion (w, x, y, z), norm in [0.5, 2], normalised by the server",
    )


class HandWrench(ClientModel):
    """A wrench the operator's hand applies to the master handle, world frame W."""

    type: Literal["hand_wrench"] = "hand_wrench"
    force: Annotated[Vec3, AfterValidator(_norm_at_most(FORCE_LIMIT_N, "N"))] = Field(
        description="force (fx, fy, fz), N, magnitude at most 200",
    )
    torque: Annotated[Vec3, AfterValidator(_norm_at_most(TORQUE_LIMIT_NM, "N·m"))] = Field(
        description="torque (tx, ty, tz), N·m, magnitude at most 20",
    )


class Clutch(ClientModel):
    """Clutch of the master: ``engaged=true`` decouples master and slave."""

    type: Literal["clutch"] = "clutch"
    engaged: bool = Field(description="true = decoupled (the slave holds still)")


class Gripper(ClientModel):
    """Gripper command: exactly one of ``command`` and ``width_m``."""

    type: Literal["gripper"] = "gripper"
    command: Literal["open", "close"] | None = Field(default=None, description='"open" or "close"')
    width_m: float | None = Field(
        default=None, ge=0.0, le=GRIPPER_WIDTH_MAX_M, description="opening width, m, in [0, 0.10]"
    )

    @model_validator(mode="after")
    def _exactly_one(self) -> Gripper:
        if (self.command is None) == (self.width_m is None):
            raise PydanticCustomError("bad_message", "give exactly one of 'command' (\"open\"|\"close\") and 'width_m'")
        return self


class Mode(ClientModel):
    """Switch the shared-control mode (one of ``server.modes.MODE_NAMES``)."""

    type: Literal["mode"] = "mode"
    mode: Annotated[str, AfterValidator(_known_mode)] = Field(
        description="mode name, one of server.modes.MODE_NAMES (teleop, fixed, guided, ...)",
    )
    dataset: Annotated[str, Field(min_length=1, max_length=200)] | None = Field(
        default=None,
        description="modes learned and coaching: the store's dataset (POST /datasets) whose trials with the "
        "mode's tag are its demonstrations or taught paths; default: every such trial of the scene. "
        "Kept for the mode until the next mode command",
    )
    dataset_version: int | None = Field(
        default=None, ge=1, description="the dataset's version (default: its latest); only with dataset"
    )

    @model_validator(mode="after")
    def _version_needs_dataset(self) -> Mode:
        if self.dataset_version is not None and self.dataset is None:
            raise PydanticCustomError("bad_message", "dataset_version needs dataset")
        return self


class EStop(ClientModel):
    """Emergency stop: ``engaged=true`` freezes the slave for every client until released."""

    type: Literal["estop"] = "estop"
    engaged: bool = Field(description="true = stop engaged")


ObjectName = Annotated[str, Field(min_length=1, max_length=NAME_MAX_LEN)]
#: how far ``reset {bin_offset_m}`` may move the bin on the table from its place in the scene, m per axis
BIN_OFFSET_MAX_M = 0.15
_BinShift = Annotated[float, Field(ge=-BIN_OFFSET_MAX_M, le=BIN_OFFSET_MAX_M)]
BinOffset = Annotated[tuple[_BinShift, _BinShift], BeforeValidator(_as_tuple)]
ObjectList = Annotated[tuple[ObjectName, ...], BeforeValidator(_as_tuple), Field(min_length=1, max_length=16)]


class Reset(ClientModel):
    """Reset the cell (objects, arms, master) with an optional new seed and object set."""

    type: Literal["reset"] = "reset"
    seed: int | None = Field(default=None, ge=0, le=SEED_MAX, description="random seed, integer in [0, 2^63 - 1]")
    objects: ObjectList | None = Field(
        default=None,
        description="names of the objects on the table (the others leave the cell); default: the session's set",
    )
    fixture: Literal["box"] | None = Field(
        default=None,
        description='"box": a 12 x 12 x 16 cm box on the table under the wooden cube, the cube on it '
        "(seed 003's test condition); default: no fixture (a later reset without it removes it)",
    )
    bin_offset_m: BinOffset | None = Field(
        default=None,
        description="[dx, dy] m: the bin moved on the table from its place in the scene, each within "
        f"±{BIN_OFFSET_MAX_M:g} m (seed 004 §4.3's moved goal); refused if it would stand on an object; "
        "default: its place (a later reset without it puts it back)",
    )


class SelectObject(ClientModel):
    """Choose the object that mode ``fixed`` (SF) points the approach axis at."""

    type: Literal["select_object"] = "select_object"
    object: ObjectName = Field(description="object name, one of state.objects")


TuneValue = float | bool | Annotated[str, Field(max_length=NAME_MAX_LEN)]


class Tune(ClientModel):
    """Change gains and thresholds live (``server/tuning.py`` lists the names, units and ranges)."""

    type: Literal["tune"] = "tune"
    params: dict[Annotated[str, Field(max_length=NAME_MAX_LEN)], TuneValue] = Field(
        min_length=1,
        max_length=TUNE_MAX_KEYS,
        description="name -> value; see GET /tunables (e.g. rho_p_N, d0_m, theta0_rad, nu_c, B_lin_Ns_per_m)",
    )


class PlanReset(ClientModel):
    """Mode integral: plan a new approach trajectory from the gripper's pose (seed 000 §III)."""

    type: Literal["plan_reset"] = "plan_reset"


class ModeSubstate(ClientModel):
    """A sub-state of the active mode (mode learned: ``execute``, the learned cue on, or
    ``demonstrate``, the master fully compliant, τ = 0; mode coaching: ``cooperate``,
    ``teach_speed``, ``teach_path`` or ``coach``; ``GET /modes`` lists each mode's)."""

    type: Literal["mode_substate"] = "mode_substate"
    substate: str = Field(min_length=1, max_length=32, description="one of the active mode's sub-states")


class Scan(ClientModel):
    """Scan the cell again and recompute the grasp candidates (``grasps`` follows)."""

    type: Literal["scan"] = "scan"


class TrialStart(ClientModel):
    """Start a timed trial: sort ``cube`` only, or ``all`` objects; or an ``exercise``
    (``server.exercises``: it sets the mode, its settings, the task and a time limit)."""

    type: Literal["trial_start"] = "trial_start"
    task: Literal["cube", "all"] | None = Field(
        default=None, description='"cube" or "all"; with an exercise: its task (leave it out)'
    )
    exercise: str | None = Field(
        default=None,
        min_length=1,
        max_length=64,
        description="an exercise's name (GET /exercises): its mode, settings, task and time limit",
    )
    operator: str | None = Field(
        default=None,
        min_length=1,
        max_length=200,
        description="the operator's name or id (a new name adds an operator to the store)",
    )
    tags: Annotated[tuple[str, ...], BeforeValidator(_as_tuple)] = Field(
        default=(), max_length=32, description="tags of the trial's record, e.g. demonstration, reference"
    )

    @field_validator("tags")
    @classmethod
    def _tags_are_names(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for t in v:
            if not t.strip() or len(t) > 200 or not t.isprintable():
                raise PydanticCustomError("bad_message", "tag {tag}: 1 to 200 printable characters", {"tag": t})
        return v

    @model_validator(mode="after")
    def _task_or_exercise(self) -> TrialStart:
        if self.task is None and self.exercise is None:
            raise PydanticCustomError("bad_message", "give a 'task' (\"cube\"|\"all\") or an 'exercise'")
        return self


class TrialStop(ClientModel):
    """Stop the running trial; its summary arrives as a ``trial`` message."""

    type: Literal["trial_stop"] = "trial_stop"


class Subscribe(ClientModel):
    """Receive ``state`` messages at ``rate_hz`` (wall clock); in lockstep, one state now."""

    type: Literal["subscribe"] = "subscribe"
    rate_hz: float = Field(ge=RATE_MIN_HZ, le=RATE_MAX_HZ, description="rate, Hz, in [1, 120]")


class Step(ClientModel):
    """Lockstep only: advance ``n`` ticks (1 ms each); reply: exactly one ``state``."""

    type: Literal["step"] = "step"
    n: int = Field(ge=1, le=STEP_MAX, description="number of ticks, integer in [1, 100000]")


class GetState(ClientModel):
    """Reply: exactly one ``state`` (the latest snapshot), in any clock."""

    type: Literal["get_state"] = "get_state"


ClientMessage = Annotated[
    (
        TakeControl
        | ReleaseControl
        | Ping
        | HandPose
        | HandWrench
        | Clutch
        | Gripper
        | Mode
        | EStop
        | Reset
        | SelectObject
        | Tune
        | Scan
        | PlanReset
        | ModeSubstate
        | TrialStart
        | TrialStop
        | Subscribe
        | Step
        | GetState
    ),
    Field(discriminator="type"),
]
CLIENT_MESSAGES: tuple[type[ClientModel], ...] = (
    TakeControl,
    ReleaseControl,
    Ping,
    HandPose,
    HandWrench,
    Clutch,
    Gripper,
    Mode,
    EStop,
    Reset,
    SelectObject,
    Tune,
    Scan,
    PlanReset,
    ModeSubstate,
    TrialStart,
    TrialStop,
    Subscribe,
    Step,
    GetState,
)
_BY_TYPE: dict[str, type[ClientModel]] = {m.model_fields["type"].default: m for m in CLIENT_MESSAGES}
MESSAGE_TYPES: tuple[str, ...] = tuple(_BY_TYPE)
#: Messages answered with ``ack{of: type}`` when the session accepted them.
AckedType = Literal[
    "take_control",
    "release_control",
    "mode",
    "estop",
    "reset",
    "select_object",
    "tune",
    "scan",
    "plan_reset",
    "trial_start",
    "trial_stop",
    "subscribe",
]
ACKED_TYPES: frozenset[str] = frozenset(get_args(AckedType))

_client_adapter: TypeAdapter[Any] = TypeAdapter(ClientMessage)


class CreateSessionRequest(BaseModel):
    """Body of ``POST /sessions``; every field optional (the manager's defaults apply)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    scene: str | None = Field(default=None, description="scene name, one of GET /scenes")
    clock: Literal["realtime", "fast", "lockstep"] | None = Field(
        default=None, description='"realtime", "fast" or "lockstep"'
    )
    seed: int | None = Field(default=None, ge=0, le=SEED_MAX, description="integer in [0, 2^63-1]")
    objects: ObjectList | None = Field(default=None, description="objects on the table (default: all of the scene)")
    mode: str | None = Field(default=None, description="initial mode (default teleop)")
    scan: bool | None = Field(
        default=None, description="scan the cell and compute grasp candidates now (default: when a mode needs them)"
    )


# --------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------


def _reject_constant(name: str) -> Any:
    raise BadMessage(f"{name} is not allowed: numbers must be finite")


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise BadMessage(f"number {text[:40]} overflows a double: numbers must be finite")
    return value


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise BadMessage(f"duplicate field {key!r}")
        out[key] = value
    return out


def _non_finite(obj: Any, path: str = "") -> Iterator[str]:
    stack: list[tuple[Any, str]] = [(obj, path)]
    while stack:
        value, where = stack.pop()
        if isinstance(value, float):
            if not math.isfinite(value):
                yield where or "<root>"
        elif isinstance(value, dict):
            stack.extend((v, f"{where}.{k}" if where else str(k)) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, f"{where}[{i}]") for i, v in enumerate(value))


def decode_json(raw: str | bytes) -> Any:
    """Decode one JSON document strictly (finite numbers, no duplicate keys).

    Raises:
        BadMessage: invalid UTF-8 or JSON, NaN/Infinity literals, overflowing numbers,
            duplicate keys, nesting too deep.
    """
    if isinstance(raw, (bytes, bytearray)):
        try:
            text = bytes(raw).decode("utf-8")
        except UnicodeDecodeError as e:
            raise BadMessage(f"message is not valid UTF-8: {e.reason} at byte {e.start}") from None
    else:
        text = raw
    try:
        obj = json.loads(
            text,
            parse_constant=_reject_constant,
            parse_float=_parse_float,
            object_pairs_hook=_no_duplicate_keys,
        )
    except BadMessage:
        raise
    except RecursionError:
        raise BadMessage("message is nested too deeply") from None
    except ValueError as e:  # JSONDecodeError, or an integer with too many digits
        raise BadMessage(f"message is not valid JSON: {e}") from None
    bad = next(_non_finite(obj), None)
    if bad is not None:
        raise BadMessage(f"{bad}: numbers must be finite")
    return obj


def _describe_input(v: Any) -> str:
    text = json.dumps(v) if isinstance(v, (int, float, str, bool, type(None))) else repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _field_description(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> str | None:
    if model is None or not loc or not isinstance(loc[0], str):
        return None
    field = model.model_fields.get(loc[0])
    return field.description if field is not None else None


def _path(msg_type: str | None, loc: tuple[Any, ...]) -> str:
    out = msg_type or "message"
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else f".{part}"
    return out


_RANGE_ERRORS = frozenset(
    {"greater_than", "greater_than_equal", "less_than", "less_than_equal", "out_of_range", "literal_error"}
)


def errors_to_console_error(exc: ValidationError, model: type[BaseModel] | None, msg_type: str | None) -> ConsoleError:
    """Turn a pydantic ``ValidationError`` into ``BadMessage``, ``UnknownMode`` or ``OutOfRange``.

    Structural errors win over ``unknown_mode``, which wins over range errors. The message
    names each field, what was wrong and what is allowed.
    """
    bad: list[str] = []
    modes: list[str] = []
    ranges: list[str] = []
    allowed_fields = ", ".join(k for k in model.model_fields if k != "type") if model is not None else ""
    for err in exc.errors(include_url=False):
        kind = err["type"]
        loc = tuple(err["loc"])
        if msg_type is not None and loc and loc[0] == msg_type:
            loc = loc[1:]  # the discriminated union prefixes the tag
        where = _path(msg_type, loc)
        if kind == "extra_forbidden":
            bad.append(f"{where}: unknown field (allowed: {allowed_fields or 'none'})")
        elif kind == "missing":
            desc = _field_description(model, loc)
            bad.append(f"{where}: missing" + (f" ({desc})" if desc else ""))
        elif kind in ("union_tag_invalid", "union_tag_not_found"):
            bad.append(
                f"unknown or missing 'type' {_describe_input(msg_type)}: allowed types: {', '.join(MESSAGE_TYPES)}"
            )
        elif kind == "unknown_mode":
            modes.append(f"{where}: {err['msg']}")
        elif kind == "bad_message":
            bad.append(f"{where}: {err['msg']}")
        elif kind in _RANGE_ERRORS and not (kind == "literal_error" and not isinstance(err.get("input"), str)):
            desc = _field_description(model, loc)
            got = "" if kind == "out_of_range" else f", got {_describe_input(err.get('input'))}"
            ranges.append(f"{where}: {err['msg']}{got}" + (f" (allowed: {desc})" if desc else ""))
        else:
            desc = _field_description(model, loc)
            bad.append(
                f"{where}: {err['msg']}, got {_describe_input(err.get('input'))}"
                + (f" (expected: {desc})" if desc else "")
            )
    if bad:
        return BadMessage("; ".join(bad[:4]))
    if modes:
        return UnknownMode("; ".join(modes[:4]))
    return OutOfRange("; ".join(ranges[:4]))


def message_type_of(obj: Any) -> str | None:
    """The ``type`` string of a decoded message, or None."""
    if isinstance(obj, dict):
        t = obj.get("type")
        if isinstance(t, str):
            return t
    return None


def validate_client_message(obj: Any) -> ClientModel:
    """Validate a decoded JSON value as a client message (see ``parse_client_message``)."""
    if not isinstance(obj, dict):
        raise BadMessage(f"a message must be a JSON object with a 'type' field, got {type(obj).__name__}")
    msg_type = message_type_of(obj)
    if msg_type is None:
        raise BadMessage("missing or non-string 'type': allowed types: " + ", ".join(MESSAGE_TYPES))
    if msg_type not in _BY_TYPE:
        raise BadMessage(f"unknown message type {msg_type!r}: allowed types: {', '.join(MESSAGE_TYPES)}")
    try:
        msg: ClientModel = _client_adapter.validate_python(obj)
    except ValidationError as e:
        raise errors_to_console_error(e, _BY_TYPE[msg_type], msg_type) from None
    return msg


def recorded_message(obj: dict[str, Any]) -> ClientModel:
    """A message as a trial record holds it (``model_dump(mode="json")`` of a validated message) back
    into its model, without validating it again: it was validated when it arrived, and validating
    again could re-normalise a quaternion by one ulp (re-execution must be exact)."""
    model = _BY_TYPE.get(str(obj.get("type")))
    if model is None:
        raise BadMessage(f"a recorded message of unknown type {obj.get('type')!r}")
    fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in obj.items()}
    return model.model_construct(None, **fields)


def parse_client_message(raw: str | bytes) -> ClientModel:
    """Parse and validate one client → server websocket message.

    Returns one of the ``ClientMessage`` models (``HandPose``, ``Step``, ...), with the
    quaternion of ``HandPose`` normalised.

    Raises:
        BadMessage: malformed JSON, not an object, missing/unknown ``type``, unknown field,
            wrong type or array length, NaN/Infinity literal, overflowing number.
        UnknownMode: a ``mode`` message naming no mode of ``server.modes.MODE_NAMES``.
        OutOfRange: a well-formed value outside its allowed range.
    """
    return validate_client_message(decode_json(raw))


def parse_create_request(raw: bytes) -> CreateSessionRequest:
    """Parse the body of ``POST /sessions`` (empty body = all defaults)."""
    if not raw.strip():
        return CreateSessionRequest()
    obj = decode_json(raw)
    if not isinstance(obj, dict):
        raise BadMessage(f"the body must be a JSON object, got {type(obj).__name__}")
    try:
        return CreateSessionRequest.model_validate(obj)
    except ValidationError as e:
        raise errors_to_console_error(e, CreateSessionRequest, "body") from None


# --------------------------------------------------------------------------------------
# Server → client (for the schema and for tests; the server builds plain dicts)
# --------------------------------------------------------------------------------------


class ServerModel(BaseModel):
    model_config = ConfigDict(extra="forbid")


class WirePose(ServerModel):
    """A pose in the world frame W."""

    position: tuple[float, float, float] = Field(description="p_W, m")
    wxyz: tuple[float, float, float, float] = Field(description="unit quaternion (w, x, y, z)")


class WireTrial(ServerModel):
    """Live trial status."""

    active: bool
    task: Literal["cube", "all"] | None
    elapsed_s: float = Field(description="time since trial_start, s (simulated)")
    started: bool = Field(description="the slave has moved since trial_start")
    grasped: list[str] = Field(description="objects held by the gripper")
    in_bin: list[str] = Field(description="objects inside the bin")
    path_m: float = Field(default=0.0, description="the gripper's path so far, m")
    collisions: int = Field(default=0, description="collision onsets so far (server/metrics.py)")
    peak_force_N: float = Field(default=0.0, description="the operator's peak hand force so far, N")


class WireRecording(ServerModel):
    """The record of the current (or last) trial."""

    state: Literal["off", "recording", "failed"] = Field(
        description="off: no trial recording; recording: the trial's record is being written; failed: it could "
        "not be (the trial ends incomplete, an error recording_failed was sent)"
    )
    trial_id: str | None = Field(description="the trial's id in the store (GET /trials/{id})")
    message: str = Field(description="why recording failed, else empty")


class WireHealth(ServerModel):
    """Loop health."""

    rtf: float = Field(description="real-time factor: simulated s per wall-clock s")
    tick_p50_ms: float = Field(description="median tick compute time, ms")
    tick_p99_ms: float = Field(description="99th percentile tick compute time, ms")
    ticks_per_s: float = Field(description="ticks per wall-clock second")
    late_p99_ms: float = Field(
        default=0.0, description="99th percentile tick lateness (tick start minus its due time) over the run, ms"
    )


class WirePerception(ServerModel):
    """Progress of the scan and grasp detection."""

    status: Literal["none", "scanning", "detecting", "ready", "failed"]
    progress: float = Field(description="0..1")
    message: str
    seq: int = Field(description="increments whenever the candidates change (a grasps message follows)")


class State(ServerModel):
    """One snapshot of the session, as seen by the receiving client."""

    type: Literal["state"] = "state"
    of: Literal["step", "get_state"] | None = Field(
        default=None, description="the request this state answers; null for subscribed states"
    )
    tick: int = Field(description="tick counter (1 tick = 1 ms simulated)")
    t: float = Field(description="simulated time, s")
    clock: Literal["realtime", "fast", "lockstep"]
    mode: str = Field(description="active mode")
    q: tuple[float, float, float, float, float, float] = Field(description="gripper-arm joint positions, rad")
    slave: WirePose = Field(description="gripper TCP frame S in W")
    master: WirePose = Field(description="virtual master handle M, mapped into W")
    hand: WirePose = Field(description="the operator's hand (gizmo) in W")
    H: float = Field(description="constraint cost H(q) of the active mode (dimensionless)")
    H_terms: dict[str, float] = Field(description="terms of H, e.g. joint_limits, singularity")
    tau_c: tuple[float, float, float, float, float, float] = Field(
        description="constraint cue wrench on the master (fx, fy, fz, tx, ty, tz) in W, N and N·m"
    )
    tau: tuple[float, float, float, float, float, float] = Field(
        description="total feedback wrench on the master in W, N and N·m"
    )
    vibration: tuple[float, float, float, float] = Field(description="bracelet motor levels, 0..1")
    gripper_width_m: float = Field(description="gripper opening, m")
    clutch: bool = Field(description="true = master decoupled from slave")
    estop: bool = Field(description="emergency stop engaged")
    controller: bool = Field(description="the receiving client holds control")
    controlled: bool = Field(description="some client holds control")
    watchdog_hold: bool = Field(description="realtime: the controller was silent > 200 ms, the slave holds still")
    trial: WireTrial
    recording: WireRecording
    health: WireHealth
    objects: dict[str, WirePose] = Field(description="world pose of each waste object on the table")
    tau_g: tuple[float, float, float, float, float, float] = Field(
        description="grasp guidance wrench of mode guided (eq. 18) in W, N and N·m; zeros in other modes"
    )
    guide_index: int | None = Field(description="index in grasps.candidates of the guiding (closest) candidate")
    selected_object: str | None = Field(description="mode fixed: the object the approach axis points at")
    bin_offset_m: tuple[float, float] = Field(
        default=(0.0, 0.0), description="[dx, dy] m: the bin's offset from its place in the scene (reset bin_offset_m)"
    )
    perception: WirePerception
    camera: dict[str, Any] | None = Field(
        description="camera arm (seed 000 §III-E): target object, both in the image margin, visible at the last refresh"
    )
    mode_state: dict[str, Any] = Field(
        description="mode-specific values: fixed: lambda (4,), alignment_rad, distance_m; integral: lambda (3,), "
        "lambda_u, f (3,), u, plan_seq"
    )


class WireGrasp(ServerModel):
    position: tuple[float, float, float] = Field(description="TCP position at the grasp, m, W")
    wxyz: tuple[float, float, float, float] = Field(
        description="TCP orientation at the grasp (z = approach, x = closing), W"
    )
    score: float = Field(description="detector score, higher is better")
    width_m: float = Field(description="object width between the fingers, m")
    object: str | None = Field(description="the object the grasp is on, or null")


class Grasps(ServerModel):
    """The grasp candidates (seed 001 §3.1), sent on subscribe and whenever they change."""

    type: Literal["grasps"] = "grasps"
    seq: int
    status: Literal["none", "scanning", "detecting", "ready", "failed"]
    candidates: list[WireGrasp]
    objects: dict[str, tuple[float, float, float]] = Field(
        description="object centres estimated from the point cloud (what mode fixed points at), m, W"
    )


class Plan(ServerModel):
    """Mode integral: the planned approach trajectory (seed 000 Fig. 6), sent when it changes."""

    model_config = ConfigDict(extra="allow")
    type: Literal["plan"] = "plan"
    key: str = Field(description="plan id and correction number; changes with every new plan or correction")
    evaluated: bool = Field(description="the corrector has run on this plan (else H is zeros)")
    u: float = Field(description="current trajectory parameter u in [0, 1]")
    samples: dict[str, list[list[float]]] = Field(description="positions (S, 3) m and wxyz (S, 4) of u in [u, 1]")
    H: list[float] = Field(description="cost H = H_JL + H_S at each sample (seed 000 eq. 18)")
    H_terms: dict[str, list[float]] = Field(description="joint_limits and singularity per sample")
    control_points: dict[str, list[list[float]]] = Field(description="positions (n, 3) and wxyz (n, 4)")
    initial: list[list[float]] = Field(description="the initial plan's positions (S, 3)")
    final_pose: WirePose = Field(description="the pre-grasp pose at u = 1")


class LearnedPath(ServerModel):
    """Mode learned: the predicted distribution at the target (seed 003 eq. 8-13), sent when it is refitted."""

    model_config = ConfigDict(extra="allow")
    type: Literal["learned_path"] = "learned_path"
    key: str = Field(description="changes with every fit (a new dataset, tuning or context)")
    mean: list[list[float]] = Field(description="the mean handle positions (T, 3), m, W, over the phase")
    wxyz: list[list[float]] = Field(description="the mean handle orientations (T, 4)")
    sigma_m: list[float] = Field(description="the largest positional standard deviation per step (T,), m")
    stiffness_N_per_m: list[float] = Field(
        description="the position stiffness per step (T,): the mean eigenvalue of K_p (eq. 13), N/m"
    )
    K_p0: float = Field(description="k_0 of eq. 13 (the stiffness of a step all demonstrations agree on), N/m")
    duration_s: float = Field(description="the phase's duration: the demonstrations' weighted mean, s")
    context: list[float] = Field(description="the context s the distribution was fitted at (3,), m, W")
    dataset_version: str
    n_demos: int


class CoachingPath(ServerModel):
    """Mode coaching: the cycle's learned path (seed 004 eq. 19-28), sent when it changes (a fit, a
    learned cycle, a re-taught path, a tuning)."""

    model_config = ConfigDict(extra="allow")
    type: Literal["coaching_path"] = "coaching_path"
    key: str = Field(description="changes with every new path version or tuning")
    points: list[list[float]] = Field(description="the path p_l (n, 3), m, W, over the nominal time")
    k_perp_N_per_m: list[list[float]] = Field(
        description="the stiffness across the path (n, 2) at ρ = 1 (eq. 24): k_o/(Σ_ii + ε), N/m"
    )
    nu: list[float] = Field(description="the learned speed scale ν_l (n,) (eq. 10, 28): below 1 faster than taught")
    zone: list[bool] = Field(description="(n,) where the cycle that made this path coached (ζ > ζ_min)")
    k_max_N_per_m: float = Field(description="k_o/ε: the largest stiffness across the path, N/m")
    duration_s: float = Field(description="the path's nominal duration τ (at ν = 1), s")
    path_version: int = Field(description="0 for the taught path, +1 per learned cycle or re-teaching")
    dataset_version: str
    n_paths: int
    cycles: int


class TrialSummary(ServerModel):
    """Sent once when a trial ends (trial_stop, completion or timeout)."""

    type: Literal["trial"] = "trial"
    summary: dict[str, Any] = Field(description="trial metrics (see docs/protocol.md)")


class Error(ServerModel):
    """A request failed or input was dropped; the connection stays open (except 44xx closes)."""

    type: Literal["error"] = "error"
    code: ErrorCode
    message: str = Field(description="what was wrong and what is allowed")
    of: str | None = Field(default=None, description="type of the client message that failed, when known")


class Pong(ServerModel):
    type: Literal["pong"] = "pong"


class Ack(ServerModel):
    """The session accepted a control message (see ACKED_TYPES)."""

    type: Literal["ack"] = "ack"
    of: AckedType


class Limits(ServerModel):
    max_frame_bytes: int = Field(description="largest accepted frame, bytes")
    max_messages_per_s: float = Field(description="sustained message rate limit")


class WireBox(ServerModel):
    """A box axis-aligned in W."""

    center_m: tuple[float, float, float] = Field(description="centre, m, W")
    half_m: tuple[float, float, float] = Field(description="half sizes along x, y, z of W, m")


class WireRegions(ServerModel):
    """Regions of the cell that a client needs (additive: older servers do not send them)."""

    bin: WireBox = Field(description="the bin region: an object inside it counts as in the bin")
    workspace: WireBox = Field(description="the virtual master's workspace (master and hand coupled 1:1 in W)")


class Hello(ServerModel):
    """First message on every accepted connection."""

    type: Literal["hello"] = "hello"
    protocol: int = Field(description="protocol version")
    session_id: str
    client_id: str
    clock: Literal["realtime", "fast", "lockstep"]
    regions: WireRegions | None = Field(default=None, description="the session's bin and master workspace")
    limits: Limits


ServerMessage = Annotated[
    Hello | State | Grasps | Plan | LearnedPath | CoachingPath | TrialSummary | Error | Pong | Ack,
    Field(discriminator="type"),
]
SERVER_MESSAGES: tuple[type[ServerModel], ...] = (
    Hello,
    State,
    Grasps,
    Plan,
    LearnedPath,
    CoachingPath,
    TrialSummary,
    Error,
    Pong,
    Ack,
)


def export_json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of every message, client → server and server → client."""
    template = "#/$defs/{model}"
    client = TypeAdapter(ClientMessage).json_schema(ref_template=template)
    server = TypeAdapter(ServerMessage).json_schema(ref_template=template)
    create = CreateSessionRequest.model_json_schema(ref_template=template)
    defs: dict[str, Any] = {}
    for part in (client, server, create):
        defs.update(part.pop("$defs", {}))
    defs["ClientMessage"] = client
    defs["ServerMessage"] = server
    defs["CreateSessionRequest"] = create
    for name, schema in defs.items():  # "type" has a default for Python callers, not on the wire
        props = schema.get("properties", {})
        if "type" in props and "const" in props["type"]:
            props["type"].pop("default", None)
            required = schema.setdefault("required", [])
            if "type" not in required:
                required.insert(0, "type")
        if name == "Error":
            schema["properties"]["code"]["description"] = "; ".join(f"{k}: {v}" for k, v in ERROR_CODES.items())
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "Teleoperation console wire protocol",
        "description": f"Protocol version {PROTOCOL_VERSION}; normative text: docs/protocol.md",
        "anyOf": [{"$ref": "#/$defs/ClientMessage"}, {"$ref": "#/$defs/ServerMessage"}],
        "$defs": dict(sorted(defs.items())),
    }


def schema_text() -> str:
    """The committed form of ``docs/protocol.schema.json``."""
    return json.dumps(export_json_schema(), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args != ["--schema"]:
        print("usage: python -m server.protocol --schema > docs/protocol.schema.json", file=sys.stderr)
        return 2
    sys.stdout.write(schema_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
