"""Ingest's single pass over an MCAP: the doctor hands each sound chunk to a collector, which
gives back what a second read would (``LogReader.raw_messages``); payloads past a budget go to a
temporary file; constant arrays decode as one broadcast row."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from workbench.core import cdr, payloads
from workbench.core.doctor import doctor
from workbench.core.logfile import LogReader, LogWriter, RawCollector


def _overlapping(path: Path) -> Path:
    """A log whose writer flushed as it went (chunks that overlap in time, out of start-time
    order in the file), with repeated log times and messages of two sizes on one topic."""
    rng = np.random.default_rng(3)
    n = 12_000
    t = np.arange(n, dtype=np.int64) * 1_000_000 + 7
    t[100:110] = t[100]  # ten messages at one time
    w = LogWriter(path, max_buffer_bytes=48 * 1024, chunk_size=16 * 1024)
    for a in range(0, n, 3_000):
        part = slice(a, a + 3_000)
        w.write_columns("/imu", t[part], {"header.stamp": t[part], "angular_velocity.z": rng.normal(size=3_000)})
        if a == 0:  # a slower topic over the whole span, written once: its chunks overlap the rest
            w.write_columns("/odom", t[::40], {"header.stamp": t[::40], "twist.twist.linear.x": np.ones(t[::40].size)})
    w.add_raw_topic("/raw", "", b"", message_encoding="json")
    w.write_raw("/raw", t[::50], [b'{"i": %d}' % i + b" " * (i % 3) for i in range(t[::50].size)])
    w.close()
    return path


def _late(path: Path) -> Path:
    """A topic written later than it was logged: its later chunks in the file start earlier, and
    share a time with the first (a read puts the earlier-starting chunk's message first)."""
    w = LogWriter(path, max_buffer_bytes=16 * 1024, chunk_size=2 * 1024)
    w.add_raw_topic("/late", "", b"", message_encoding="json")
    tie = 5_000_000
    w.write_raw("/late", np.arange(tie, tie + 1_000, dtype=np.int64), [b'"after %d"' % i for i in range(1_000)])
    w.write_raw("/late", np.arange(tie - 399, tie + 1, dtype=np.int64), [b'"before %d"' % i for i in range(400)])
    w.close()
    return path


@pytest.mark.parametrize("spill", [False, True])
@pytest.mark.parametrize("make", [_overlapping, _late])
def test_the_doctors_pass_collects_what_a_read_gives(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, spill: bool, make: Any
) -> None:
    log = make(tmp_path / "o.mcap")
    with LogReader(log) as r:
        starts = [(ci.message_start_time, ci.chunk_start_offset) for ci in r.index.summary.chunk_indexes]
        assert starts != sorted(starts)  # the file's order is not the chunks' time order
        topics = r.topics()
        read = r.raw_topics(sorted(topics))
    if spill:  # every topic's payloads in a file of small blocks
        monkeypatch.setattr(payloads, "SPILL_BYTES", 1000)
        monkeypatch.setattr(payloads, "BLOCK_BYTES", 4096)
    collect = RawCollector(log)
    rep = doctor(log, sink=collect)
    assert rep.ok and collect.consistent and collect.count == rep.messages
    for topic, info in topics.items():
        lt, got = collect.messages(info.channel_id)
        assert lt.tolist() == read[topic][0].tolist(), topic
        assert list(got) == list(read[topic][1]), topic
        assert got.spilled == spill


def test_a_message_index_out_of_step_with_its_chunk_is_noticed(tmp_path: Path) -> None:
    """Messages are taken in the order the message index lists them (as a read does): where an
    index lists them otherwise than the chunk holds them, the collector says it is not consistent
    (and ingest reads the file again)."""
    log = _overlapping(tmp_path / "o.mcap")
    collect = RawCollector(log)
    doctor(log, sink=collect)
    assert collect.consistent and not collect.scanned  # every chunk's index was seen and matched
    other = RawCollector(log)
    other.scanned[(5, 1)] = np.array([10, 40], dtype=np.int64)
    other.message_index(5, 1, np.array([40, 10], dtype=np.int64))  # the same two messages, listed in the other order
    assert not other.consistent


def test_constant_arrays_decode_as_one_broadcast_row() -> None:
    n = 5
    cov = np.tile(np.arange(9.0), (n, 1))
    cols = {"header.stamp": np.arange(n, dtype=np.int64), "angular_velocity.z": np.arange(n) * 0.5}
    steady = cdr.encode_columns("sensor_msgs/msg/Imu", n, {**cols, "orientation_covariance": cov})
    changing = cov.copy()
    changing[3, 4] = -1.0  # a change in the second block
    moving = cdr.encode_columns("sensor_msgs/msg/Imu", n, {**cols, "orientation_covariance": changing})
    for rows_of, want in ((steady, cov), (moving, changing)):
        rows = np.frombuffer(b"".join(rows_of), np.uint8).reshape(n, -1) if isinstance(rows_of, list) else rows_of
        plain = cdr.decode_one_layout("sensor_msgs/msg/Imu", [rows[:2], rows[2:]], n)
        packed = cdr.decode_one_layout("sensor_msgs/msg/Imu", [rows[:2], rows[2:]], n, constant_arrays=True)
        assert plain is not None and packed is not None and list(plain) == list(packed)
        assert all(np.array_equal(plain[k], packed[k]) for k in plain)
        assert np.array_equal(packed["orientation_covariance"], want)
        assert (packed["orientation_covariance"].strides[0] == 0) == (want is cov)
