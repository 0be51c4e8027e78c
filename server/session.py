"""A session: one simulated cell, its virtual master, its active mode and its clock.

Contract used by the API (``server/app.py``) and the page (``webui/``):

- ``connect() -> client_id`` / ``disconnect(client_id)`` (a disconnect releases control);
- ``handle(client_id, msg)`` with a parsed ``server.protocol`` model: control messages act at
  once, motion commands are queued for the next tick; raises a ``ConsoleError`` subclass
  (``NotController``, ``ControlTaken``, ``UnknownMode``, ``WrongClock``...) and then changes
  nothing;
- ``step(client_id, n) -> Snapshot`` (lockstep only): applies the queued commands, advances n
  ticks and returns the snapshot after the last one;
- ``snapshot() -> Snapshot``: the latest immutable snapshot, never blocks;
- ``start()`` / ``close()``.

Thread safety: every public method may be called from any thread.
"""
