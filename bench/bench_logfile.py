"""Benchmark: write and read /imu messages with the workbench's columnar MCAP path, and check a
100 MB file with ``doctor``, against the peers and against the physical limits, in one run.

Peers: ``mcap_ros2``'s writer and reader (issue 2's targets: write >= 4x, read into a polars
frame >= 30x; issue 35's: >= 30x and >= 100x), mcap-ros2-support-fast with small-mcap (a faster
pure-Python ROS 2 codec), rosbags' CDR deserializer over the ``mcap`` package's reader, and for
``doctor`` the ``mcap`` package's reader validating CRCs while it iterates every message (the Go
mcap CLI cannot be installed here). Every peer's messages become the same polars frame.

Limits (issue 35): the file's own chunks, timed alone on one thread in the same run: zstd at
level 1 compressing each chunk's records (write: goal 70% of it), decompressing them (read into
polars: goal 50%), decompressing them and their CRC-32 (doctor: goal 50%). The workbench uses two
threads where it can; the limits are one thread's, as the issue defines them.

Rates are messages per second (doctor: MB/s), medians of several runs. The peers are measured
on a smaller count (at ~10k msg/s a million messages would take minutes per repetition); a
per-message rate does not depend on the count. Absolute rates vary 2-3x on shared machines:
compare the ratios of one run.

    python bench/bench_logfile.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import zstandard

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.reader import read_ros2_messages  # noqa: E402
from mcap_ros2.writer import Writer as Ros2Writer  # noqa: E402

from workbench.core.cdr import schema_text  # noqa: E402
from workbench.core.doctor import doctor  # noqa: E402
from workbench.core.logfile import LogReader, LogWriter  # noqa: E402

T0 = 1_700_000_000 * 10**9


def imu_data(n: int) -> tuple[np.ndarray, dict[str, Any]]:
    rng = np.random.default_rng(0)
    t = T0 + np.arange(n, dtype=np.int64) * 5_000_000  # 200 Hz
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = rng.normal(0, 0.3, (n, 3))
    a = rng.normal(0, 1.0, (n, 3)) + np.array([0.0, 0.0, 9.81])
    cols: dict[str, Any] = {"header.stamp": t, "header.frame_id": "base_link"}
    for i, ax in enumerate("xyzw"):
        cols[f"orientation.{ax}"] = q[:, i]
    for i, ax in enumerate("xyz"):
        cols[f"angular_velocity.{ax}"] = w[:, i]
        cols[f"linear_acceleration.{ax}"] = a[:, i]
    return t, cols


def ours_write(path: Path, t: np.ndarray, cols: dict[str, np.ndarray]) -> float:
    path.unlink(missing_ok=True)  # every writer writes a new file (not the filesystem freeing the last one)
    start = time.perf_counter()
    with LogWriter(path) as w:
        w.write_columns("/imu", t, cols)
    return time.perf_counter() - start


def ours_read(path: Path) -> tuple[float, pl.DataFrame]:
    start = time.perf_counter()
    with LogReader(path) as r:
        frame = r.read_frame("/imu")
    return time.perf_counter() - start, frame


def peer_write(path: Path, t: np.ndarray, cols: dict[str, np.ndarray]) -> float:
    path.unlink(missing_ok=True)
    start = time.perf_counter()
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/Imu", schema_text("sensor_msgs/msg/Imu"))
        for i in range(t.size):
            ns = int(t[i])
            w.write_message("/imu", schema, _imu_dict(t, cols, i), log_time=ns, publish_time=ns)
        w.finish()
    return time.perf_counter() - start


def peer_read(path: Path) -> float:
    start = time.perf_counter()
    rows: dict[str, list[float]] = {k: [] for k in ("log_time", "header.stamp", *_FIELDS)}
    for m in read_ros2_messages(str(path), topics=["/imu"]):
        _row(rows, m.log_time_ns, m.ros_msg)
    pl.DataFrame(rows)
    return time.perf_counter() - start


def _imu_dict(t: np.ndarray, cols: dict[str, Any], i: int) -> dict[str, Any]:
    ns = int(t[i])
    zeros = [0.0] * 9
    return {
        "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "base_link"},
        "orientation": {ax: float(cols[f"orientation.{ax}"][i]) for ax in "xyzw"},
        "orientation_covariance": zeros,
        "angular_velocity": {ax: float(cols[f"angular_velocity.{ax}"][i]) for ax in "xyz"},
        "angular_velocity_covariance": zeros,
        "linear_acceleration": {ax: float(cols[f"linear_acceleration.{ax}"][i]) for ax in "xyz"},
        "linear_acceleration_covariance": zeros,
    }


def fast_write(path: Path, t: np.ndarray, cols: dict[str, np.ndarray]) -> float:
    """mcap-ros2-support-fast's encoder with small-mcap's writer (zstd, chunked, indexed)."""
    from mcap_ros2_support_fast import ROS2EncoderFactory  # noqa: PLC0415
    from small_mcap import McapWriter  # noqa: PLC0415

    path.unlink(missing_ok=True)
    start = time.perf_counter()
    with open(path, "wb") as f:
        w = McapWriter(f, encoder_factory=ROS2EncoderFactory())
        w.start(profile="ros2")
        w.add_schema(1, "sensor_msgs/msg/Imu", "ros2msg", schema_text("sensor_msgs/msg/Imu").encode())
        w.add_channel(1, "/imu", "cdr", 1)
        for i in range(t.size):
            ns = int(t[i])
            w.add_message_encode(1, ns, _imu_dict(t, cols, i), ns)
        w.finish()
    return time.perf_counter() - start


def fast_read(path: Path) -> float:
    """small-mcap's reader with mcap-ros2-support-fast's decoder, into the same polars frame."""
    from mcap_ros2_support_fast.decoder import DecoderFactory  # noqa: PLC0415
    from small_mcap import read_message_decoded  # noqa: PLC0415

    start = time.perf_counter()
    rows: dict[str, list[float]] = {k: [] for k in ("log_time", "header.stamp", *_FIELDS)}
    with open(path, "rb") as f:
        for m in read_message_decoded(f, decoder_factories=[DecoderFactory()]):
            _row(rows, m.message.log_time, m.decoded_message)
    pl.DataFrame(rows)
    return time.perf_counter() - start


def rosbags_read(path: Path) -> float:
    """rosbags' CDR deserializer over the mcap package's raw messages, into the same frame."""
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    ts = get_typestore(Stores.ROS2_HUMBLE)
    start = time.perf_counter()
    rows: dict[str, list[float]] = {k: [] for k in ("log_time", "header.stamp", *_FIELDS)}
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/imu"]):
            _row(rows, msg.log_time, ts.deserialize_cdr(msg.data, "sensor_msgs/msg/Imu"))
    pl.DataFrame(rows)
    return time.perf_counter() - start


_FIELDS = ("ax", "ay", "az", "wx", "wy", "wz", "qx", "qy", "qz", "qw")


def _row(rows: dict[str, list[float]], log_time: int, msg: Any) -> None:
    rows["log_time"].append(log_time)
    rows["header.stamp"].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    la, av, o = msg.linear_acceleration, msg.angular_velocity, msg.orientation
    for k, v in zip(_FIELDS, (la.x, la.y, la.z, av.x, av.y, av.z, o.x, o.y, o.z, o.w), strict=True):
        rows[k].append(v)


@dataclass
class Limits:
    """The physical limits of the file's own chunks, timed alone on this machine in this run
    (one thread): zstd-1 compressing each chunk's records, decompressing them, and that plus CRC-32."""

    compress_s: float
    decompress_s: float
    decompress_crc_s: float


def limits(path: Path, repeat: int) -> Limits:
    with LogReader(path) as r:
        records = [r._decompress_chunk(ci) for ci in r.index.summary.chunk_indexes]
    comp = [zstandard.ZstdCompressor(level=1).compress(x) for x in records]

    def timed(fn: Any) -> float:
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    def squash() -> None:
        c = zstandard.ZstdCompressor(level=1)
        for x in records:
            c.compress(x)

    def expand(crc: bool) -> None:
        d = zstandard.ZstdDecompressor()
        for x in comp:
            out = d.decompress(x)
            if crc:
                zlib.crc32(out)

    return Limits(timed(squash), timed(lambda: expand(False)), timed(lambda: expand(True)))


def big_file(path: Path, megabytes: int) -> Path:
    """An MCAP of noisy /imu messages of about ``megabytes`` MB (about 110 bytes each on disk)."""
    total = megabytes * 1_000_000 // 110
    per = min(total, 200_000)
    t, cols = imu_data(per)
    with LogWriter(path) as w:
        for k in range(max(1, round(total / per))):
            tk = t + k * per * 5_000_000
            w.write_columns("/imu", tk, {**cols, "header.stamp": tk})
    return path


def doctor_rate(path: Path) -> float:
    start = time.perf_counter()
    rep = doctor(path)
    dt = time.perf_counter() - start
    assert rep.ok, rep.problems
    return path.stat().st_size / 1e6 / dt


def peer_check_rate(path: Path) -> float:
    start = time.perf_counter()
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False))
    dt = time.perf_counter() - start
    assert n > 0
    return path.stat().st_size / 1e6 / dt


def _median_rate(count: int, fn: Any, path: Path, *args: Any, repeat: int) -> float:
    return statistics.median(count / fn(path, *args) for _ in range(repeat))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, under a minute")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n_ours = 100_000 if args.quick else 1_000_000
    n_peer = 10_000 if args.quick else 100_000
    rep, rep_peer = args.repeat, 1 if args.quick else 3
    t, cols = imu_data(n_ours)
    tp, colsp = t[:n_peer], {k: (v[:n_peer] if isinstance(v, np.ndarray) else v) for k, v in cols.items()}
    with tempfile.TemporaryDirectory() as d:
        ours_path, peer_path = Path(d) / "ours.mcap", Path(d) / "peer.mcap"
        w_ours, r_ours = [], []
        for _ in range(rep):
            w_ours.append(n_ours / ours_write(ours_path, t, cols))
            dt, frame = ours_read(ours_path)
            r_ours.append(n_ours / dt)
            assert frame.height == n_ours
        lim = limits(ours_path, rep)
        w_peer = _median_rate(n_peer, peer_write, peer_path, tp, colsp, repeat=rep_peer)
        w_fast = _median_rate(n_peer, fast_write, peer_path, tp, colsp, repeat=rep_peer)
        with LogWriter(peer_path) as lw:  # the peers read what ours writes
            lw.write_columns("/imu", tp, colsp)
        r_peer = _median_rate(n_peer, peer_read, peer_path, repeat=rep_peer)
        r_fast = _median_rate(n_peer, fast_read, peer_path, repeat=rep_peer)
        r_bags = _median_rate(n_peer, rosbags_read, peer_path, repeat=rep_peer)
        size = ours_path.stat().st_size
        big = big_file(Path(d) / "big.mcap", 10 if args.quick else 100)
        big_mb = big.stat().st_size / 1e6
        d_ours = statistics.median(doctor_rate(big) for _ in range(3))
        d_peer = statistics.median(peer_check_rate(big) for _ in range(1 if args.quick else 2))
        d_lim = big_mb / limits(big, 3).decompress_crc_s
    w, r = statistics.median(w_ours), statistics.median(r_ours)
    one = "(one thread, the same records)"
    table: list[tuple[str, str, float, float, str]] = [
        ("write /imu", "msg/s", w, w_peer, "mcap_ros2.writer.Writer"),
        ("write /imu", "msg/s", w, w_fast, "mcap-ros2-support-fast + small-mcap writer"),
        ("write /imu: share of the compression limit", "msg/s", w, n_ours / lim.compress_s, f"zstd-1 alone {one}"),
        ("read /imu into a polars frame", "msg/s", r, r_peer, "mcap_ros2.reader.read_ros2_messages"),
        ("read /imu into a polars frame", "msg/s", r, r_fast, "mcap-ros2-support-fast + small-mcap reader"),
        ("read /imu into a polars frame", "msg/s", r, r_bags, "rosbags deserialize_cdr over mcap.reader"),
        ("read /imu: share of decompression", "msg/s", r, n_ours / lim.decompress_s, f"zstd decompression alone {one}"),
        (f"doctor on a {big_mb:.0f} MB file", "MB/s", d_ours, d_peer, "mcap.reader (validate_crcs, every message)"),
        (
            f"doctor on a {big_mb:.0f} MB file: share of the limit",
            "MB/s",
            d_ours,
            d_lim,
            f"zstd decompression + CRC-32 alone {one}",
        ),
    ]
    out = [
        {
            "metric": m,
            "unit": u,
            "ours": round(o) if u == "msg/s" else round(o, 1),
            "peer": round(p) if u == "msg/s" else round(p, 1),
            "peer_name": name,
            "ratio": round(o / p, 2),
        }
        for m, u, o, p, name in table
    ]
    if args.json:
        print(json.dumps({"rows": out}, indent=2))
        return 0
    print(
        f"/imu messages: ours {n_ours:,}, peers {n_peer:,}; medians of {rep} (peers {rep_peer}) runs; file {size / 1e6:.1f} MB"
    )
    print(f"{'metric':48} {'ours':>12} {'peer':>12} {'ratio':>7}  peer")
    for row in out:
        print(
            f"{row['metric']:48} {row['ours']:>12,} {row['peer']:>12,} {row['ratio']:>6.2f}x  {row['peer_name']} ({row['unit']})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
