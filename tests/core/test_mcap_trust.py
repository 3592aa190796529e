"""MCAP you can trust: hostile and damaged files, checked against an independent reader.

Each damaged file is built from a small multi-chunk run (written by our writer with zstd, and by
the ``mcap`` package's writer with lz4 and without compression, as other writers produce). What
``recover`` saves is compared with what the ``mcap`` package decodes from the same file with the
damaged records cut out: every such message is saved, none twice, none that was not written.
"""

from __future__ import annotations

import io
import json
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from workbench.core import cdr
from workbench.core.cdr import schema_text
from workbench.core.doctor import doctor, recover
from workbench.core.errors import LogFileError
from workbench.core.logfile import LogReader, LogWriter
from workbench.core.records import MAGIC, Op

ROOT = Path(__file__).resolve().parents[2]
N_IMU, N_SONAR = 3000, 600


def _payloads() -> tuple[np.ndarray, list[bytes], np.ndarray, list[bytes]]:
    t = np.arange(N_IMU, dtype=np.int64) * 10_000_000 + 1_000
    imu = [
        cdr.encode("sensor_msgs/msg/Imu", {"header.stamp": int(x), "linear_acceleration.x": float(i)})
        for i, x in enumerate(t)
    ]
    ts = t[::5]
    sonar = [cdr.encode("sensor_msgs/msg/Range", {"header.stamp": int(x), "range": float(i)}) for i, x in enumerate(ts)]
    return t, imu, ts, sonar


def write_ours(path: Path) -> Path:
    t, imu, ts, sonar = _payloads()
    with LogWriter(path, chunk_size=16 * 1024) as w:
        w.add_raw_topic("/imu", "sensor_msgs/msg/Imu", schema_text("sensor_msgs/msg/Imu").encode())
        w.add_raw_topic("/sonar/c", "sensor_msgs/msg/Range", schema_text("sensor_msgs/msg/Range").encode())
        w.write_raw("/imu", t, imu)
        w.write_raw("/sonar/c", ts, sonar)
        w.add_metadata("run", {"run_id": "trust"})
        w.add_attachment("scenario.json", b'{"a": 1}')
    return path


def write_theirs(path: Path, compression: CompressionType) -> Path:
    """The same messages through the ``mcap`` package's writer (lz4 or none)."""
    t, imu, ts, sonar = _payloads()
    with open(path, "wb") as f:
        w = McapWriter(f, chunk_size=16 * 1024, compression=compression)
        w.start(profile="ros2", library="test")
        s1 = w.register_schema("sensor_msgs/msg/Imu", "ros2msg", schema_text("sensor_msgs/msg/Imu").encode())
        s2 = w.register_schema("sensor_msgs/msg/Range", "ros2msg", schema_text("sensor_msgs/msg/Range").encode())
        c1 = w.register_channel("/imu", "cdr", s1)
        c2 = w.register_channel("/sonar/c", "cdr", s2)
        j = 0
        for i in range(t.size):
            w.add_message(c1, int(t[i]), imu[i], int(t[i]), sequence=i)
            if i % 5 == 0:
                w.add_message(c2, int(ts[j]), sonar[j], int(ts[j]), sequence=j)
                j += 1
        w.add_metadata("run", {"run_id": "trust"})
        w.add_attachment(0, 0, "scenario.json", "application/json", b'{"a": 1}')
        w.finish()
    return path


KINDS = {
    "zstd": write_ours,
    "lz4": lambda p: write_theirs(p, CompressionType.LZ4),
    "none": lambda p: write_theirs(p, CompressionType.NONE),
}


class Source(tuple):  # type: ignore[type-arg]
    """(kind, file bytes) with a short repr (hypothesis prints its arguments)."""

    def __repr__(self) -> str:
        return f"Source({self[0]!r}, {len(self[1])} bytes)"


@pytest.fixture(scope="module", params=sorted(KINDS))
def source(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, bytes]:
    p = tmp_path_factory.mktemp("src") / f"{request.param}.mcap"
    return Source((request.param, KINDS[request.param](p).read_bytes()))


def written(got: list[tuple[str, int, int, bytes]], original: bytes) -> bool:
    """Every message of ``got`` was in the original; one kept on a channel whose declaration was
    lost ("/unknown/channel_N") must match a written message in everything but its topic."""
    every = set(independent(original, []))
    bare = {m[1:] for m in every}
    return all(m in every or (m[0].startswith("/unknown/channel_") and m[1:] in bare) for m in got)


def layout(data: bytes) -> list[tuple[int, int, int]]:
    """The original file's chunks: (start, record length, length with its message indexes)."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    return [
        (ci.chunk_start_offset, ci.chunk_length, ci.chunk_length + ci.message_index_length)
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]


def independent(data: bytes, drop: list[tuple[int, int]]) -> list[tuple[str, int, int, bytes]]:
    """What the ``mcap`` package decodes from the original's data section with the byte ranges
    ``drop`` cut out: (topic, sequence, log_time, data) of every message, in file order."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    topics = {cid: ch.topic for cid, ch in summary.channels.items()}
    body = bytearray()
    pos = 8
    end = min(ci.chunk_start_offset for ci in summary.chunk_indexes)
    body += data[pos:end]
    for start, _, span in layout(data):
        if not any(a < start + span and start < b for a, b in drop):
            body += data[start : start + span]
    out = []
    try:
        for rec in StreamReader(io.BytesIO(bytes(body)), skip_magic=True, validate_crcs=True).records:
            if isinstance(rec, Message):
                out.append((topics[rec.channel_id], rec.sequence, rec.log_time, bytes(rec.data)))
    except EndOfFile:
        pass  # the cut-out data section has no footer: the stream ends after the last record
    return out


def saved(path: Path) -> list[tuple[str, int, int, bytes]]:
    """Every message of a recovered file, read back by the ``mcap`` package."""
    with open(path, "rb") as f:
        return [
            (ch.topic, m.sequence, m.log_time, bytes(m.data))
            for _, ch, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)
        ]


def check_recovered(tmp_path: Path, original: bytes, damaged: bytes, drop: list[tuple[int, int]]) -> dict:
    p = tmp_path / "damaged.mcap"
    p.write_bytes(damaged)
    assert not doctor(p).ok, "doctor passed a damaged file"
    out = tmp_path / "rec.mcap"
    rep = recover(p, out)
    assert doctor(out).ok, doctor(out).problems
    got = saved(out)
    assert len(got) == len(set(got)), "a message was written twice"
    every = set(independent(original, []))
    assert set(got) <= every, "recover saved a message that was never written"
    want = set(independent(original, drop))
    missing = want - set(got)
    assert not missing, f"{len(missing)} messages an independent reader decodes were not saved"
    return rep.to_dict()


def _middle_chunk(data: bytes, k: int = 0) -> tuple[int, int, int]:
    chunks = layout(data)
    return chunks[len(chunks) // 3 + k]


def test_a_chunk_length_of_2_to_the_60_is_stepped_over_with_the_summary(
    tmp_path: Path, source: tuple[str, bytes]
) -> None:
    _, data = source
    start, _, _ = _middle_chunk(data)
    bad = bytearray(data)
    bad[start + 1 : start + 9] = struct.pack("<Q", 1 << 60)
    rep = check_recovered(tmp_path, data, bytes(bad), [])  # nothing lost: the summary gives the length
    assert rep["saved"]["/imu"] == N_IMU and rep["saved"]["/sonar/c"] == N_SONAR
    assert any("length field is corrupt" in n for n in rep["notes"])


def test_a_message_index_swallowing_four_chunks_loses_nothing(tmp_path: Path, source: tuple[str, bytes]) -> None:
    _, data = source
    start, length, span = _middle_chunk(data)
    chunks = layout(data)
    i = chunks.index((start, length, span))
    mi = start + length  # the first message index after the chunk
    assert data[mi] == Op.MESSAGE_INDEX
    covered = chunks[i + 4][0] + 5 - (mi + 9)
    bad = bytearray(data)
    bad[mi + 1 : mi + 9] = struct.pack("<Q", covered)
    rep = check_recovered(tmp_path, data, bytes(bad), [])
    assert rep["saved"]["/imu"] == N_IMU
    # Without the summary the same damage is found from the chunks themselves.
    footer = len(data) - 8 - 29
    no_summary = bytes(bad[:footer]) + struct.pack("<BQQQI", Op.FOOTER, 20, 0, 0, 0) + MAGIC
    rep2 = check_recovered(tmp_path, data, no_summary, [])
    assert rep2["saved"]["/imu"] == N_IMU


@pytest.mark.parametrize("k", [0, 3])
def test_one_bad_opcode_costs_one_chunk_at_most(tmp_path: Path, source: tuple[str, bytes], k: int) -> None:
    _, data = source
    start, _, _ = _middle_chunk(data, k)
    bad = bytearray(data)
    bad[start] = 0xEE
    rep = check_recovered(tmp_path, data, bytes(bad), [(start, start + 1)])
    per_chunk = 16 * 1024 // 200
    assert rep["saved"]["/imu"] >= N_IMU - per_chunk
    assert rep["skipped"] and rep["skipped"][0][0] == start


def test_a_duplicated_chunk_is_saved_once(tmp_path: Path, source: tuple[str, bytes]) -> None:
    _, data = source
    start, _, span = _middle_chunk(data)
    bad = data[: start + span] + data[start : start + span] + data[start + span :]
    rep = check_recovered(tmp_path, data, bad, [])
    assert rep["saved"]["/imu"] == N_IMU
    assert sum(rep["duplicates"].values()) > 0
    assert any("repeated messages dropped" in n for n in rep["notes"])


def test_a_summary_without_crc_cannot_rename_a_topic(tmp_path: Path) -> None:
    data = bytearray(write_ours(tmp_path / "ok.mcap").read_bytes())
    summary_start, _, _ = struct.unpack_from("<QQI", data, len(data) - 8 - 20)
    i = data.index(b"/imu", summary_start)
    data[i : i + 4] = b"/imX"
    struct.pack_into("<I", data, len(data) - 8 - 4, 0)  # summary CRC "not computed"
    p = tmp_path / "renamed.mcap"
    p.write_bytes(bytes(data))
    rep = doctor(p)
    assert not rep.ok and any("channel" in x and "differs" in x for x in rep.problems), rep.problems
    with pytest.raises(LogFileError, match="disagrees with the data section"):
        LogReader(p)


BOMB = """
import resource, sys, time
from pathlib import Path
from workbench.core.doctor import doctor, recover
from workbench.core.errors import LogFileError
from workbench.core.logfile import LogReader
p = Path(sys.argv[1])
t = time.perf_counter()
rep = doctor(p)
lines = [rep.verdict]
try:
    with LogReader(p) as r:
        for topic in r.topics():
            r.read_columns(topic)
    lines.append("read: no error")
except LogFileError as err:
    lines.append("read: " + str(err))
rr = recover(p, p.with_name("rec.mcap"))
lines.append("recover: " + "; ".join(rr.notes))
# Peak memory of this process since exec: VmHWM (ru_maxrss is carried over from the parent
# across fork and exec on Linux, so it would report the test runner's own peak).
try:
    hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM"))
except (OSError, StopIteration):
    hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(repr(rep.ok), hwm // 1024, round(time.perf_counter() - t, 2))
print("\\n".join(lines))
"""


def _bomb_zstd(path: Path) -> None:
    """Four chunks of a few KB each, every one declaring 1 GiB (and holding zeros that grow to it)."""
    import zstandard  # noqa: PLC0415

    cobj = zstandard.ZstdCompressor(level=1).compressobj(size=1 << 30)
    zeros = bytes(1 << 24)
    body = b"".join(cobj.compress(zeros) for _ in range(64)) + cobj.flush()
    _write_bomb(path, [("zstd", body, 1 << 30)] * 4)


def _bomb_lz4(path: Path) -> None:
    """One lz4 chunk of about 4 MB that declares 1,000 bytes (it holds about 1 GB of zeros)."""
    import lz4.frame  # noqa: PLC0415

    comp = lz4.frame.LZ4FrameCompressor()
    zeros = bytes(1 << 24)
    body = comp.begin() + b"".join(comp.compress(zeros) for _ in range(64)) + comp.flush()
    _write_bomb(path, [("lz4", body, 1000)])


def _write_bomb(path: Path, chunks: list[tuple[str, bytes, int]]) -> None:
    out = bytearray(MAGIC)
    out += struct.pack("<BQ", Op.HEADER, 8) + struct.pack("<II", 0, 0)
    for comp, body, usize in chunks:
        name = comp.encode()
        head = struct.pack("<QQQI", 0, 0, usize, 0) + struct.pack("<I", len(name)) + name + struct.pack("<Q", len(body))
        out += struct.pack("<BQ", Op.CHUNK, len(head) + len(body)) + head + body
    out += struct.pack("<BQI", Op.DATA_END, 4, 0)
    out += struct.pack("<BQQQI", Op.FOOTER, 20, 0, 0, 0) + MAGIC
    path.write_bytes(bytes(out))


@pytest.mark.parametrize("make", [_bomb_zstd, _bomb_lz4], ids=["zstd-4x1GiB", "lz4-declares-1000"])
def test_decompression_bombs_end_with_one_clear_error_in_bounded_memory(tmp_path: Path, make) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "bomb.mcap"
    make(p)
    res = subprocess.run(
        [sys.executable, "-c", BOMB, str(p)], capture_output=True, text=True, timeout=120, cwd=ROOT, check=True
    )
    first, *lines = res.stdout.splitlines()
    ok, rss_mb, seconds = first.split()
    print(f"{make.__name__}: {p.stat().st_size} bytes, {rss_mb} MB peak, {seconds} s: {lines}")
    assert ok == "False" and int(rss_mb) < 300
    assert "Traceback" not in res.stderr
    verdict = lines[0]
    assert "bomb" in verdict or "more than the 1000 bytes" in verdict, verdict
    assert "chunk at byte" in lines[1]


def test_resume_redoes_a_run_whose_chunk_fails_its_crc(tmp_path: Path) -> None:
    from sims.sweep import sweep  # noqa: PLC0415
    from workbench.core.config import Config  # noqa: PLC0415

    camp = tmp_path / "camp"
    rows = sweep("paper-500", camp, Config(), backend="kinematic", limit=1, progress=False).rows
    run = Path(rows[0]["path"])
    data = bytearray(run.read_bytes())
    start, _, _ = layout(bytes(data))[1]
    data[start + 200] ^= 0xFF  # inside the compressed records of the second chunk
    run.write_bytes(bytes(data))
    assert not doctor(run).ok
    again = sweep("paper-500", camp, Config(), backend="kinematic", limit=1, progress=False).rows
    assert not again[0]["skipped"] and "chunk at byte" in again[0]["redone"], again[0].get("redone")
    assert doctor(run).ok
    third = sweep("paper-500", camp, Config(), backend="kinematic", limit=1, progress=False).rows
    assert third[0]["skipped"]


# ------------------------------------------------------------------------------ property test

# A cut alone (the torn last chunk is kept as far as its messages decode: no CRC can cover a
# part of a chunk), or flips and block overwrites anywhere (every chunk kept must pass its CRC).
damage = st.one_of(
    st.tuples(st.just("cut"), st.floats(0.0, 1.0), st.just(b"")).map(lambda op: [op]),
    st.lists(
        st.one_of(
            st.tuples(st.just("flip"), st.floats(0.0, 1.0), st.integers(0, 7).map(lambda b: bytes([1 << b]))),
            st.tuples(st.just("block"), st.floats(0.0, 1.0), st.binary(min_size=1, max_size=4096)),
        ),
        min_size=1,
        max_size=4,
    ),
)


def _damage(data: bytes, ops: list[tuple[str, float, bytes]]) -> bytes:
    b = bytearray(data)
    for kind, frac, arg in ops:
        i = 17 + int((len(b) - 17) * frac)  # the magic and the header record stay
        if kind == "cut":
            del b[i:]
        elif kind == "flip" and i < len(b):
            b[i] ^= arg[0]
        elif kind == "block":
            b[i : i + len(arg)] = arg
    return bytes(b)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=damage)
def test_recover_never_raises_and_never_invents_a_message(tmp_path: Path, source: tuple[str, bytes], ops) -> None:  # type: ignore[no-untyped-def]
    _, data = source
    p = tmp_path / "hyp.mcap"
    p.write_bytes(_damage(data, ops))
    out = tmp_path / "hyp-rec.mcap"
    recover(p, out)
    got = saved(out)
    assert len(got) == len(set(got))
    assert written(got, data), "recover saved a message that was never written"


# ------------------------------------------------------------------------------ conformance

CONFORMANCE = ROOT.parent / "shared" / "mcap-conformance"
FEATURES = {"ch", "chx", "mx", "ax", "mdx", "rch", "rsh", "st", "sum", "pad"}


def _conformance_inputs() -> list[Path]:
    return sorted(CONFORMANCE.glob("*/*.json")) if CONFORMANCE.is_dir() else []


def _rebuild(spec: dict, path: Path) -> None:
    """Rebuild a conformance input with the ``mcap`` package's writer (every option its variant
    names; padding, which that writer cannot add, is left out)."""
    from mcap.writer import IndexType  # noqa: PLC0415

    feats = set(spec["meta"]["variant"]["features"])
    index = IndexType.NONE
    for feat, it in (
        ("chx", IndexType.CHUNK),
        ("mx", IndexType.MESSAGE),
        ("ax", IndexType.ATTACHMENT),
        ("mdx", IndexType.METADATA),
    ):
        if feat in feats:
            index |= it
    with open(path, "wb") as f:
        w = McapWriter(
            f,
            compression=CompressionType.NONE,
            index_types=index,
            repeat_channels="rch" in feats,
            repeat_schemas="rsh" in feats,
            use_chunking="ch" in feats,
            use_statistics="st" in feats,
            use_summary_offsets="sum" in feats,
        )
        header = next(r for r in spec["records"] if r["type"] == "Header")
        hf = dict(header["fields"])
        w.start(profile=hf["profile"], library=hf["library"])
        for rec in spec["records"]:
            fields = dict(rec["fields"])
            if rec["type"] == "Schema" and rec is _first(spec, "Schema", fields["id"]):
                w.register_schema(fields["name"], fields["encoding"], bytes(int(x) for x in fields["data"]))
            elif rec["type"] == "Channel" and rec is _first(spec, "Channel", fields["id"]):
                w.register_channel(
                    fields["topic"], fields["message_encoding"], int(fields["schema_id"]), fields["metadata"]
                )
            elif rec["type"] == "Message":
                w.add_message(
                    int(fields["channel_id"]),
                    int(fields["log_time"]),
                    bytes(int(x) for x in fields["data"]),
                    int(fields["publish_time"]),
                    int(fields["sequence"]),
                )
            elif rec["type"] == "Attachment":
                w.add_attachment(
                    int(fields["create_time"]),
                    int(fields["log_time"]),
                    fields["name"],
                    fields["media_type"],
                    bytes(int(x) for x in fields["data"]),
                )
            elif rec["type"] == "Metadata":
                w.add_metadata(fields["name"], fields["metadata"])
        w.finish()


def _first(spec: dict, kind: str, ident: str) -> dict:
    return next(r for r in spec["records"] if r["type"] == kind and dict(r["fields"])["id"] == ident)


def _expected(spec: dict) -> tuple[dict[str, int], list[str], dict[str, dict[str, str]]]:
    chans = {dict(r["fields"])["id"]: dict(r["fields"])["topic"] for r in spec["records"] if r["type"] == "Channel"}
    counts: dict[str, int] = {}
    for r in spec["records"]:
        if r["type"] == "Message":
            topic = chans[dict(r["fields"])["channel_id"]]
            counts[topic] = counts.get(topic, 0) + 1
    atts = [dict(r["fields"])["name"] for r in spec["records"] if r["type"] == "Attachment"]
    meta = {
        dict(r["fields"])["name"]: dict(r["fields"])["metadata"] for r in spec["records"] if r["type"] == "Metadata"
    }
    return counts, atts, meta


def _independent_ok(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            list(StreamReader(f, validate_crcs=True).records)
    except Exception:  # the independent reader rejects the rebuilt file: not a valid input
        return False
    return True


@pytest.mark.skipif(not _conformance_inputs(), reason="../shared/mcap-conformance is not in this checkout")
def test_every_conformance_input_reads_and_passes_doctor(tmp_path: Path) -> None:
    checked, rejected = 0, []
    for spec_path in _conformance_inputs():
        spec = json.loads(spec_path.read_text())
        out = tmp_path / f"{spec_path.stem}.mcap"
        _rebuild(spec, out)
        if not _independent_ok(out):
            rejected.append(spec_path.stem)
            continue
        counts, atts, meta = _expected(spec)
        with LogReader(out) as r:
            topics = {t: i.count for t, i in r.topics().items()}
            assert topics == counts, (spec_path.stem, topics, counts)
            assert sorted(r.attachments()) == sorted(atts), spec_path.stem
            assert r.metadata() == meta, spec_path.stem
            for t in topics:
                assert len(r.raw_messages(t)[1]) == counts[t]
        rep = doctor(out)
        assert rep.ok, (spec_path.stem, rep.problems)
        assert {tp.topic: tp.count for tp in rep.topics} == counts
        assert sorted(rep.attachments) == sorted(atts) and sorted(rep.metadata) == sorted(meta)
        checked += 1
    print(f"conformance: {checked} rebuilt inputs checked, {len(rejected)} rejected by the independent reader")
    assert checked >= 100


def test_unknown_trailing_bytes_in_records_are_skipped(tmp_path: Path) -> None:
    """Padding after a record's known fields (the conformance 'pad' variants) is ignored."""
    from workbench.core.records import Channel, Header, Schema  # noqa: PLC0415

    pad = b"\x00\x01\x02"

    def padded(rec: bytes) -> bytes:
        op, length = struct.unpack_from("<BQ", rec)
        return struct.pack("<BQ", op, length + len(pad)) + rec[9:] + pad

    body = Header("", "").encode() + padded(Schema(1, "Example", "c", b"\x04\x05\x06").encode())
    body += padded(Channel(1, 1, "example", "a", {"foo": "bar"}).encode())
    msg = struct.pack("<HIQQ", 1, 0, 5, 5) + b"\x01\x02\x03"
    body += struct.pack("<BQ", Op.MESSAGE, len(msg)) + msg
    data = MAGIC + body + struct.pack("<BQI", Op.DATA_END, 4, 0) + struct.pack("<BQQQI", Op.FOOTER, 20, 0, 0, 0) + MAGIC
    p = tmp_path / "pad.mcap"
    p.write_bytes(data)
    with LogReader(p) as r:
        assert {t: i.count for t, i in r.topics().items()} == {"example": 1}
        assert r.raw_messages("example")[1] == [b"\x01\x02\x03"]
        assert r.channels()[1].metadata == {"foo": "bar"}
    rep = doctor(p)
    assert rep.ok, rep.problems
    assert "not indexed" in rep.verdict


def test_a_file_without_summary_is_read_by_streaming(tmp_path: Path) -> None:
    src = tmp_path / "ok.mcap"
    data = write_ours(src).read_bytes()
    footer = len(data) - 8 - 29
    summary_start = struct.unpack_from("<Q", data, footer + 9)[0]
    bare = data[:summary_start] + struct.pack("<BQQQI", Op.FOOTER, 20, 0, 0, 0) + MAGIC
    p = tmp_path / "bare.mcap"
    p.write_bytes(bare)
    with LogReader(p) as r, LogReader(src) as ref:
        assert {t: i.count for t, i in r.topics().items()} == {"/imu": N_IMU, "/sonar/c": N_SONAR}
        for t in ("/imu", "/sonar/c"):
            a, b = r.read_columns(t), ref.read_columns(t)
            assert all(np.array_equal(a[k], b[k]) for k in ("log_time", "header.stamp"))
        assert r.metadata() == ref.metadata() and r.attachments() == ref.attachments()
        assert r.time_range() == ref.time_range()
    rep = doctor(p)
    assert rep.ok and rep.notes, rep.problems


def test_bounded_decompression_refuses_a_size_beyond_the_declared(tmp_path: Path) -> None:
    import zstandard  # noqa: PLC0415

    from workbench.core.records import Limits, RecordError, decompress  # noqa: PLC0415

    data = zstandard.ZstdCompressor().compress(bytes(100_000))
    with pytest.raises(RecordError, match="more than the 1000 bytes"):
        decompress("zstd", data, 1000, "chunk at byte 9")
    with pytest.raises(RecordError, match="bomb"):
        decompress("zstd", data, 1 << 28, "chunk at byte 9", Limits(floor_bytes=1 << 20))
    assert len(decompress("zstd", data, 100_000, "chunk at byte 9")) == 100_000
    with pytest.raises(RecordError, match="above the bound"):
        decompress("", bytes(10), 10, "chunk", Limits(max_chunk_bytes=5))
    print(textwrap.shorten(str(Limits()), 80))
    # a configuration's [logfile] bounds hold for one block (the CLI's command), then the ones before
    from workbench.core.records import default_limits, limits_in_force  # noqa: PLC0415

    before = default_limits()
    with limits_in_force(Limits.of(1, 1024, 1, 1)):
        assert default_limits().max_memory_bytes == 1 << 20
        with pytest.raises(RecordError, match="above the bound of 1048576 bytes"):
            decompress("zstd", zstandard.ZstdCompressor().compress(bytes(2 << 20)), 2 << 20, "chunk at byte 9")
    assert default_limits() == before


def test_ingest_redoes_a_run_whose_output_is_damaged(tmp_path: Path) -> None:
    from ingest.runner import ingest  # noqa: PLC0415

    src = tmp_path / "log.csv"
    src.write_text("t,az\n" + "".join(f"{i * 0.01:.2f},9.8\n" for i in range(2000)))
    mp = tmp_path / "map.toml"
    mp.write_text(
        'format = "csv"\n[time]\ncolumn = "t"\n[[topic]]\nname = "/imu"\n[topic.fields]\n"linear_acceleration.z" = "az"\n'
    )
    camp = tmp_path / "camp"
    first = ingest([str(src)], camp, mapping=str(mp), progress=False)[0]
    assert first.status == "ingested"
    assert ingest([str(src)], camp, mapping=str(mp), progress=False)[0].status == "skipped"
    out = Path(first.path)
    data = bytearray(out.read_bytes())
    start, _, _ = layout(bytes(data))[0]
    data[start + 120] ^= 0x55
    out.write_bytes(bytes(data))
    again = ingest([str(src)], camp, mapping=str(mp), progress=False)[0]
    assert again.status == "ingested" and "chunk at byte" in again.redone
    assert doctor(out).ok
