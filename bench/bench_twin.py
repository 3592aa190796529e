"""Benchmark: the twin of a 60 s log, replayed and fitted (issue 14).

Targets, as times (no peer): one kinematic replay of a 60 s log (read the log, run the twin,
write its MCAP), and one fit of three parameters (lag, gain, effective width) on the same 60 s
(least squares on the first 60%, then nominal and fitted twins replayed and scored on the rest in
5 s windows): "seconds, not minutes". The log is made here: a TurtleBot3-sized robot driven by
60 s of stepped /cmd_vel through a drive with a 0.15 s lag and a gain of 0.9.

    python bench/bench_twin.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench._table import print_rows  # noqa: E402
from sims.replay import write_twin  # noqa: E402
from workbench.core.config import config_from_dict, vehicle_config  # noqa: E402
from workbench.core.logfile import LogWriter  # noqa: E402
from workbench.twin import fit  # noqa: E402

EPOCH = 1_800_000_000 * 10**9


def make_log(folder: Path, seconds: float = 60.0) -> Path:
    """A 60 s log of a robot answering stepped commands (written as a twin of a command log)."""
    rng = np.random.default_rng(14)
    t = EPOCH + np.arange(int(seconds * 10), dtype=np.int64) * 100_000_000  # /cmd_vel at 10 Hz
    steps = np.repeat(rng.uniform(0.03, 0.12, t.size // 30 + 1), 30)[: t.size]
    turns = np.repeat(rng.choice([-0.3, -0.1, 0.0, 0.1, 0.3], t.size // 40 + 1), 40)[: t.size]
    commands = folder / "commands.mcap"
    with LogWriter(commands) as w:
        w.write_columns(
            "/cmd_vel", t, {"header.frame_id": "base_link", "twist.linear.x": steps, "twist.angular.z": turns}
        )
        ti = EPOCH + np.arange(int(seconds * 20) + 1, dtype=np.int64) * 50_000_000
        w.write_columns("/imu", ti, {"orientation.w": 1.0, "linear_acceleration.z": 9.81})
        w.add_metadata("run", {"run_id": "bench-commands", "source": "field"})
    truth = config_from_dict({"drive": {"lag_s": 0.15, "gain": 0.9}}, vehicle_config("turtlebot3-burger"))
    log = folder / "log.mcap"
    write_twin(commands, truth, log)
    return log


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    args = ap.parse_args()
    repeat = 2 if args.quick else 5
    nominal = vehicle_config("turtlebot3-burger")
    replays, fits = [], []
    with tempfile.TemporaryDirectory() as d:
        log = make_log(Path(d))
        for i in range(repeat):
            t0 = time.perf_counter()
            write_twin(log, nominal, Path(d) / f"twin{i}.mcap")
            replays.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            res = fit([log], nominal, "kinematic", ["lag_s", "gain", "effective_track_width_m"])
            fits.append(time.perf_counter() - t0)
    p = res.params
    rows = [
        {
            "metric": "one kinematic replay of a 60 s log (read, run, write the twin's MCAP)",
            "unit": "s",
            "ours": round(statistics.median(replays), 3),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        },
        {
            "metric": "one fit of three parameters on 60 s of log (least squares, then both twins scored)",
            "unit": "s",
            "ours": round(statistics.median(fits), 3),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        },
    ]
    if args.json:
        print(json.dumps({"rows": rows}, indent=2))
        return 0
    print(
        f"medians of {repeat}; fitted lag {p['lag_s'].value:.3f} s (truth 0.15), gain {p['gain'].value:.3f} (truth 0.9)"
    )
    print_rows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
