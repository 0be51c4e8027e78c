"""The trial record file: a header, then checksummed, compressed blocks (``docs/records.md``).

A record is written append-only while the trial runs and is self-describing, so that a record
whose database row was lost can still be read and indexed. Layout::

    file   = MAGIC, block*
    block  = header (16 bytes: b"TCB1", kind u8, 3 zero bytes, length u32, crc32 u32), payload
    payload = zstd frame of ``length`` bytes; the CRC-32 is of those compressed bytes

Block kinds (:class:`Kind`):

- ``META`` (first block): JSON, the trial's metadata (id, session, scene, seed, layout, mode,
  tuning, task, operator, start time, tick period);
- ``SEGMENT``: JSON ``{"index", "mode", "columns", "tick0"}``: the per-tick columns from here on
  (a mode switch mid-trial starts a new segment with the mode's own columns);
- ``ROWS``: ``segment u32, n u32, tick0 i64, t0 f64`` then the segment's columns as float32,
  column after column, each column's bytes shuffled (all first bytes, then all second bytes...)
  so that zstd sees slowly varying bytes together. Row ``i`` is tick ``tick0 + i`` at simulated
  time ``t0 + i·dt``;
- ``EVENTS``: JSON list of ``[tick, kind, data]`` (applied commands, trial events);
- ``BLOBS``: ``u32 n`` + JSON list of ``{"tick", "kind", "info", "seq", "size"}`` of ``n``
  bytes, then each blob's ``size`` opaque bytes in that order: the slow-work results the tick
  applied during one flush, each pickled, kept for exact re-execution (never unpickled when
  reading a record, only on an explicit request). ``seq`` is the number of events recorded
  before the blob, so events and blobs merge back in the order the tick made them;
- ``BLOB`` (records written before ``BLOBS``; read, no longer written): ``u32 n`` + JSON
  ``{"tick", "kind", "info"}`` of ``n`` bytes + one blob's bytes;
- ``END``: JSON, the trial's summary, written once when the trial ends.

A torn last block (the console killed while writing: short header, short payload or a CRC
mismatch) ends the readable part; everything before it is intact because blocks are only ever
appended.
"""

from __future__ import annotations

import enum
import json
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np
import zstandard
from numpy.typing import NDArray

from records.errors import RecordCorrupt

MAGIC = b"TCREC01\n"
BLOCK_MAGIC = b"TCB1"
_HEADER = struct.Struct("<4sB3xII")
_ROWS = struct.Struct("<IIqd")
_BLOB = struct.Struct("<I")
ZSTD_LEVEL = 3
MAX_BLOCK_BYTES = 256 << 20  # a length beyond this is a torn or foreign header, not a block


class Kind(enum.IntEnum):
    META = 1
    SEGMENT = 2
    ROWS = 3
    EVENTS = 4
    BLOB = 5
    END = 6
    BLOBS = 7


_compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
_decompressor = zstandard.ZstdDecompressor()


def encode_block(kind: Kind, raw: bytes) -> bytes:
    """One whole block (header and compressed payload) holding ``raw``."""
    payload = _compressor.compress(raw)
    return _HEADER.pack(BLOCK_MAGIC, int(kind), len(payload), zlib.crc32(payload)) + payload


def encode_json(kind: Kind, obj: Any) -> bytes:
    return encode_block(kind, json.dumps(obj, separators=(",", ":"), allow_nan=True).encode())


def shuffle_rows(rows: NDArray[np.float32]) -> bytes:
    """(n, ncols) float32 rows → bytes column by column, each column's bytes grouped by
    significance (``(ncols, 4, n)``; one strided copy)."""
    r = np.ascontiguousarray(rows, dtype="<f4")
    n, ncols = r.shape
    return r.view(np.uint8).reshape(n, ncols, 4).transpose(1, 2, 0).tobytes()


def unshuffle_columns(raw: bytes, ncols: int, n: int) -> NDArray[np.float32]:
    """The inverse of :func:`shuffle_rows`: the columns, (ncols, n) float32."""
    b = np.frombuffer(raw, dtype=np.uint8)
    if b.size != ncols * n * 4:
        raise RecordCorrupt(f"rows block holds {b.size} bytes, expected {ncols * n * 4}")
    return b.reshape(ncols, 4, n).transpose(0, 2, 1).copy().view("<f4").reshape(ncols, n)


def encode_rows(segment: int, tick0: int, t0: float, rows: NDArray[np.float32]) -> bytes:
    """A ROWS block of ``rows`` (n, ncols) float32 (row i = tick ``tick0 + i``)."""
    n = rows.shape[0]
    return encode_block(Kind.ROWS, _ROWS.pack(segment, n, tick0, t0) + shuffle_rows(rows))


def encode_blobs(heads: list[dict[str, Any]], datas: list[bytes]) -> bytes:
    """A BLOBS block: ``heads[i]`` (JSON-able; its ``size`` is set here) describes ``datas[i]``."""
    for h, d in zip(heads, datas, strict=True):
        h["size"] = len(d)
    head = json.dumps(heads, separators=(",", ":")).encode()
    return encode_block(Kind.BLOBS, b"".join([_BLOB.pack(len(head)), head, *datas]))


@dataclass(frozen=True)
class Block:
    kind: Kind
    raw: bytes  # decompressed payload
    offset: int  # of the block's header in the file
    end: int  # offset just past the block


@dataclass(frozen=True)
class RowsBlock:
    segment: int
    tick0: int
    t0: float
    columns: NDArray[np.float32]  # (ncols, n)


def decode_rows(raw: bytes, ncols_of: dict[int, int]) -> RowsBlock:
    if len(raw) < _ROWS.size:
        raise RecordCorrupt("rows block shorter than its header")
    seg, n, tick0, t0 = _ROWS.unpack_from(raw)
    if seg not in ncols_of:
        raise RecordCorrupt(f"rows block of undeclared segment {seg}")
    return RowsBlock(seg, tick0, t0, unshuffle_columns(raw[_ROWS.size :], ncols_of[seg], n))


def decode_blob(raw: bytes) -> tuple[dict[str, Any], bytes]:
    """A BLOB block's (header, bytes) (older records)."""
    (n,) = _BLOB.unpack_from(raw)
    head = json.loads(raw[_BLOB.size : _BLOB.size + n])
    return head, raw[_BLOB.size + n :]


def decode_blobs(raw: bytes) -> list[tuple[dict[str, Any], bytes]]:
    """A BLOBS block's (header, bytes) pairs, in order."""
    if len(raw) < _BLOB.size:
        raise RecordCorrupt("blobs block shorter than its header")
    (n,) = _BLOB.unpack_from(raw)
    heads = json.loads(raw[_BLOB.size : _BLOB.size + n])
    out, at = [], _BLOB.size + n
    for h in heads:
        size = int(h.pop("size"))
        if at + size > len(raw):
            raise RecordCorrupt("blobs block shorter than its blobs")
        out.append((h, raw[at : at + size]))
        at += size
    return out


def decode_json(raw: bytes) -> Any:
    return json.loads(raw)


@dataclass
class Scan:
    """How far a record file is whole: filled in by :func:`iter_blocks` as it reads."""

    valid_end: int = 0  # bytes up to the end of the last whole block (or the magic)
    size: int = 0  # the file's size
    torn: bool = False  # bytes after valid_end that are not a whole block

    @property
    def torn_bytes(self) -> int:
        return self.size - self.valid_end


def iter_blocks(f: BinaryIO, scan: Scan | None = None) -> Iterator[Block]:
    """The whole blocks of an open record file, in order; stops at a torn or corrupt block.

    Raises :class:`RecordCorrupt` if the file is not a record (wrong magic). ``scan``, if given,
    says where the whole part ends and whether a torn tail follows.
    """
    scan = scan if scan is not None else Scan()
    f.seek(0, 2)
    scan.size = f.tell()
    f.seek(0)
    if f.read(len(MAGIC)) != MAGIC:
        raise RecordCorrupt("not a trial record (bad magic)")
    pos = scan.valid_end = len(MAGIC)
    while pos < scan.size:
        head = f.read(_HEADER.size)
        if len(head) < _HEADER.size:
            scan.torn = True
            return
        magic, kind, length, crc = _HEADER.unpack(head)
        if magic != BLOCK_MAGIC or length > MAX_BLOCK_BYTES or kind not in Kind._value2member_map_:
            scan.torn = True
            return
        payload = f.read(length)
        if len(payload) < length or zlib.crc32(payload) != crc:
            scan.torn = True
            return
        try:
            raw = _decompressor.decompress(payload)
        except zstandard.ZstdError:
            scan.torn = True
            return
        end = pos + _HEADER.size + length
        scan.valid_end = end
        yield Block(Kind(kind), raw, pos, end)
        pos = end
