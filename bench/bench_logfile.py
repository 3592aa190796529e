"""Benchmark: write and read /imu messages with the workbench's columnar MCAP path vs mcap_ros2,
and check a 100 MB file with ``doctor``.

Targets (issue 2): write >= 4x ``mcap_ros2.writer.Writer``; read into a polars frame >= 30x
``mcap_ros2.reader.read_ros2_messages`` (the peer's messages are turned into the same frame).
Rates are messages per second, medians of several runs. The peers are measured on a smaller
count in the same run (at ~12k msg/s a million messages would take minutes per repetition);
a per-message rate does not depend on the count.

Issue 12 adds ``doctor`` throughput (MB/s) on a 100 MB file (10 MB with --quick) beside the
``mcap`` Python package's reader validating CRCs while it iterates every message (the Go mcap
CLI cannot be installed here: no Go toolchain and no package of it in the registries).

    python bench/bench_logfile.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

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
    n = t.size
    start = time.perf_counter()
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/Imu", schema_text("sensor_msgs/msg/Imu"))
        zeros = [0.0] * 9
        for i in range(n):
            ns = int(t[i])
            msg = {
                "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "base_link"},
                "orientation": {ax: float(cols[f"orientation.{ax}"][i]) for ax in "xyzw"},
                "orientation_covariance": zeros,
                "angular_velocity": {ax: float(cols[f"angular_velocity.{ax}"][i]) for ax in "xyz"},
                "angular_velocity_covariance": zeros,
                "linear_acceleration": {ax: float(cols[f"linear_acceleration.{ax}"][i]) for ax in "xyz"},
                "linear_acceleration_covariance": zeros,
            }
            w.write_message("/imu", schema, msg, log_time=ns, publish_time=ns)
        w.finish()
    return time.perf_counter() - start


def peer_read(path: Path) -> float:
    start = time.perf_counter()
    rows: dict[str, list[float]] = {
        k: [] for k in ("log_time", "header.stamp", "ax", "ay", "az", "wx", "wy", "wz", "qx", "qy", "qz", "qw")
    }
    for m in read_ros2_messages(str(path), topics=["/imu"]):
        msg = m.ros_msg
        rows["log_time"].append(m.log_time_ns)
        rows["header.stamp"].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        la, av, o = msg.linear_acceleration, msg.angular_velocity, msg.orientation
        rows["ax"].append(la.x)
        rows["ay"].append(la.y)
        rows["az"].append(la.z)
        rows["wx"].append(av.x)
        rows["wy"].append(av.y)
        rows["wz"].append(av.z)
        rows["qx"].append(o.x)
        rows["qy"].append(o.y)
        rows["qz"].append(o.z)
        rows["qw"].append(o.w)
    pl.DataFrame(rows)
    return time.perf_counter() - start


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, under a minute")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n_ours = 100_000 if args.quick else 1_000_000
    n_peer = 10_000 if args.quick else 100_000
    t, cols = imu_data(n_ours)
    tp, colsp = t[:n_peer], {k: (v[:n_peer] if isinstance(v, np.ndarray) else v) for k, v in cols.items()}
    w_ours, r_ours, w_peer, r_peer = [], [], [], []
    with tempfile.TemporaryDirectory() as d:
        ours_path, peer_path = Path(d) / "ours.mcap", Path(d) / "peer.mcap"
        for _ in range(args.repeat):
            w_ours.append(n_ours / ours_write(ours_path, t, cols))
            dt, frame = ours_read(ours_path)
            r_ours.append(n_ours / dt)
            assert frame.height == n_ours
            w_peer.append(n_peer / peer_write(peer_path, tp, colsp))
            r_peer.append(n_peer / peer_read(peer_path))
        size = ours_path.stat().st_size
        big = big_file(Path(d) / "big.mcap", 10 if args.quick else 100)
        big_mb = big.stat().st_size / 1e6
        d_ours = [doctor_rate(big) for _ in range(3)]
        d_peer = [peer_check_rate(big) for _ in range(1 if args.quick else 2)]
    rows = [
        ("write /imu", statistics.median(w_ours), statistics.median(w_peer), "mcap_ros2.writer.Writer"),
        (
            "read /imu into a polars frame",
            statistics.median(r_ours),
            statistics.median(r_peer),
            "mcap_ros2.reader.read_ros2_messages",
        ),
    ]
    out = [
        {"metric": m, "unit": "msg/s", "ours": round(o), "peer": round(p), "peer_name": name, "ratio": round(o / p, 2)}
        for m, o, p, name in rows
    ]
    o, p = statistics.median(d_ours), statistics.median(d_peer)
    out.append(
        {
            "metric": f"doctor on a {big_mb:.0f} MB file",
            "unit": "MB/s",
            "ours": round(o, 1),
            "peer": round(p, 1),
            "peer_name": "mcap.reader (validate_crcs, every message)",
            "ratio": round(o / p, 2),
        }
    )
    if args.json:
        print(json.dumps({"rows": out}, indent=2))
        return 0
    print(f"/imu messages: ours {n_ours:,}, peer {n_peer:,}; median of {args.repeat} runs; file {size / 1e6:.1f} MB")
    print(f"{'metric':34} {'ours msg/s':>12} {'peer msg/s':>12} {'ratio':>7}  peer")
    for r in out:
        unit = "" if r["unit"] == "msg/s" else f" {r['unit']}"
        print(f"{r['metric']:34} {r['ours']:>12,}{unit} {r['peer']:>12,}{unit} {r['ratio']:>6.1f}x  {r['peer_name']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
