"""A test day without a manifest, end to end: build a small one, let the workbench plan it, ingest it.

The day: a simulated robot's recording split into pieces (``robot_0.mcap``, ``robot_1.mcap``, ...)
and a logger's CSV of the robot's IMU on a clock 42.5 s behind, with a mapping beside it; plus a
CSV of a vehicle standing still. Then, as a field engineer would:

    workbench ingest DAY --dry-run            # the plan, each file with its reason; DAY/runs.toml
    workbench ingest DAY --runs DAY/runs.toml --campaign CAMP

    python examples/test_day.py [DAY] [--campaign CAMP]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ingest.simrun import write_sim_run  # noqa: E402
from sims.campaign import run  # noqa: E402
from sims.scenario import preset_scenario  # noqa: E402
from workbench.core import mcaptools as mt  # noqa: E402
from workbench.core.config import Config  # noqa: E402
from workbench.core.logfile import LogReader  # noqa: E402

LOGGER_BEHIND_S = 42.5
MAPPING = """format = "csv"
[time]
column = "time_s"
unit = "s"
[[topic]]
name = "/imu"
[topic.fields]
"angular_velocity.z" = { column = "gz", unit = "rad/s" }
"""


def build(day: Path) -> None:
    day.mkdir(parents=True, exist_ok=True)
    cfg = Config()
    parts, shifts, at = [], [], 0
    for k, preset in enumerate(("field-1", "field-3", "field-2")):  # three runs back to back
        rec = run(preset_scenario(preset, 0, cfg, seed=k), cfg, "physics")
        one = day / f".run-{k}.mcap"
        write_sim_run(rec, one, cfg)
        info = mt.info(one)
        parts.append(one)
        shifts.append(at)
        at += info.end_ns - info.start_ns + 1_000_000_000
    whole = day / ".robot.mcap"
    mt.merge(parts, whole, shifts_ns=shifts)
    for i, piece in enumerate(mt.split(whole, day / ".pieces", every_s=30.0).outputs):
        Path(piece).rename(day / f"robot_{i}.mcap")
    with LogReader(whole) as r:
        imu = r.read_columns("/imu")
    t = imu["log_time"][::2] / 1e9 - LOGGER_BEHIND_S
    gz = imu["angular_velocity.z"][::2]
    (day / "logger.csv").write_text("time_s,gz\n" + "".join(f"{a:.6f},{b:.6f}\n" for a, b in zip(t, gz, strict=True)))
    (day / "logger.toml").write_text(MAPPING)
    still = np.random.default_rng(0).normal(0, 0.002, (3000, 2))
    (day / "parked.csv").write_text(
        "time_s,left_rad_s,right_rad_s\n"
        + "".join(f"{1_700_000_000 + i * 0.02:.3f},{a:.4f},{b:.4f}\n" for i, (a, b) in enumerate(still))
    )
    for p in [*parts, whole]:
        p.unlink()
    (day / ".pieces").rmdir()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("day", nargs="?", help="where to build the day (default: a temporary folder)")
    ap.add_argument("--campaign", help="where to ingest it (default: DAY/../campaign)")
    args = ap.parse_args()
    base = Path(args.day) if args.day else Path(tempfile.mkdtemp()) / "day"
    build(base)
    wb = [sys.executable, "-m", "workbench"]
    subprocess.run([*wb, "ingest", str(base), "--dry-run"], check=True)
    camp = args.campaign or str(base.parent / "campaign")
    subprocess.run([*wb, "ingest", str(base), "--runs", str(base / "runs.toml"), "--campaign", camp], check=True)
    print(f"\nthe day: {base}; the campaign: {camp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
