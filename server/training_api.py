"""Training over REST: exercises, a trial's score card, an operator's progress (``docs/protocol.md``,
"Training").

- ``GET /exercises``, ``GET /exercises/{name}``: the built-in and the trainers' exercises, each
  with its scoring profile (``server.exercises``);
- ``POST /exercises`` (201), ``PUT /exercises/{name}``, ``DELETE /exercises/{name}``: the
  trainers' own; a bad exercise is a ``bad_query`` (422) listing every bad field, a built-in
  name is a ``conflict`` (409: the built-ins are read-only), an unknown one ``unknown_exercise`` (404);
- ``GET /trials/{id}/score``: the trial's score card against its exercise's reference (``server.training``);
- ``GET /operators/{id_or_name}/progress?exercise=NAME``: the learning curve, best, last, pass
  streak and proficiency.

Trainees (``server.identity``) read the exercises, their own score cards and progress; only the
instructor adds, replaces or deletes an exercise (403 ``forbidden``).

The same shape as ``server.records_api`` (whose request helpers it uses): every bad field of a
request in one answer, nothing written on a rejected request.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from records.errors import BadQuery, Conflict
from records.store import Store
from server import exercises as ex_mod
from server import training
from server.identity import Principal
from server.records_api import QueryParams, instructor_only, json_object, json_response, own_operator, own_trial


async def _exercise_body(request: Request, name: str | None = None) -> ex_mod.Exercise:
    obj = await json_object(request)
    if name is not None:
        if obj.setdefault("name", name) != name:
            raise BadQuery([{"field": "name", "message": f"must be the path's {name!r} (renaming: POST, then DELETE)"}])
    try:
        ex = ex_mod.parse_exercise(obj)
    except ex_mod.ExerciseInvalid as exc:
        raise BadQuery(exc.fields) from None
    if ex.name in ex_mod.BUILTIN:
        raise Conflict(f"{ex.name!r} is a built-in exercise: read-only (give yours another name)")
    return ex


def _with_profile(e: ex_mod.Exercise) -> dict[str, Any]:
    return {**e.to_json(), "profile": e.profile_json()}


def router(store: Store, authorize: Callable[[Request], Principal]) -> APIRouter:
    """The training routes over ``store``; ``authorize`` guards each one."""
    api = APIRouter(dependencies=[Depends(authorize)], tags=["training"])

    @api.get("/exercises")
    def list_exercises(request: Request) -> JSONResponse:
        """Every exercise: the built-in ones, then the trainers' (each with its scoring profile)."""
        QueryParams(request, ()).check()
        return json_response([_with_profile(e) for e in training.all_exercises(store)])

    @api.get("/exercises/{name}")
    def get_exercise(name: str, request: Request) -> JSONResponse:
        QueryParams(request, ()).check()
        return json_response(_with_profile(training.exercise_of(store, name)))

    @api.post("/exercises", status_code=201)
    async def add_exercise(request: Request) -> JSONResponse:
        """A trainer's new exercise (body: the fields of ``GET /exercises/{name}`` but ``builtin``)."""
        QueryParams(request, ()).check()
        instructor_only(request, "adding an exercise")
        ex = await _exercise_body(request)
        await run_in_threadpool(store.put_exercise, ex.name, ex.to_json(), create=True)
        return json_response(_with_profile(ex), status_code=201)

    @api.put("/exercises/{name}")
    async def replace_exercise(name: str, request: Request) -> JSONResponse:
        """Replace a trainer's exercise (its trials keep their scores' exercise by name)."""
        QueryParams(request, ()).check()
        instructor_only(request, "replacing an exercise")
        if name in ex_mod.BUILTIN:
            raise Conflict(f"{name!r} is a built-in exercise: read-only")
        ex = await _exercise_body(request, name)
        await run_in_threadpool(store.put_exercise, name, ex.to_json(), create=False)
        return json_response(_with_profile(ex))

    @api.delete("/exercises/{name}")
    def delete_exercise(name: str, request: Request) -> JSONResponse:
        QueryParams(request, ()).check()
        instructor_only(request, "deleting an exercise")
        if name in ex_mod.BUILTIN:
            raise Conflict(f"{name!r} is a built-in exercise: read-only")
        store.delete_exercise(name)
        return json_response({"name": name, "deleted": True})

    @api.get("/trials/{trial_id}/score")
    def score(trial_id: str, request: Request) -> JSONResponse:
        """The trial's score card: each metric's value, score, weight and colour, overall, pass."""
        QueryParams(request, ()).check()
        own_trial(request, store, trial_id)
        return json_response(training.score_trial(store, trial_id))

    @api.get("/operators/{id_or_name}/progress")
    def progress(id_or_name: str, request: Request) -> JSONResponse:
        """One operator's progress on one exercise (``exercise`` required)."""
        p = QueryParams(request, ("exercise",))
        if "exercise" not in p.values:
            p.bad.append({"field": "exercise", "message": "required: the exercise's name"})
        p.check()
        own_operator(request, store, id_or_name)
        return json_response(training.progress(store, id_or_name, str(p.values["exercise"])))

    return api
