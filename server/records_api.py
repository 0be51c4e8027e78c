"""The trial records over REST: trials, their series, tags and annotations, exports, datasets,
operators and their sign-in tokens, storage.

``docs/protocol.md`` ("Trial records") is the normative description. Thin by design: a handler
validates the whole request first (query parameters, body: every bad field is listed in one
``bad_query``), then makes one call of the store (``records.store.Store``) or reads one record
(``records.reader``). A rejected request writes nothing.

Errors are ``records.errors.RecordError``\\ s; ``server/app.py`` answers them with
:func:`error_response` (the console's REST error shape, plus ``fields`` for ``bad_query``).
Handlers that only read are sync ``def`` (FastAPI runs them in its thread pool: the store and the
record files block); those with a body are ``async`` and hand the store call to the thread pool.
Exports come from ``records.export``, imported when asked for.

Who may do what (``server.identity``): the instructor everything; a trainee reads their own
trials (their series, export, annotations), sees only their own operator row and nothing of
datasets, tokens or storage, and changes nothing (403 ``forbidden``).
"""

from __future__ import annotations

import asyncio
import dataclasses
import importlib
import json
import logging
import math
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import quote

import numpy as np
from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.concurrency import run_in_threadpool

from records import blockfile as bf
from records import reader
from records.blockfile import Kind
from records.errors import BadQuery, NotReexecutable, RecordCorrupt, RecordError
from records.jsonable import finite
from records.store import FILTER_FIELDS, Store, check_name, parse_paging, parse_query
from server.errors import BadMessage, ServerFault
from server.identity import Principal
from server.protocol import decode_json

logger = logging.getLogger(__name__)

TRIALS_LIMIT = 50  # default page of GET /trials (at most records.store.MAX_PAGE)
EVENTS_LIMIT = 1000  # default events in GET /trials/{id}
EVENTS_MAX = 10_000
SERIES_LIMIT = 1000  # default rows of a series page (1 s of a 1 kHz trial)
SERIES_MAX = 10_000
TAGS_MAX = 100  # tags added or removed by one request
AUTH_PARAMS = ("token",)  # a query parameter of the authentication, allowed everywhere

Fields = list[dict[str, str]]


def error_response(exc: RecordError) -> JSONResponse:
    """The REST answer to ``exc``: ``{"type": "error", "code", "message", "of": null}`` (+ ``fields``)."""
    if exc.status >= 500:
        logger.error("records: %s: %s", exc.code, exc.message)
    body: dict[str, Any] = {"type": "error", "code": exc.code, "message": exc.message, "of": None}
    if isinstance(exc, BadQuery):
        body["fields"] = exc.fields
    return JSONResponse(body, status_code=exc.status)


# ---------------------------------------------------------------------- request bodies


class BodyModel(BaseModel):
    """Base of the records' request bodies: strict, frozen, no unknown fields."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class TagsRequest(BodyModel):
    """Body of ``POST /trials/{id}/tags``: tags to add, then tags to remove."""

    add: list[str] = Field(default_factory=list, max_length=TAGS_MAX, description="tags to add")
    remove: list[str] = Field(default_factory=list, max_length=TAGS_MAX, description="tags to remove")


class DatasetRequest(BodyModel):
    """Body of ``POST /datasets``: the name and the filters (those of ``GET /trials``) of a new version."""

    name: str = Field(description="the dataset's name (a new name starts at version 1)")
    query: dict[str, Any] = Field(default_factory=dict, description="filters; {} = every trial")


class OperatorRequest(BodyModel):
    """Body of ``POST /operators``."""

    name: str = Field(description="the operator's name, unique")


class TokenRequest(BodyModel):
    """Body of ``POST /operators/{id}/tokens`` (optional)."""

    label: str = Field(default="", max_length=200, description="what the token is for, e.g. a workstation")


class AnnotationRequest(BodyModel):
    """Body of ``POST /trials/{id}/annotations``: a note at a time of the trial."""

    t: float = Field(ge=0.0, le=1e6, allow_inf_nan=False, description="s from the trial's start")
    text: str = Field(min_length=1, max_length=2000, description="the note")


M = TypeVar("M", bound=BodyModel)


def _documented(model: type[BodyModel]) -> dict[str, Any]:
    """The OpenAPI entry of a body the handler parses itself (as ``POST /sessions`` does)."""
    return {"requestBody": {"content": {"application/json": {"schema": model.model_json_schema()}}, "required": True}}


def _model_fields(exc: ValidationError, model: type[BaseModel]) -> Fields:
    allowed = ", ".join(model.model_fields)
    out: Fields = []
    for err in exc.errors(include_url=False):
        where = ".".join(str(p) for p in err["loc"]) or "body"
        if err["type"] == "extra_forbidden":
            message = f"unknown field; fields: {allowed}"
        elif err["type"] == "missing":
            message = "missing"
        else:
            message = err["msg"]
        out.append({"field": where, "message": message})
    return out


async def json_object(request: Request) -> dict[str, Any]:
    """The request's body as a JSON object (empty: ``{}``); anything else is a ``bad_query`` on ``body``."""
    raw = await request.body()
    try:
        obj = decode_json(raw) if raw.strip() else {}
    except BadMessage as exc:
        raise BadQuery([{"field": "body", "message": exc.message}]) from None
    if not isinstance(obj, dict):
        raise BadQuery([{"field": "body", "message": f"must be a JSON object, got {type(obj).__name__}"}])
    return obj


async def _body(request: Request, model: type[M], check: Callable[[dict[str, Any]], Fields] | None = None) -> M:
    """The request's JSON body as ``model``; ``check`` adds the errors the model cannot see."""
    obj = await json_object(request)
    bad = check(obj) if check is not None else []
    try:
        body = model.model_validate(obj)
    except ValidationError as exc:
        raise BadQuery(_model_fields(exc, model) + bad) from None
    if bad:
        raise BadQuery(bad)
    return body


def _check_names(values: Any, field: str, what: str) -> Fields:
    if not isinstance(values, list):
        return []
    bad = []
    for k, v in enumerate(values):
        if isinstance(v, str):
            try:
                check_name(v, what)
            except ValueError as exc:
                bad.append({"field": f"{field}.{k}", "message": f"{v!r}: {exc}"})
    return bad


def _check_tags(obj: dict[str, Any]) -> Fields:
    return _check_names(obj.get("add"), "add", "tag") + _check_names(obj.get("remove"), "remove", "tag")


def _check_dataset(obj: dict[str, Any]) -> Fields:
    bad: Fields = []
    name = obj.get("name")
    if isinstance(name, str):
        try:
            check_name(name, "name")
        except ValueError as exc:
            bad.append({"field": "name", "message": str(exc)})
    query = obj.get("query")
    if isinstance(query, dict):
        try:
            parse_query(query)
        except BadQuery as exc:
            bad += [{"field": f"query.{f['field']}", "message": f["message"]} for f in exc.fields]
    return bad


# ---------------------------------------------------------------------- query parameters


class QueryParams:
    """A request's query parameters: the known ones by name; each unknown or repeated one is a bad field."""

    def __init__(self, request: Request, allowed: Sequence[str], repeatable: Iterable[str] = ()) -> None:
        self.values: dict[str, Any] = {}
        self.bad: Fields = []
        many = set(repeatable)
        flagged: set[str] = set()
        for key, value in request.query_params.multi_items():
            if key in AUTH_PARAMS:
                continue
            if key not in allowed:
                if key not in flagged:
                    listed = ", ".join(allowed) or "none"
                    self.bad.append({"field": key, "message": f"unknown parameter; parameters: {listed}"})
                    flagged.add(key)
            elif key in many:
                self.values.setdefault(key, []).append(value)
            elif key in self.values:
                if key not in flagged:
                    self.bad.append({"field": key, "message": "given more than once"})
                    flagged.add(key)
            else:
                self.values[key] = value

    def int(self, key: str, default: int, lo: int, hi: int | None = None) -> int:
        """Parameter ``key`` as an integer in [lo, hi] (``default`` if absent; a bad field if not)."""
        raw = self.values.get(key)
        if raw is None:
            return default
        try:
            value = int(raw)
        except ValueError:
            value = lo - 1
        if value < lo or (hi is not None and value > hi):
            rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
            self.bad.append({"field": key, "message": f"must be an integer {rng}, got {raw!r}"})
            return default
        return value

    def extend(self, exc: BadQuery) -> None:
        self.bad += exc.fields

    def check(self) -> None:
        """Raise the bad fields found so far, if any."""
        if self.bad:
            raise BadQuery(self.bad)


# ---------------------------------------------------------------------- JSON


def _floats(a: np.ndarray) -> list[float | None]:
    """A float array as a JSON list (non-finite values as null)."""
    out: list[float | None] = a.astype(np.float64).tolist()
    if not np.isfinite(a).all():
        out = [v if v is not None and math.isfinite(v) else None for v in out]
    return out


def json_response(obj: Any, status_code: int = 200) -> JSONResponse:
    return JSONResponse(finite(obj), status_code=status_code)


# ---------------------------------------------------------------------- reading a record


def _outline(path: Path) -> dict[str, Any]:
    """A record without its rows: segment declarations (with row counts), events, whether it ended."""
    segments: dict[int, dict[str, Any]] = {}
    events: list[Any] = []
    ended = False
    scan = bf.Scan()
    try:
        for item in reader.iter_record(path, scan):
            if item.kind == Kind.SEGMENT:
                s = item.data
                segments[s.index] = {
                    "index": s.index,
                    "mode": s.mode,
                    "columns": s.columns,
                    "tick0": s.tick0,
                    "rows": 0,
                }
            elif item.kind == Kind.ROWS:
                segments[item.data.segment.index]["rows"] += len(item.data.ticks)
            elif item.kind == Kind.EVENTS:
                events.extend(item.data)
            elif item.kind == Kind.END:
                ended = True
    except (OSError, RecordCorrupt) as exc:
        return {"readable": False, "error": str(exc), "segments": [], "events": [], "ended": False, "torn_bytes": 0}
    return {
        "readable": True,
        "segments": [segments[k] for k in sorted(segments)],
        "events": events,
        "ended": ended,
        "torn_bytes": scan.torn_bytes,
    }


def _series(
    trial_id: str, path: Path, segment: int, columns: list[str] | None, offset: int, limit: int, params: QueryParams
) -> dict[str, Any]:
    """Rows ``offset`` to ``offset + limit`` of one segment of a record (one pass over its blocks)."""
    decl: reader.Segment | None = None
    picks: list[int] = []
    found = 0
    total = 0
    ticks: list[np.ndarray] = []
    times: list[np.ndarray] = []
    values: list[np.ndarray] = []
    try:
        for item in reader.iter_record(path):
            if item.kind == Kind.SEGMENT:
                found += 1
                if item.data.index == segment:
                    decl = item.data
                    names = decl.columns if columns is None else columns
                    unknown = [c for c in names if c not in decl.columns]
                    for c in unknown:
                        params.bad.append(
                            {
                                "field": "columns",
                                "message": f"segment {segment} has no column {c!r} (GET /trials/{trial_id})",
                            }
                        )
                    params.check()
                    picks = [decl.columns.index(c) for c in names]
            elif item.kind == Kind.ROWS and item.data.segment.index == segment:
                rows = item.data
                n = len(rows.ticks)
                lo, hi = max(offset - total, 0), min(offset + limit - total, n)
                if lo < hi:
                    ticks.append(rows.ticks[lo:hi])
                    times.append(rows.t[lo:hi])
                    values.append(rows.values[lo:hi][:, picks])
                total += n
    except (OSError, RecordCorrupt) as exc:
        raise RecordCorrupt(f"trial {trial_id!r} has no readable record: {exc}") from None
    if decl is None:
        have = f"segments 0..{found - 1}" if found else "no segments"
        raise BadQuery([*params.bad, {"field": "segment", "message": f"trial {trial_id!r} has {have}, got {segment}"}])
    params.check()
    names = [decl.columns[k] for k in picks]
    block = np.concatenate(values) if values else np.zeros((0, len(picks)), np.float32)
    return {
        "segment": segment,
        "mode": decl.mode,
        "columns": names,
        "offset": offset,
        "limit": limit,
        "total": total,
        "tick": np.concatenate(ticks).tolist() if ticks else [],
        "t": _floats(np.concatenate(times)) if times else [],
        "values": {name: _floats(block[:, k]) for k, name in enumerate(names)},
    }


# ---------------------------------------------------------------------- exports


def _exporter() -> Any:
    try:
        return importlib.import_module("records.export")
    except ImportError as exc:
        raise ServerFault(f"exports are not available in this console: {exc}") from None


def _export_params(params: QueryParams, export: Any) -> tuple[str, float | None]:
    fmt = params.values.get("format", "parquet")
    formats = tuple(export.FORMATS)
    if fmt not in formats:
        params.bad.append({"field": "format", "message": f"must be one of {', '.join(formats)}, got {fmt!r}"})
    rate_hz: float | None = None
    raw = params.values.get("rate_hz")
    if raw is not None:
        try:
            rate_hz = float(raw)
        except ValueError:
            rate_hz = math.nan
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            params.bad.append({"field": "rate_hz", "message": f"must be a positive number (Hz), got {raw!r}"})
    return fmt, rate_hz


def _content_disposition(filename: str) -> str:
    plain = "".join(c if c.isascii() and c.isprintable() and c not in '"\\;' else "_" for c in filename)
    return f"attachment; filename=\"{plain}\"; filename*=UTF-8''{quote(filename, safe='')}"


def _stream(export: Any, store: Store, ids: list[str], fmt: str, rate_hz: float | None, name: str) -> StreamingResponse:
    chunks: Iterator[bytes] = export.stream(store, ids, fmt, rate_hz=rate_hz)
    return StreamingResponse(
        chunks,
        media_type=export.MEDIA_TYPES[fmt],
        headers={"Content-Disposition": _content_disposition(name + export.DOWNLOAD_SUFFIXES[fmt])},
    )


# ---------------------------------------------------------------------- the routes


def principal_of(request: Request) -> Principal:
    """The principal the router's ``authorize`` dependency found for this request."""
    p = getattr(request.state, "principal", None)
    if not isinstance(p, Principal):
        raise ServerFault("a records route ran without its authorize dependency")
    return p


def own_trial(request: Request, store: Store, trial_id: str) -> dict[str, Any]:
    """The trial, if the request's principal may read it (404 unknown, 403 another operator's)."""
    trial = store.get_trial(trial_id)
    principal_of(request).require_operator(trial["operator_id"], f"trial {trial_id!r}")
    return trial


def own_operator(request: Request, store: Store, id_or_name: str) -> dict[str, Any]:
    """The operator, if the request's principal may read their data (404 unknown, 403 another)."""
    op = store.operator(id_or_name)
    principal_of(request).require_operator(op["id"], f"operator {id_or_name!r}'s data")
    return op


def instructor_only(request: Request, what: str) -> None:
    principal_of(request).require_instructor(what)


def router(store: Store, authorize: Callable[[Request], Principal]) -> APIRouter:
    """The records routes over ``store``; ``authorize`` (raising ``Unauthorized``) guards each one
    and leaves the principal on ``request.state`` (:func:`principal_of`)."""
    api = APIRouter(dependencies=[Depends(authorize)], tags=["records"])

    # ------------------------------------------------------------------ trials
    @api.get("/trials")
    def list_trials(request: Request) -> JSONResponse:
        """One page of trials matching the filters, newest first."""
        p = QueryParams(request, (*FILTER_FIELDS, "limit", "offset"), repeatable=("tag",))
        query = None
        limit = offset = 0
        try:
            query = parse_query({k: v for k, v in p.values.items() if k in FILTER_FIELDS})
        except BadQuery as exc:
            p.extend(exc)
        try:
            limit, offset = parse_paging(p.values.get("limit", TRIALS_LIMIT), p.values.get("offset", 0))
        except BadQuery as exc:
            p.extend(exc)
        p.check()
        assert query is not None
        me = principal_of(request)
        if not me.instructor:  # a trainee's own trials only
            if query.operator is not None:
                own_operator(request, store, query.operator)
            query = dataclasses.replace(query, operator=me.operator_id)
        return json_response(store.list_trials(query, limit, offset))

    @api.get("/trials/{trial_id}")
    def get_trial(trial_id: str, request: Request) -> JSONResponse:
        """The trial, its record's segments (declarations and row counts) and a page of its events."""
        p = QueryParams(request, ("events_offset", "events_limit"))
        ev_offset = p.int("events_offset", 0, 0)
        ev_limit = p.int("events_limit", EVENTS_LIMIT, 0, EVENTS_MAX)
        p.check()
        trial = own_trial(request, store, trial_id)
        outline = _outline(Path(trial["record_path"]))
        events = outline.pop("events")
        segments = outline.pop("segments")
        outline["rows"] = sum(s["rows"] for s in segments)
        return json_response(
            {
                **trial,
                "record": outline,
                "segments": segments,
                "events_total": len(events),
                "events_offset": ev_offset,
                "events_limit": ev_limit,
                "events": events[ev_offset : ev_offset + ev_limit],
            }
        )

    @api.get("/trials/{trial_id}/series")
    def get_series(trial_id: str, request: Request) -> JSONResponse:
        """A page of one segment's rows: ticks, simulated times and the chosen columns."""
        p = QueryParams(request, ("segment", "offset", "limit", "columns"))
        segment = p.int("segment", 0, 0)
        offset = p.int("offset", 0, 0)
        limit = p.int("limit", SERIES_LIMIT, 1, SERIES_MAX)
        columns: list[str] | None = None
        if "columns" in p.values:
            columns = [c.strip() for c in p.values["columns"].split(",")]
            if not all(columns):
                p.bad.append({"field": "columns", "message": "comma-separated column names, none empty"})
        trial = own_trial(request, store, trial_id)
        if p.bad:  # the segment and columns are checked against the record too, in one report
            limit = 0
        return json_response(_series(trial_id, Path(trial["record_path"]), segment, columns, offset, limit, p))

    @api.post("/trials/{trial_id}/tags", openapi_extra=_documented(TagsRequest))
    async def tag_trial(trial_id: str, request: Request) -> JSONResponse:
        """Add, then remove tags (all validated first); the trial's tags."""
        QueryParams(request, ()).check()
        instructor_only(request, "tagging a trial")
        body = await _body(request, TagsRequest, _check_tags)
        tags = await run_in_threadpool(store.tag, trial_id, body.add, body.remove)
        return json_response({"id": trial_id, "tags": tags})

    reexecutions = asyncio.Semaphore(1)  # one at a time: each takes a core for seconds

    @api.post("/trials/{trial_id}/reexecute")
    async def reexecute_trial(trial_id: str, request: Request) -> JSONResponse:
        """Re-execute the trial from its record (its start state, its commands and slow-work results at
        their ticks) in a lockstep cell, in a process of its own, and compare the states tick by tick
        (``server.reexecute``): the report. 409 ``not_reexecutable`` for a record without a start state."""
        QueryParams(request, ()).check()
        trial = await run_in_threadpool(own_trial, request, store, trial_id)
        if trial["status"] == "recording":
            raise NotReexecutable(f"trial {trial_id!r} is still recording")
        async with reexecutions:
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "server.reexecute",
                str(trial["record_path"]),
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE,
            )
            out, err = await proc.communicate()
        try:
            report = json.loads(out.decode().strip().splitlines()[-1])
        except (ValueError, IndexError):
            raise ServerFault(f"re-execution of {trial_id!r} failed: {err.decode()[-2000:]}") from None
        if proc.returncode == 2:
            raise NotReexecutable(f"trial {trial_id!r}: {report.get('error')}")
        return json_response(report)

    @api.delete("/trials/{trial_id}")
    def delete_trial(trial_id: str, request: Request) -> JSONResponse:
        """Delete a trial and its record file (409 while it records)."""
        QueryParams(request, ()).check()
        instructor_only(request, "deleting a trial")
        store.delete_trial(trial_id)
        return json_response({"id": trial_id, "deleted": True})

    @api.get("/trials/{trial_id}/export")
    def export_trial(trial_id: str, request: Request) -> StreamingResponse:
        """The trial's record as a file (``format``), streamed; ``rate_hz`` resamples."""
        p = QueryParams(request, ("format", "rate_hz"))
        export = _exporter()
        fmt, rate_hz = _export_params(p, export)
        p.check()
        own_trial(request, store, trial_id)
        return _stream(export, store, [trial_id], fmt, rate_hz, trial_id)

    # ------------------------------------------------------------------ annotations
    @api.get("/trials/{trial_id}/annotations")
    def list_annotations(trial_id: str, request: Request) -> JSONResponse:
        """The trial's annotations, by time (``t``: s from its start)."""
        QueryParams(request, ()).check()
        own_trial(request, store, trial_id)
        return json_response(store.annotations(trial_id))

    @api.post("/trials/{trial_id}/annotations", status_code=201, openapi_extra=_documented(AnnotationRequest))
    async def annotate(trial_id: str, request: Request) -> JSONResponse:
        """The instructor's note on a trial at a time point (shown in replay)."""
        QueryParams(request, ()).check()
        instructor_only(request, "annotating a trial")
        body = await _body(request, AnnotationRequest)
        note = await run_in_threadpool(store.annotate, trial_id, body.t, body.text, "instructor")
        return json_response(note, status_code=201)

    # ------------------------------------------------------------------ datasets
    @api.get("/datasets")
    def list_datasets(request: Request) -> JSONResponse:
        QueryParams(request, ()).check()
        instructor_only(request, "datasets")
        return json_response(store.datasets())

    @api.post("/datasets", status_code=201, openapi_extra=_documented(DatasetRequest))
    async def define_dataset(request: Request) -> JSONResponse:
        """Save the filters as the next version of the named dataset."""
        QueryParams(request, ()).check()
        instructor_only(request, "datasets")
        body = await _body(request, DatasetRequest, _check_dataset)
        return json_response(await run_in_threadpool(store.define_dataset, body.name, body.query), status_code=201)

    @api.get("/datasets/{name}")
    def get_dataset(name: str, request: Request) -> JSONResponse:
        """A dataset version (default the latest): its filters and its trial ids, oldest first."""
        p = QueryParams(request, ("version",))
        version = p.int("version", 0, 1) if "version" in p.values else None
        p.check()
        instructor_only(request, "datasets")
        return json_response(store.dataset(name, version))

    @api.get("/datasets/{name}/export")
    def export_dataset(name: str, request: Request) -> StreamingResponse:
        """Every trial of a dataset version as one file, streamed."""
        p = QueryParams(request, ("version", "format", "rate_hz"))
        version = p.int("version", 0, 1) if "version" in p.values else None
        export = _exporter()
        fmt, rate_hz = _export_params(p, export)
        p.check()
        instructor_only(request, "datasets")
        ds = store.dataset(name, version)
        return _stream(export, store, list(ds["trials"]), fmt, rate_hz, f"{ds['name']}-v{ds['version']}")

    # ------------------------------------------------------------------ operators, storage
    @api.get("/whoami")
    def whoami(request: Request) -> JSONResponse:
        """Who the request's token signs in: the instructor, or a trainee and their operator."""
        QueryParams(request, ()).check()
        me = principal_of(request)
        op = store.operator(me.operator_id) if me.operator_id is not None else None
        return json_response({"role": me.role, "operator": op})

    @api.get("/operators")
    def list_operators(request: Request) -> JSONResponse:
        """Every operator with their trial count (a trainee: themself only)."""
        QueryParams(request, ()).check()
        me = principal_of(request)
        ops = store.operators()
        return json_response(ops if me.instructor else [o for o in ops if o["id"] == me.operator_id])

    @api.post("/operators", status_code=201, openapi_extra=_documented(OperatorRequest))
    async def add_operator(request: Request) -> JSONResponse:
        QueryParams(request, ()).check()
        instructor_only(request, "adding an operator")
        body = await _body(request, OperatorRequest)
        return json_response(await run_in_threadpool(store.add_operator, body.name), status_code=201)

    @api.delete("/operators/{id_or_name}")
    def delete_operator(id_or_name: str, request: Request) -> JSONResponse:
        """Delete an operator and all their trials (409 while one of them records)."""
        QueryParams(request, ()).check()
        instructor_only(request, "deleting an operator")
        return json_response(store.delete_operator(id_or_name))

    @api.post("/operators/{id_or_name}/tokens", status_code=201, openapi_extra=_documented(TokenRequest))
    async def issue_token(id_or_name: str, request: Request) -> JSONResponse:
        """A new sign-in token for the operator. The answer is the only time the token is shown:
        the store keeps a scrypt digest of it (``records.tokens``)."""
        QueryParams(request, ()).check()
        instructor_only(request, "issuing a token")
        body = await _body(request, TokenRequest) if await request.body() else TokenRequest()
        return json_response(await run_in_threadpool(store.issue_token, id_or_name, body.label), status_code=201)

    @api.get("/operators/{id_or_name}/tokens")
    def list_tokens(id_or_name: str, request: Request) -> JSONResponse:
        """The operator's tokens: id, label, created, revoked; never the token itself."""
        QueryParams(request, ()).check()
        instructor_only(request, "tokens")
        return json_response(store.tokens(id_or_name))

    @api.delete("/operators/{id_or_name}/tokens/{token_id}")
    def revoke_token(id_or_name: str, token_id: str, request: Request) -> JSONResponse:
        """Revoke a token: the next request bearing it is a 401."""
        QueryParams(request, ()).check()
        instructor_only(request, "revoking a token")
        return json_response(store.revoke_token(id_or_name, token_id))

    @api.get("/storage")
    def storage(request: Request) -> JSONResponse:
        QueryParams(request, ()).check()
        instructor_only(request, "storage")
        return json_response(store.storage())

    return api
