"""Ended trials written straight into a store, their training metrics already kept (no record is
read): the REST tests' fixtures of training and identity."""

from __future__ import annotations

from records.store import Store, new_trial_id

T0 = 1_800_000_000.0


def ended_trial(
    store: Store,
    k: int,
    operator: str,
    time_s: float,
    metrics: dict[str, float],
    *,
    exercise: str = "drill",
    tags: tuple[str, ...] = (),
    success: bool = True,
) -> str:
    """A complete trial of ``exercise`` started ``k`` s after ``T0`` by ``operator`` (made if new)."""
    tid = new_trial_id(T0 + k)
    op = store.operator(operator, create=True)["id"]
    store.trial_started(
        {
            "id": tid,
            "session": "s",
            "scene": "romans_cell",
            "seed": 0,
            "mode": "teleop",
            "task": "cube",
            "started": T0 + k,
            "record": str(store.record_path(tid)),
            "exercise": exercise,
            "operator_id": op,
            "tags": list(tags),
        }
    )
    reason = "completed" if success else "stopped"
    store.trial_ended(tid, {"reason": reason, "completion_time_s": time_s, "success": success}, "complete")
    store.set_trial_metrics(tid, metrics)
    return tid
