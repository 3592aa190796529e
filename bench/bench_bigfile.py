"""Benchmark: a big log through the pipeline, each stage's peak memory and time (issue 35, item 3).

The log is an hour of a 1 kHz /imu with /odom and /tracks/state at 50 Hz and /cmd_vel at 20 Hz
(``--quick``: 3 minutes), synthetic (gravity plus noise, a slow heading), made as one 10-minute
piece written by ``LogWriter`` and merged with itself at time shifts (``workbench.core.mcaptools
.merge``, which streams). Each stage runs as its own ``workbench`` process; its peak resident
memory is the process's ``ru_maxrss``. The stages: ``doctor``, ``ingest`` (the MCAP into a
campaign), ``analyze stability``, ``analyze peaks`` and ``view --save`` (a rerun recording).
``dataset export`` (the common case of a field log, flags instead of a spec file: the yaw rate,
forward specific force and odometry speed as observations, the /cmd_vel twist as actions, 20 Hz,
one-minute episodes split by episode). The reference for time is reading every topic of the
file once into columns (``LogReader.read_columns``) in a process of its own.

Then the same log as a ROS 1 bag (LZ4 chunks, written with rosbags from one converted piece):
``ingest`` of the bag, timed against rosbags' reader going over every message's bytes once
(unless ``--no-bag``).

Rows: each stage's peak RSS against the issue's bound of 1 GB (ratio = ours / bound: at most 1
is the goal) and its time against reading the file once (goal: at most 2).

    python bench/bench_bigfile.py [--quick] [--json] [--keep DIR] [--no-bag]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workbench.core.logfile import LogReader, LogWriter  # noqa: E402
from workbench.core.mcaptools import merge  # noqa: E402

T0 = 1_700_000_000 * 10**9
PIECE_S = 600.0
BOUND_MB = 1024.0  # the bound on a stage's peak RSS
READ_ONCE = (
    "import sys\nfrom workbench.core.logfile import LogReader\n"
    "with LogReader(sys.argv[1]) as r:\n    for t in r.topics():\n        r.read_columns(t)\n"
)
READ_BAG_ONCE = (  # rosbags' reader, every message's bytes (no decoding)
    "import sys\nfrom pathlib import Path\nfrom rosbags.rosbag1 import Reader\n"
    "with Reader(Path(sys.argv[1])) as r:\n    for _ in r.messages():\n        pass\n"
)


def piece(path: Path, seconds: float, seed: int = 0) -> Path:
    """``seconds`` of the contract topics (see the module), written in one ``LogWriter``."""
    rng = np.random.default_rng(seed)
    with LogWriter(path) as w:
        for topic, hz in (("/imu", 1000.0), ("/odom", 50.0), ("/tracks/state", 50.0), ("/cmd_vel", 20.0)):
            n = round(seconds * hz)
            t = T0 + np.round(np.arange(n) * 1e9 / hz).astype(np.int64)
            yaw = 0.2 * np.sin(np.arange(n) / hz / 30.0)
            if topic == "/imu":
                cols = {
                    "header.stamp": t,
                    "orientation.z": np.sin(yaw / 2),
                    "orientation.w": np.cos(yaw / 2),
                    "angular_velocity.x": rng.normal(0, 0.02, n),
                    "angular_velocity.y": rng.normal(0, 0.02, n),
                    "angular_velocity.z": np.gradient(yaw) * hz + rng.normal(0, 0.01, n),
                    "linear_acceleration.x": rng.normal(0, 0.3, n),
                    "linear_acceleration.y": rng.normal(0, 0.3, n),
                    "linear_acceleration.z": 9.81 + rng.normal(0, 0.5, n),
                }
            elif topic == "/odom":
                cols = {
                    "header.stamp": t,
                    "pose.pose.position.x": np.arange(n) / hz * 0.3,
                    "pose.pose.orientation.z": np.sin(yaw / 2),
                    "pose.pose.orientation.w": np.cos(yaw / 2),
                    "twist.twist.linear.x": np.full(n, 0.3),
                }
            elif topic == "/tracks/state":
                v = np.stack([np.full(n, 0.3), np.full(n, 0.3)], axis=1)
                cols = {"header.stamp": t, "velocity": v, "position": np.cumsum(v, axis=0) / hz}
            else:
                cols = {"header.stamp": t, "twist.linear.x": np.full(n, 0.3)}
            w.write_columns(topic, t, cols)
    return path


def big_bag(path: Path, seconds: float, work: Path) -> Path:
    """The same log as a ROS 1 bag (LZ4 chunks, written with rosbags): a piece's messages
    converted once (rosbags' ``cdr_to_ros1``) and written end to end at the same time shifts,
    each piece in log-time order across topics, as a recorder writes."""
    from rosbags.rosbag1 import Writer  # noqa: PLC0415 - only for this stage
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    one = piece(work / "piece-bag.mcap", min(PIECE_S, seconds))
    k = max(1, round(seconds / PIECE_S))
    ros2, ros1 = get_typestore(Stores.ROS2_HUMBLE), get_typestore(Stores.ROS1_NOETIC)
    names, types, times, datas = [], [], [], []
    with LogReader(one) as r:
        for topic, info in sorted(r.topics().items()):
            lt, payloads = r.raw_messages(topic)
            names.append(topic)
            types.append(info.msgtype)
            times.append(lt)
            datas.append([ros2.cdr_to_ros1(x, info.msgtype) for x in payloads])
    one.unlink()
    t = np.concatenate(times)
    which = np.concatenate([np.full(x.size, i) for i, x in enumerate(times)])
    at = np.concatenate([np.arange(x.size) for x in times])
    order = np.argsort(t, kind="stable")
    w = Writer(path)
    w.set_compression(Writer.CompressionFormat.LZ4)
    w.open()
    conns = [w.add_connection(n, m, typestore=ros1) for n, m in zip(names, types, strict=True)]
    for i in range(k):
        shift = round(i * PIECE_S * 1e9)
        for j in order.tolist():
            w.write(conns[which[j]], int(t[j]) + shift, datas[which[j]][at[j]])
    w.close()
    return path


def big_log(path: Path, seconds: float, work: Path) -> Path:
    """``seconds`` of log: one piece of up to ``PIECE_S``, merged with itself end to end."""
    one = piece(work / "piece.mcap", min(PIECE_S, seconds))
    k = max(1, round(seconds / PIECE_S))
    merge([one] * k, path, shifts_ns=[round(i * PIECE_S * 1e9) for i in range(k)])
    one.unlink()
    return path


@dataclass
class Stage:
    name: str
    seconds: float
    peak_mb: float
    rc: int
    said: str  # the last line it printed (errors, refusals)


def stage(name: str, cmd: list[str]) -> Stage:
    """One command in a child process: wall time and peak RSS (``ru_maxrss`` of that child alone)."""
    probe = (
        "import resource, subprocess, sys, json, time\n"
        "t = time.perf_counter()\n"
        "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
        "dt = time.perf_counter() - t\n"
        "said = (p.stdout.strip().splitlines() or [''])[-1] if p.returncode == 0 else "
        "(p.stderr.strip().splitlines() or [''])[-1]\n"
        "print(json.dumps({'s': dt, 'kb': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, "
        "'rc': p.returncode, 'said': said[:300]}))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe, *cmd], capture_output=True, text=True, check=True)
    r = json.loads(out.stdout)
    return Stage(name, float(r["s"]), r["kb"] / 1024.0, int(r["rc"]), str(r["said"]))


EXPORT = (
    "--observe",
    "/imu:angular_velocity.z,/imu:linear_acceleration.x,/odom:twist.twist.linear.x",
    "--act",
    "/cmd_vel:twist.linear.x,/cmd_vel:twist.angular.z",
    "--rate",
    "20",
    "--split-by",
    "episode",
    "--episode-s",
    "60",
    "--json",
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 minutes of log instead of an hour (under a minute)")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument("--keep", type=Path, help="make the log and the campaign here (kept) instead of a temporary folder")
    ap.add_argument(
        "--no-bag", action="store_true", help="leave out the ROS 1 bag of the same log (its making takes a minute)"
    )
    args = ap.parse_args()
    seconds = 180.0 if args.quick else 3600.0
    work = args.keep or Path(tempfile.mkdtemp(prefix="bigfile-"))
    work.mkdir(parents=True, exist_ok=True)
    wb = [sys.executable, "-m", "workbench"]
    try:
        start = time.perf_counter()
        log = big_log(work / "big.mcap", seconds, work)
        made_s = time.perf_counter() - start
        camp = work / "camp"
        shutil.rmtree(camp, ignore_errors=True)
        once = stage("reading every topic once", [sys.executable, "-c", READ_ONCE, str(log)])
        stages = [
            stage("doctor", [*wb, "doctor", str(log), "--json"]),
            stage("ingest (MCAP)", [*wb, "ingest", str(log), "--campaign", str(camp), "--json"]),
        ]
        runs = sorted((camp / "runs").glob("*.mcap"))
        run = str(runs[0]) if runs else str(log)
        stages += [
            stage("analyze stability", [*wb, "analyze", "stability", run, "--json"]),
            stage("analyze peaks", [*wb, "analyze", "peaks", run, "--json"]),
            stage("view --save", [*wb, "view", run, "--save", str(work / "big.rrd")]),
            stage("dataset export", [*wb, "dataset", "export", "--campaign", str(camp), "--name", "big", *EXPORT]),
        ]
        size_mb = log.stat().st_size / 1e6
        bag_rows: list[tuple[Stage, Stage | None]] = []
        bag_mb = None
        if not args.no_bag:
            log.unlink()  # room for the bag
            bag = big_bag(work / "big.bag", seconds, work)
            bag_once = stage("reading the bag once (rosbags' reader)", [sys.executable, "-c", READ_BAG_ONCE, str(bag)])
            bag_ingest = stage(
                "ingest (ROS 1 bag)", [*wb, "ingest", str(bag), "--campaign", str(work / "camp-bag"), "--json"]
            )
            bag_rows = [(bag_once, None), (bag_ingest, bag_once)]
            bag_mb = round(bag.stat().st_size / 1e6, 1)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    # each stage with the read it is timed against (the MCAP's; the bag's for the bag's ingest)
    timed = [(once, None), *((x, once) for x in stages), *bag_rows]
    rows = []
    for s, ref in timed:
        if s.rc != 0:
            continue
        rows.append(
            {
                "metric": f"{s.name}: peak RSS",
                "unit": "MB",
                "ours": round(s.peak_mb, 1),
                "peer": BOUND_MB,
                "peer_name": "the bound of issue 35 (1 GB)",
                "ratio": round(s.peak_mb / BOUND_MB, 2),
            }
        )
        if ref is not None and ref.rc == 0:
            rows.append(
                {
                    "metric": f"{s.name}: time",
                    "unit": "s",
                    "ours": round(s.seconds, 2),
                    "peer": round(ref.seconds, 2),
                    "peer_name": f"{ref.name} (goal: ratio <= 2)",
                    "ratio": round(s.seconds / ref.seconds, 2),
                }
            )
    failed = [{"stage": s.name, "rc": s.rc, "said": s.said} for s, _ in timed if s.rc != 0]
    if args.json:
        out = {"rows": rows, "log_mb": round(size_mb, 1), "log_s": seconds, "bag_mb": bag_mb, "not_run": failed}
        print(json.dumps(out, indent=2))
        return 0
    print(
        f"log: {seconds / 60:.0f} min, {size_mb:.0f} MB on disk (made in {made_s:.0f} s); the bag {bag_mb or 0:.0f} MB"
    )
    print(f"{'stage':34} {'peak RSS MB':>12} {'time s':>8} {'x its read':>12}")
    for s, ref in timed:
        if s.rc == 0:
            x = f"{s.seconds / ref.seconds:>12.2f}" if ref is not None and ref.rc == 0 else f"{'':>12}"
            print(f"{s.name:34} {s.peak_mb:>12.0f} {s.seconds:>8.1f} {x}")
        else:
            print(f"{s.name:34} {'-':>12} {'-':>8} {'-':>12}  exit {s.rc}: {s.said}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
