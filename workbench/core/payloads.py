"""Encoded messages of one topic packed in one buffer, in memory or in a temporary file.

A long log's topic as a Python list of ``bytes`` costs each message an object (33 bytes and a
pointer, and glibc's rounding) and every consumer a pass that joins them again: 3.6 million /imu
messages of 324 bytes took 1.5 GB as a list against 1.17 GB packed. ``Payloads`` is a read-only
sequence of ``bytes`` (indexing gives a message's bytes, slicing and ``take`` give ``Payloads``)
over one uint8 buffer and the messages' end offsets; ``rows`` gives messages of one size as an
(m, size) array, which is how they are decoded and written.

A topic of more than ``SPILL_BYTES`` is kept in an unlinked temporary file instead (``Spill``,
in zstd blocks of ``BLOCK_BYTES``): its bytes are read back a slice at a time by whoever uses
them (``rows`` of a slice, iteration, ``take``), so ingesting an hour of a 1 kHz IMU holds its
offsets, not its 1.2 GB of messages. In memory, ``rows`` is a view; from a file, a copy of the
slice asked for.
"""

from __future__ import annotations

import bisect
import collections
import itertools
import os
import tempfile
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import IO, overload

import numpy as np
import zstandard

SPILL_BYTES = 64 * 1024 * 1024  # a buffer that grows past this goes to a temporary file
READ_BYTES = 64 * 1024 * 1024  # bytes read back from a file at a time (iteration, take)
BLOCK_BYTES = 4 * 1024 * 1024  # at least this much compressed as one block (a message read alone costs one)
SPILL_LEVEL = -10  # zstd fast level: measured in decisions 42
THREADS = min(2, os.cpu_count() or 1)  # blocks compressed and read back at once


class Spill:
    """Bytes ``start`` .. ``stop`` of a temporary file's content: blocks of about ``BLOCK_BYTES``
    compressed with zstd at level ``SPILL_LEVEL`` (an IMU's messages to about 0.3 of their size,
    faster than this machine's disk takes them raw), each decompressed when read. Several
    ``Spill`` share one ``_Blocks`` (slices of it), whose file is removed when the last is gone."""

    __slots__ = ("blocks", "start", "stop")

    def __init__(self, blocks: _Blocks, start: int, stop: int) -> None:
        self.blocks, self.start, self.stop = blocks, start, stop

    @property
    def size(self) -> int:
        return self.stop - self.start

    def read(self, a: int, b: int) -> np.ndarray:
        """Bytes ``a`` .. ``b`` (relative) as a new uint8 array."""
        return self.blocks.read(self.start + a, self.start + max(a, b))

    def sub(self, a: int, b: int) -> Spill:
        return Spill(self.blocks, self.start + a, self.start + b)


class _Blocks:
    """The compressed blocks of one temporary file and where each starts (in the content and in
    the file); the last block read is kept for the next small read. Blocks are compressed and
    read back on ``THREADS`` threads (zstd releases the GIL), and written in order."""

    def __init__(self) -> None:
        self.file: IO[bytes] = tempfile.TemporaryFile(prefix="wb-payloads-")  # noqa: SIM115 - removed with this object
        self.starts: list[int] = [0]  # content offset of each block, then the end
        self.places: list[int] = [0]  # file offset of each block, then the end
        self.last: tuple[int, bytes] | None = None
        self.pending: collections.deque[tuple[int, Future[bytes]]] = collections.deque()

    def append(self, pieces: list[np.ndarray]) -> None:
        """``pieces`` (contiguous uint8) as one block, compressed as a stream (no join) on a
        thread; written once it and every block before it are."""
        size = sum(int(p.size) for p in pieces)
        if size:
            self.pending.append((size, _pool().submit(_compress, pieces, size)))
        while self.pending and (len(self.pending) > 2 * THREADS or self.pending[0][1].done()):
            self._write_one()

    def _write_one(self) -> None:
        size, fut = self.pending.popleft()
        packed = fut.result()
        self.file.write(packed)
        self.starts.append(self.starts[-1] + size)
        self.places.append(self.places[-1] + len(packed))

    def close(self) -> None:
        """Every block written (before the first read)."""
        while self.pending:
            self._write_one()
        self.file.flush()

    def _block(self, k: int) -> bytes:
        if self.last is not None and self.last[0] == k:
            return self.last[1]
        out = self._decompress(k)
        self.last = (k, out)
        return out

    def _decompress(self, k: int) -> bytes:
        size = self.places[k + 1] - self.places[k]
        packed = os.pread(self.file.fileno(), size, self.places[k])
        if len(packed) != size:
            raise OSError(f"payload spill file ended at byte {self.places[k] + len(packed)}")
        return zstandard.ZstdDecompressor().decompress(packed, max_output_size=self.starts[k + 1] - self.starts[k])

    def read(self, a: int, b: int) -> np.ndarray:
        out = np.empty(b - a, dtype=np.uint8)
        first = bisect.bisect_right(self.starts, a) - 1
        last = bisect.bisect_left(self.starts, b) - 1 if b > a else first - 1

        def copy(k: int, block: bytes | None = None) -> None:
            lo, hi = max(a, self.starts[k]), min(b, self.starts[k + 1])
            data = self._decompress(k) if block is None else block
            out[lo - a : hi - a] = np.frombuffer(data, dtype=np.uint8, count=hi - lo, offset=lo - self.starts[k])

        if last - first >= THREADS:  # a long read: blocks decompressed and copied on the threads
            list(_pool().map(copy, range(first, last + 1)))
        else:
            for k in range(first, last + 1):
                copy(k, self._block(k))
        return out


def _compress(pieces: list[np.ndarray], size: int) -> bytes:
    z = zstandard.ZstdCompressor(level=SPILL_LEVEL).compressobj(size=size)
    return b"".join([*(z.compress(p.data) for p in pieces), z.flush()])


_POOL: list[ThreadPoolExecutor] = []


def _pool() -> ThreadPoolExecutor:
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=THREADS, thread_name_prefix="wb-payloads"))
    return _POOL[0]


class Builder:
    """Bytes appended in order, kept in memory until they pass ``spill_bytes`` and in a
    temporary file from then on, a block of at least ``BLOCK_BYTES`` at a time; ``finish``
    gives the ``Payloads`` of the messages' ends."""

    def __init__(self, spill_bytes: int | None = None) -> None:
        self.pieces: list[np.ndarray] = []  # what came since the last block, one copy each
        self.held = 0  # their bytes
        self.blocks: _Blocks | None = None
        self.spill_bytes = SPILL_BYTES if spill_bytes is None else spill_bytes

    def add(self, data: bytes | bytearray | memoryview | np.ndarray, *, owned: bool = False) -> None:
        """``data`` appended (copied, unless ``owned``: a contiguous uint8 array nothing else holds)."""
        if isinstance(data, np.ndarray):
            piece = data.reshape(-1) if owned else np.array(data, dtype=np.uint8, copy=True).reshape(-1)
        else:
            piece = np.frombuffer(bytes(data), dtype=np.uint8)
        self.pieces.append(piece)
        self.held += piece.size
        if self.held > self.spill_bytes or (self.blocks is not None and self.held >= BLOCK_BYTES):
            self._flush()

    def _flush(self) -> None:
        if self.blocks is None:
            self.blocks = _Blocks()
        group: list[np.ndarray] = []
        size = 0
        for piece in self.pieces:  # blocks of about BLOCK_BYTES (the first spill holds SPILL_BYTES)
            group.append(piece)
            size += piece.size
            if size >= BLOCK_BYTES:
                self.blocks.append(group)
                group, size = [], 0
        self.blocks.append(group)
        self.pieces, self.held = [], 0

    def finish(self, ends: np.ndarray) -> Payloads:
        data: np.ndarray | Spill
        if self.blocks is None:
            data = self.pieces[0] if len(self.pieces) == 1 else np.concatenate([np.zeros(0, np.uint8), *self.pieces])
        else:
            self._flush()
            self.blocks.close()
            data = Spill(self.blocks, 0, self.blocks.starts[-1])
        self.pieces, self.held = [], 0
        ends = np.asarray(ends, dtype=np.int64)
        total = int(ends[-1]) if ends.size else 0
        if total != data.size:
            raise ValueError(f"payload ends reach byte {total}, the bytes given are {data.size}")
        return Payloads(data, ends)


class Payloads(Sequence[bytes]):
    """Messages packed back to back in ``data`` (uint8, or a ``Spill``), message i ending at
    ``ends[i]``."""

    __slots__ = ("data", "ends")

    def __init__(self, data: np.ndarray | Spill, ends: np.ndarray) -> None:
        self.data = data
        self.ends = ends

    @staticmethod
    def of_rows(rows: np.ndarray) -> Payloads:
        """The rows of an (n, size) uint8 array as n messages (a copy only where the rows are not
        contiguous)."""
        n, size = rows.shape
        return Payloads(np.ascontiguousarray(rows).reshape(-1), np.arange(1, n + 1, dtype=np.int64) * size)

    @staticmethod
    def of(items: Sequence[bytes]) -> Payloads:
        if isinstance(items, Payloads):
            return items
        ends = np.cumsum(np.fromiter(map(len, items), dtype=np.int64, count=len(items)), dtype=np.int64)
        return Payloads(np.frombuffer(b"".join(items), dtype=np.uint8), ends)

    @staticmethod
    def join(parts: Sequence[Sequence[bytes]]) -> Payloads:
        packed = [Payloads.of(p) for p in parts]
        out = Builder()
        for p in packed:
            for piece in p.pieces():
                out.add(piece)
        base = np.cumsum([0, *(p.nbytes for p in packed[:-1])], dtype=np.int64)
        ends = (
            np.concatenate([p.ends + b for p, b in zip(packed, base, strict=True)]) if packed else np.zeros(0, np.int64)
        )
        return out.finish(ends)

    @property
    def spilled(self) -> bool:
        """Whether the bytes are in a temporary file."""
        return isinstance(self.data, Spill)

    @property
    def nbytes(self) -> int:
        return int(self.data.size)

    def _bytes(self, a: int, b: int) -> np.ndarray:
        return self.data.read(a, b) if isinstance(self.data, Spill) else self.data[a:b]

    def pieces(self, nbytes: int = READ_BYTES) -> Iterator[np.ndarray]:
        """The bytes in order, about ``nbytes`` at a time (views in memory, reads from a file)."""
        for a in range(0, self.nbytes, nbytes):
            yield self._bytes(a, min(a + nbytes, self.nbytes))

    def __len__(self) -> int:
        return int(self.ends.size)

    def sizes(self) -> np.ndarray:
        """Each message's length in bytes."""
        return np.diff(self.ends, prepend=np.int64(0))

    def size(self) -> int | None:
        """The one length every message has, else None (None for no messages too)."""
        if not self.ends.size:
            return None
        first = int(self.ends[0])
        return first if bool((self.sizes() == first).all()) else None

    def rows(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Messages ``start`` .. ``stop`` of one size as an (m, size) array (a view of the buffer
        in memory, a copy read from a file)."""
        stop = len(self) if stop is None else stop
        a = int(self.ends[start - 1]) if start else 0
        b = int(self.ends[stop - 1]) if stop else 0
        m = stop - start
        size = (b - a) // m if m else 0
        if m and not np.array_equal(self.ends[start:stop] - a, np.arange(1, m + 1, dtype=np.int64) * size):
            raise ValueError("the messages are not all of one size")
        return self._bytes(a, b).reshape(m, size)

    def row_slices(self, bounds: Sequence[int]) -> Iterator[np.ndarray]:
        """``rows(a, b)`` for each pair of neighbours in ``bounds``; from a file, the next slice is
        read (on a thread) while the caller works on this one."""
        pairs = list(itertools.pairwise(bounds))
        if not self.spilled or len(pairs) < 2:
            for a, b in pairs:
                yield self.rows(a, b)
            return
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="wb-prefetch") as ahead:
            nxt = ahead.submit(self.rows, *pairs[0])
            for k in range(len(pairs)):
                rows = nxt.result()
                if k + 1 < len(pairs):
                    nxt = ahead.submit(self.rows, *pairs[k + 1])
                yield rows

    @overload
    def __getitem__(self, i: int) -> bytes: ...
    @overload
    def __getitem__(self, i: slice) -> Payloads: ...
    def __getitem__(self, i: int | slice) -> bytes | Payloads:
        if isinstance(i, slice):
            start, stop, step = i.indices(len(self))
            if step != 1:
                return self.take(np.arange(start, stop, step))
            stop = max(start, stop)
            a = int(self.ends[start - 1]) if start else 0
            b = int(self.ends[stop - 1]) if stop else 0
            data = self.data.sub(a, b) if isinstance(self.data, Spill) else self.data[a:b]
            return Payloads(data, self.ends[start:stop] - a)
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError("message index out of range")
        return self._bytes(int(self.ends[i - 1]) if i else 0, int(self.ends[i])).tobytes()

    def __iter__(self) -> Iterator[bytes]:
        a = 0
        while a < len(self):  # whole messages of about READ_BYTES at a time
            first = int(self.ends[a - 1]) if a else 0
            b = max(a + 1, int(np.searchsorted(self.ends, first + READ_BYTES, side="right")))
            buf = self._bytes(first, int(self.ends[b - 1])).tobytes()
            lo = 0
            for end in (self.ends[a:b] - first).tolist():
                yield buf[lo:end]
                lo = end
            a = b

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Payloads):
            if not np.array_equal(self.ends, other.ends):
                return False
            return all(np.array_equal(x, y) for x, y in zip(self.pieces(), other.pieces(), strict=True))
        if isinstance(other, list):
            return len(other) == len(self) and all(x == y for x, y in zip(self, other, strict=True))
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def take(self, which: np.ndarray) -> Payloads:
        """The messages ``which`` selects (a boolean mask or indices), in that order (in a file
        where they are more than ``SPILL_BYTES``)."""
        idx = np.flatnonzero(which) if which.dtype == bool else np.asarray(which, dtype=np.int64)
        size = self.size()
        if size is not None and not self.spilled:
            return Payloads.of_rows(self.rows()[idx])
        sizes = self.sizes()[idx]
        out = Builder()
        if size is not None:  # a file of one size: rows of a span of the file at a time
            step = max(1, READ_BYTES // max(size, 1))
            for a in range(0, idx.size, step):
                part = idx[a : a + step]
                lo, hi = int(part.min()), int(part.max()) + 1
                if hi - lo <= 4 * part.size:
                    out.add(self.rows(lo, hi)[part - lo], owned=True)
                else:
                    out.add(b"".join(self[int(i)] for i in part.tolist()))
        else:
            starts = np.concatenate([[0], self.ends[:-1]])
            for i in idx.tolist():
                out.add(self._bytes(int(starts[i]), int(self.ends[i])))
        return out.finish(np.cumsum(sizes, dtype=np.int64))
