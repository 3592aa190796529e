"""Packed payloads behave as the list of bytes they replace."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.core import payloads
from workbench.core.payloads import Builder, Payloads


def test_packed_payloads_are_the_list_they_replace() -> None:
    items = [b"ab", b"", b"cde", b"f", b"ghij"]
    p = Payloads.of(items)
    assert len(p) == 5 and list(p) == items and p == items
    assert [p[i] for i in range(5)] == items and p[-1] == b"ghij"
    with pytest.raises(IndexError):
        p[5]
    assert list(p[1:4]) == items[1:4] and list(p[::2]) == items[::2] and list(p[3:1]) == []
    keep = np.array([True, False, True, True, False])
    assert list(p.take(keep)) == [b"ab", b"cde", b"f"]
    assert list(p.take(np.array([4, 0]))) == [b"ghij", b"ab"]
    assert list(Payloads.join([p, [b"xy"], p[2:3]])) == [*items, b"xy", b"cde"]
    assert p.size() is None and p.sizes().tolist() == [2, 0, 3, 1, 4]
    with pytest.raises(ValueError):
        p.rows()


def test_packed_rows_are_views_of_one_size() -> None:
    rows = np.arange(24, dtype=np.uint8).reshape(6, 4)
    p = Payloads.of_rows(rows[:, :3])  # not contiguous: copied once
    assert p.size() == 3 and len(p) == 6
    assert np.array_equal(p.rows(), rows[:, :3]) and np.array_equal(p.rows(2, 5), rows[2:5, :3])
    assert p[1] == bytes([4, 5, 6]) and list(p.take(np.array([5, 1]))) == [bytes([20, 21, 22]), bytes([4, 5, 6])]
    assert Payloads.of(list(p)) == p and Payloads.of(p) is p
    assert Payloads.join([]).ends.size == 0 and Payloads.of([]).size() is None


def _spilled(items: list[bytes]) -> Payloads:
    b = Builder(spill_bytes=3)
    for x in items:
        b.add(x)
    return b.finish(np.cumsum([len(x) for x in items], dtype=np.int64))


def test_payloads_in_a_file_are_the_payloads_in_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(payloads, "READ_BYTES", 5)  # read back a few bytes at a time
    monkeypatch.setattr(payloads, "SPILL_BYTES", 3)  # and what they make goes to a file too
    monkeypatch.setattr(payloads, "BLOCK_BYTES", 4)  # in compressed blocks that messages straddle
    items = [b"ab", b"", b"cde", b"f", b"ghij", b"kl"]
    mem, disk = Payloads.of(items), _spilled(items)
    assert disk.spilled and not mem.spilled and disk == mem and list(disk) == items
    assert [disk[i] for i in range(len(items))] == items and disk[-1] == b"kl"
    assert list(disk[1:5]) == items[1:5] and disk[1:5].spilled and list(disk[::2]) == items[::2]
    keep = np.array([True, False, True, True, False, True])
    assert disk.take(keep) == mem.take(keep) and list(disk.take(np.array([4, 0]))) == [b"ghij", b"ab"]
    assert list(Payloads.join([disk, [b"xy"], disk[2:3]])) == [*items, b"xy", b"cde"]
    rows = np.arange(60, dtype=np.uint8).reshape(20, 3)
    one = _spilled([r.tobytes() for r in rows])
    assert one.size() == 3 and np.array_equal(one.rows(), rows) and np.array_equal(one.rows(4, 9), rows[4:9])
    order = np.array([19, 0, 7, 7, 3, 18])  # a permutation's spans: read row by row where sparse
    assert np.array_equal(one.take(order).rows(), rows[order]) and one.take(order).spilled
    assert np.array_equal(one.take(np.arange(2, 12)).rows(), rows[2:12])
