"""Encoded messages of one topic packed in one buffer.

A long log's topic as a Python list of ``bytes`` costs each message an object (33 bytes and a
pointer, and glibc's rounding) and every consumer a pass that joins them again: 3.6 million /imu
messages of 324 bytes took 1.5 GB as a list against 1.17 GB packed. ``Payloads`` is a read-only
sequence of ``bytes`` (indexing gives a message's bytes, slicing and ``take`` give ``Payloads``)
over one uint8 buffer and the messages' end offsets; ``rows`` gives messages of one size as an
(m, size) view without copying, which is how they are decoded and written.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import overload

import numpy as np


class Payloads(Sequence[bytes]):
    """Messages packed back to back in ``data`` (uint8), message i ending at ``ends[i]``."""

    __slots__ = ("data", "ends")

    def __init__(self, data: np.ndarray, ends: np.ndarray) -> None:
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
        data = np.concatenate([p.data for p in packed]) if packed else np.zeros(0, dtype=np.uint8)
        base = np.cumsum([0, *(p.data.size for p in packed[:-1])], dtype=np.int64)
        ends = (
            np.concatenate([p.ends + b for p, b in zip(packed, base, strict=True)]) if packed else np.zeros(0, np.int64)
        )
        return Payloads(data, ends.astype(np.int64, copy=False))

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
        """Messages ``start`` .. ``stop`` of one size as an (m, size) view of the buffer."""
        stop = len(self) if stop is None else stop
        a = int(self.ends[start - 1]) if start else 0
        b = int(self.ends[stop - 1]) if stop else 0
        m = stop - start
        size = (b - a) // m if m else 0
        if m and not np.array_equal(self.ends[start:stop] - a, np.arange(1, m + 1, dtype=np.int64) * size):
            raise ValueError("the messages are not all of one size")
        return self.data[a:b].reshape(m, size)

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
            return Payloads(self.data[a : int(self.ends[stop - 1]) if stop else 0], self.ends[start:stop] - a)
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError("message index out of range")
        return self.data[int(self.ends[i - 1]) if i else 0 : int(self.ends[i])].tobytes()

    def __iter__(self) -> Iterator[bytes]:
        buf = self.data.tobytes() if self.data.size < (64 << 20) else None
        a = 0
        for b in self.ends.tolist():
            yield buf[a:b] if buf is not None else self.data[a:b].tobytes()
            a = b

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Payloads):
            return bool(np.array_equal(self.ends, other.ends) and np.array_equal(self.data, other.data))
        if isinstance(other, list):
            return len(other) == len(self) and all(x == y for x, y in zip(self, other, strict=True))
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def take(self, which: np.ndarray) -> Payloads:
        """The messages ``which`` selects (a boolean mask or indices), in that order."""
        idx = np.flatnonzero(which) if which.dtype == bool else np.asarray(which, dtype=np.int64)
        size = self.size()
        if size is not None:
            return Payloads.of_rows(self.rows()[idx])
        starts = np.concatenate([[0], self.ends[:-1]])
        return Payloads.of([self.data[int(starts[i]) : int(self.ends[i])].tobytes() for i in idx.tolist()])
