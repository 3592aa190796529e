"""Packed payloads behave as the list of bytes they replace."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.core.payloads import Payloads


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
