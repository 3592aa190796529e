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

Rows: each stage's peak RSS against the issue's bound of 1 GB (ratio = ours / bound: at most 1
is the goal) and its time against reading the file once (goal: at most 2).

    python bench/bench_bigfile.py [--quick] [--json] [--keep DIR]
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

from workbench.core.logfile import LogWriter  # noqa: E402
from workbench.core.mcaptools import merge  # noqa: E402

T0 = 1_700_000_000 * 10**9
PIECE_S = 600.0
BOUND_MB = 1024.0  # the bound on a stage's peak RSS
READ_ONCE = (
    "import sys\nfrom workbench.core.logfile import LogReader\n"
    "with LogReader(sys.argv[1]) as r:\n    for t in r.topics():\n        r.read_columns(t)\n"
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
        once = stage("read every topic once", [sys.executable, "-c", READ_ONCE, str(log)])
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
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    rows = []
    for s in [once, *stages]:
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
        if s is not once:
            rows.append(
                {
                    "metric": f"{s.name}: time",
                    "unit": "s",
                    "ours": round(s.seconds, 2),
                    "peer": round(once.seconds, 2),
                    "peer_name": "reading every topic once (goal: ratio <= 2)",
                    "ratio": round(s.seconds / once.seconds, 2),
                }
            )
    failed = [{"stage": s.name, "rc": s.rc, "said": s.said} for s in [once, *stages] if s.rc != 0]
    if args.json:
        print(json.dumps({"rows": rows, "log_mb": round(size_mb, 1), "log_s": seconds, "not_run": failed}, indent=2))
        return 0
    print(f"log: {seconds / 60:.0f} min, {size_mb:.0f} MB on disk (made in {made_s:.0f} s)")
    print(f"{'stage':34} {'peak RSS MB':>12} {'time s':>8} {'x read once':>12}")
    for s in [once, *stages]:
        if s.rc == 0:
            print(f"{s.name:34} {s.peak_mb:>12.0f} {s.seconds:>8.1f} {s.seconds / once.seconds:>12.2f}")
        else:
            print(f"{s.name:34} {'-':>12} {'-':>8} {'-':>12}  exit {s.rc}: {s.said}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
