"""`workbench mcap info|filter|merge|split|cat`, checked against the `mcap` package's reader."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from workbench.core import mcaptools as mt
from workbench.core.logfile import LogReader, LogWriter

T0 = 1_700_000_000_000_000_000


def recording(path: Path, n: int = 6000, seed: int = 0) -> Path:
    """/imu at 200 Hz and /odom at 50 Hz interleaved, with an attachment and metadata."""
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 5_000_000
    with LogWriter(path, chunk_size=16 * 1024) as w:
        w.write_columns(
            "/imu", t, {"angular_velocity.z": rng.normal(size=n), "linear_acceleration.z": 9.8 + rng.normal(size=n)}
        )
        w.write_columns("/odom", t[::4] + 1, {"twist.twist.linear.x": rng.normal(size=n // 4)})
        w.add_metadata("run", {"run_id": "r1"})
        w.add_attachment("notes.txt", b"field notes", "text/plain")
    return path


def other_writer(path: Path, chunked: bool) -> Path:
    """A file from the `mcap` package's writer (lz4 chunks, or no chunks at all)."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.LZ4, use_chunking=chunked)
        w.start(profile="", library="test")
        sid = w.register_schema("raw", "", b"")
        a = w.register_channel("/a", "application/octet-stream", sid)
        b = w.register_channel("/b", "application/octet-stream", sid)
        for i in range(500):
            w.add_message(a if i % 3 else b, T0 + i * 1_000_000, f"m{i}".encode(), T0 + i * 1_000_000, i)
        w.add_metadata("who", {"k": "v"})
        w.finish()
    return path


def messages(path: Path) -> list[tuple[str, int, int, int, bytes]]:
    with open(path, "rb") as f:
        r = make_reader(f)
        return [
            (c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, c, m in r.iter_messages(log_time_order=True)
        ]


def extras(path: Path) -> tuple[list[tuple[str, bytes]], list[tuple[str, dict[str, str]]]]:
    with open(path, "rb") as f:
        r = make_reader(f)
        return [(a.name, a.data) for a in r.iter_attachments()], [(m.name, dict(m.metadata)) for m in r.iter_metadata()]


def test_split_then_merge_gives_every_message_once_in_order(tmp_path: Path) -> None:
    src = recording(tmp_path / "rec.mcap")
    want = messages(src)
    parts = mt.split(src, tmp_path / "parts", every_s=7.0)
    assert len(parts.outputs) == 5 and parts.messages == len(want)
    # the pieces hold every message once, and the first one the attachments and metadata
    assert sum(len(messages(Path(p))) for p in parts.outputs) == len(want)
    assert extras(Path(parts.outputs[0])) == extras(src)
    assert extras(Path(parts.outputs[1])) == ([], [])
    rep = mt.merge(list(reversed(parts.outputs)), tmp_path / "merged.mcap")  # any order of the pieces
    got = messages(tmp_path / "merged.mcap")
    assert got == want
    assert [t for t, *_ in got] == [t for t, *_ in want]
    assert rep.messages == len(want) and rep.per_topic == {"/imu": 6000, "/odom": 1500}
    assert extras(tmp_path / "merged.mcap") == extras(src)
    with LogReader(tmp_path / "merged.mcap") as r:  # the summary's counts are exact
        assert {t: i.count for t, i in r.topics().items()} == rep.per_topic


def test_split_by_size_and_filter_then_merge_round_trip(tmp_path: Path) -> None:
    src = recording(tmp_path / "rec.mcap")
    want = messages(src)
    parts = mt.split(src, tmp_path / "sz", max_bytes=40_000)
    assert len(parts.outputs) > 5
    for p in parts.outputs:
        assert sum(len(m[4]) + 31 for m in messages(Path(p))) <= 40_000 + 400
    mt.merge(list(parts.outputs), tmp_path / "m.mcap")
    assert messages(tmp_path / "m.mcap") == want
    a = mt.filter_file(src, tmp_path / "imu.mcap", mt.Selection(topics=("/imu",)))
    b = mt.filter_file(src, tmp_path / "odom.mcap", mt.Selection(pattern=r"^/od"))
    assert a.per_topic == {"/imu": 6000} and b.per_topic == {"/odom": 1500}
    mt.merge([tmp_path / "imu.mcap", tmp_path / "odom.mcap"], tmp_path / "back.mcap")
    assert messages(tmp_path / "back.mcap") == want
    # a time range: [start, end) in log time
    lo, hi = T0 + 2 * 10**9, T0 + 3 * 10**9
    mt.filter_file(src, tmp_path / "cut.mcap", mt.Selection(start_ns=lo, end_ns=hi))
    assert messages(tmp_path / "cut.mcap") == [m for m in want if lo <= m[1] < hi]


def test_merge_with_a_shift_interleaves_and_dedupes(tmp_path: Path) -> None:
    a = recording(tmp_path / "a.mcap", n=2000, seed=1)
    b = recording(tmp_path / "b.mcap", n=2000, seed=2)
    shift = 2_500_000  # half an /imu period: b's messages fall between a's
    rep = mt.merge([a, b], tmp_path / "ab.mcap", shifts_ns=[0, shift])
    got = messages(tmp_path / "ab.mcap")
    assert len(got) == 2 * 2500 and rep.messages == len(got)
    assert all(got[i][1] <= got[i + 1][1] for i in range(len(got) - 1))
    want_b = [(t, lt + shift, pt + shift, s, d) for t, lt, pt, s, d in messages(b)]
    assert sorted(m for m in got if (m[1] - T0) % 5_000_000 in (shift, shift + 1)) == sorted(want_b)
    # the same schema and channel once; the same metadata record and attachment once (noted)
    with LogReader(tmp_path / "ab.mcap") as r:
        assert len(r.index.summary.channels) == 2 and len(r.index.summary.schemas) == 2
    assert len(extras(tmp_path / "ab.mcap")[1]) == 1 and any("kept once" in n for n in rep.notes)


@pytest.mark.parametrize("chunked", [True, False])
def test_files_of_other_writers(tmp_path: Path, chunked: bool) -> None:
    src = other_writer(tmp_path / "o.mcap", chunked)
    want = messages(src)
    parts = mt.split(src, tmp_path / "p", every_s=0.2)
    mt.merge(list(parts.outputs), tmp_path / "m.mcap")
    assert messages(tmp_path / "m.mcap") == want
    assert extras(tmp_path / "m.mcap")[1] == [("who", {"k": "v"})]
    info = mt.info(src)
    assert {t.topic: t.count for t in info.topics} == {"/a": 333, "/b": 167}


def test_cat_csv_and_ndjson_are_lossless_and_parquet_matches(tmp_path: Path) -> None:
    src = recording(tmp_path / "rec.mcap", n=2000)
    with LogReader(src) as r:
        frame = r.read_frame("/imu")
    out = io.StringIO()
    assert mt.cat(src, out, mt.Selection(topics=("/imu",)), "csv") == 2000
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert [int(r["log_time"]) for r in rows] == frame["log_time"].to_list()
    assert [float(r["angular_velocity.z"]) for r in rows] == frame["angular_velocity.z"].to_list()
    assert [float(r["orientation_covariance[8]"]) for r in rows] == [0.0] * 2000
    out = io.StringIO()
    n = mt.cat(src, out, mt.Selection(), "ndjson")
    lines = [json.loads(x) for x in out.getvalue().splitlines()]
    assert n == len(lines) == 2500
    assert [x["log_time"] for x in lines] == sorted(x["log_time"] for x in lines)
    imu = [x for x in lines if x["topic"] == "/imu"]
    assert [x["angular_velocity.z"] for x in imu] == frame["angular_velocity.z"].to_list()
    assert mt.to_parquet(src, "/imu", tmp_path / "imu.parquet") == 2000
    assert pl.read_parquet(tmp_path / "imu.parquet").equals(frame)


def test_memory_does_not_follow_the_file(tmp_path: Path) -> None:
    small, big = recording(tmp_path / "s.mcap", n=4000), recording(tmp_path / "b.mcap", n=40_000)
    peaks = []
    for src in (small, big):
        tracemalloc.start()
        mt.merge([src], tmp_path / f"out-{src.stem}.mcap", shifts_ns=[1])  # a shift: every chunk rewritten
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert big.stat().st_size > 8 * small.stat().st_size
    assert peaks[1] < 2 * peaks[0] + 2_000_000, peaks


def test_errors_are_one_line_and_say_what_to_do(tmp_path: Path) -> None:
    src = recording(tmp_path / "rec.mcap", n=400)
    (tmp_path / "not.mcap").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "workbench", "mcap", *args], capture_output=True, text=True, check=False
        )

    bad = run("merge", str(tmp_path / "not.mcap"), "-o", str(tmp_path / "x.mcap"))
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert "not an MCAP file" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    none = run("filter", str(src), "-o", str(tmp_path / "y.mcap"), "--topic", "/nope")
    assert none.returncode != 0 and "no topic matches" in none.stderr and "/imu" in none.stderr
    assert not (tmp_path / "y.mcap").exists() and not list(tmp_path.glob(".y.mcap*"))
    same = run("merge", str(src), "-o", str(src))
    assert same.returncode != 0 and "one of the inputs" in same.stderr
    ok = run("info", str(src), "--json")
    assert ok.returncode == 0 and json.loads(ok.stdout)["messages"] == 500
