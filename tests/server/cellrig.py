"""An in-process cell for tests that look inside the tick (simulation, mode, trial).

``LocalCell`` drives a real :class:`server.cell.Cell` (no process, synchronous jobs) with the
same calls a test makes on a lockstep session: ``handle(cid, msg)`` queues the message for the
next tick (a ``tune`` is validated into the whole tuning, as the session does), ``step(cid, n)``
runs ``n`` ticks and returns the snapshot. Control is held from the start.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import scenes
from server import protocol as P
from server import tuning as tuning_mod
from server.cell import Cell, CellSpec, SetControlled, SetTuning
from server.snapshot import Snapshot


class LocalCell:
    def __init__(self, scene: scenes.Scene, tmp_path: Path, **spec: Any) -> None:
        self.cell = Cell(scene, CellSpec(scene=scene.name, clock="lockstep", data_dir=tmp_path, **spec))
        self.cell.submit(SetControlled(True))
        self.tuning = dict(self.cell.tuning)

    def handle(self, _cid: str, msg: Any) -> None:
        if isinstance(msg, P.Tune):
            self.tuning = tuning_mod.validate(self.tuning, dict(msg.params))
            msg = SetTuning(dict(self.tuning))
        self.cell.submit(msg)

    def step(self, _cid: str | None, n: int) -> Snapshot:
        return self.cell.run(n)

    def snapshot(self) -> Snapshot:
        return self.cell.snapshot

    @property
    def sim(self) -> Any:
        return self.cell.sim

    @property
    def mode(self) -> Any:
        return self.cell.mode

    @property
    def trial(self) -> Any:
        return self.cell.trial

    @property
    def perception(self) -> Any:
        return self.cell.perception
