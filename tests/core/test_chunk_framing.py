"""A chunk framed with numpy (``records.message_chain``) is framed as the record-by-record walk
frames it, on any records and any damage."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench.core import records
from workbench.core.records import Op, scan_chunk


def _message(channel: int, size: int, t: int, fill: int) -> bytes:
    body = struct.pack("<HIQQ", channel, t % 2**32, t, t) + bytes([fill % 256]) * size
    return struct.pack("<BQ", Op.MESSAGE, len(body)) + body


def _walked(data: bytes, monkeypatch: pytest.MonkeyPatch) -> records.ChunkMessages:
    with monkeypatch.context() as m:
        m.setattr(records, "message_chain", lambda arr: None)
        return scan_chunk(data, "chunk")


def _same(a: records.ChunkMessages, b: records.ChunkMessages) -> bool:
    arrays = ("channel", "sequence", "log_time", "publish_time", "offset", "length")
    return (
        a.error == b.error
        and a.schemas == b.schemas
        and a.channels == b.channels
        and all(np.array_equal(getattr(a, k), getattr(b, k)) for k in arrays)
    )


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    msgs=st.lists(st.tuples(st.integers(1, 4), st.integers(0, 40), st.integers(0, 255)), min_size=1, max_size=60),
    damage=st.sampled_from(["none", "cut", "stray", "short", "byte", "channel"]),
    at=st.integers(0, 10_000),
)
def test_the_numpy_framing_is_the_walk(
    msgs: list[tuple[int, int, int]], damage: str, at: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # fill bytes of 0x05 and zeros make payloads that look like record heads
    data = b"".join(_message(c, s, 1000 + i, f if f % 3 else 5) for i, (c, s, f) in enumerate(msgs))
    if damage == "cut":
        data = data[: max(1, at % len(data))]
    elif damage == "stray":
        data += bytes(1 + at % 8)
    elif damage == "short":
        data += struct.pack("<BQ", Op.MESSAGE, 10) + bytes(10)
    elif damage == "byte":
        k = at % len(data)
        data = data[:k] + bytes([(data[k] + 1 + at) % 256]) + data[k + 1 :]
    elif damage == "channel":  # a channel record between the messages: the walk's path
        rec = records.Channel(7, 1, "/x", "cdr", {}).encode()
        k = len(_message(*msgs[0][:2], 1000, msgs[0][2])) if len(msgs) > 1 else len(data)
        data = data[:k] + rec + data[k:]
    walked = _walked(data, monkeypatch)
    assert _same(scan_chunk(data, "chunk"), walked)
    if damage == "none":
        assert records.message_chain(np.frombuffer(data, dtype=np.uint8)) is not None
        assert walked.offset.size == len(msgs) and walked.error is None
