"""The cell's latest snapshot in shared memory: one writer, many readers, never blocking, never torn.

Layout of the buffer (``memfd``, mapped by the cell and by the session)::

    header (64 B, uint64): [latest slot, slot 0 seq, slot 1 seq, slot 0 length, slot 1 length, ...]
    slot 0, slot 1: ``slot_bytes`` each, a snapshot frame (``server.snapshot_frame``; any bytes)

The writer (the cell's tick thread) writes into the slot that is *not* the latest: it makes the
slot's sequence number odd, copies the bytes, stores the length, makes the sequence even again,
then points ``latest`` at the slot. A reader picks ``latest``, reads its sequence (odd: being
written, retry), copies the bytes and reads the sequence again: if it changed, the writer lapped
it (two publishes during one read) and it retries. A reader never takes a lock and never makes the
writer wait. Each header word is one aligned 8-byte store, and x86-64 keeps stores in order; on
weakly ordered CPUs the sequence check still catches a torn copy, as it compares before and after.

The memfd has no name in ``/dev/shm``: the session creates it and hands the descriptor to the
cell over their socket, so a kill -9 of either leaves nothing behind.
"""

from __future__ import annotations

import mmap
import os
import pickle
from typing import Any

import numpy as np

from records import fastpickle
from server.errors import ServerFault, SnapshotTooLarge

HEADER_BYTES = 64
DEFAULT_SLOT_BYTES = 1 << 20
_LATEST, _SEQ0, _LEN0 = 0, 1, 3


dumps = fastpickle.dumps
"""``pickle.dumps`` with numpy arrays as raw bytes (``records.fastpickle``): a snapshot of about 20
small arrays pickles 2 to 3 times as fast, on the tick thread, 250 times a second."""


class SnapshotBuffer:
    """A double-buffered seqlock over a shared mapping; :meth:`create` it, pass :attr:`fd` on."""

    def __init__(self, fd: int, slot_bytes: int) -> None:
        self.fd = fd
        self.slot_bytes = int(slot_bytes)
        self._mm = mmap.mmap(fd, HEADER_BYTES + 2 * self.slot_bytes)
        self._hdr = np.frombuffer(self._mm, dtype=np.uint64, count=8)
        self._view = memoryview(self._mm)
        self.writes = 0
        self.retries = 0

    @classmethod
    def create(cls, slot_bytes: int = DEFAULT_SLOT_BYTES) -> SnapshotBuffer:
        fd = os.memfd_create("teleop-snapshot", os.MFD_CLOEXEC)
        os.ftruncate(fd, HEADER_BYTES + 2 * slot_bytes)
        return cls(fd, slot_bytes)

    # ------------------------------------------------------------------ writer
    def write_bytes(self, data: bytes | memoryview) -> None:
        self.write_parts((data,))

    def write_parts(self, parts: tuple[bytes | memoryview, ...]) -> None:
        """Write the concatenation of ``parts`` as one snapshot, copying each once into the slot."""
        n = sum(len(p) for p in parts)
        if n > self.slot_bytes:
            raise SnapshotTooLarge(f"snapshot of {n} bytes exceeds the {self.slot_bytes}-byte slot")
        hdr = self._hdr
        slot = 1 - int(hdr[_LATEST]) if self.writes else 0
        hdr[_SEQ0 + slot] += 1  # odd: being written
        k = HEADER_BYTES + slot * self.slot_bytes
        view = self._view
        for p in parts:
            m = len(p)
            view[k : k + m] = p
            k += m
        hdr[_LEN0 + slot] = n
        hdr[_SEQ0 + slot] += 1  # even: whole
        hdr[_LATEST] = slot
        self.writes += 1

    def write(self, obj: Any) -> None:
        self.write_bytes(dumps(obj))

    # ------------------------------------------------------------------ readers
    def version(self) -> int:
        """The latest snapshot's identity (``2 seq + slot``): a cheap check for "anything new?"."""
        hdr = self._hdr
        slot = int(hdr[_LATEST])
        return 2 * int(hdr[_SEQ0 + slot]) + slot

    def read_bytes(self, max_tries: int = 10_000) -> tuple[int, bytes] | None:
        """(version, bytes) of the latest whole snapshot, or None if nothing was written yet."""
        hdr = self._hdr
        for _ in range(max_tries):
            slot = int(hdr[_LATEST])
            s1 = int(hdr[_SEQ0 + slot])
            if s1 == 0:
                return None
            if s1 & 1:
                self.retries += 1
                continue
            n = int(hdr[_LEN0 + slot])
            start = HEADER_BYTES + slot * self.slot_bytes
            data = bytes(self._view[start : start + n])
            if int(hdr[_SEQ0 + slot]) == s1:
                return 2 * s1 + slot, data
            self.retries += 1
        raise ServerFault("snapshot buffer: the writer lapped every read")

    def read(self) -> tuple[int, Any] | None:
        got = self.read_bytes()
        if got is None:
            return None
        return got[0], pickle.loads(got[1])

    def close(self) -> None:
        self._hdr = np.zeros(8, dtype=np.uint64)
        self._view.release()
        try:
            self._mm.close()
        except BufferError:  # a reader still holds a view; the mapping goes with the process
            pass
        try:
            os.close(self.fd)
        except OSError:
            pass
