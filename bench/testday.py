"""Synthetic test days: does `workbench ingest FOLDER` (no manifest) find the runs and their clocks?

Each day is a folder made from the simulator's runs and the real logs of ../shared/field_logs/
(where present): a robot's recording cut into 2-5 pieces (split naming, ``<name>_<k>.mcap``),
its IMU as a second recorder (a logger's CSV) saw it, on another clock (a known offset of 0.05 s
to 10 min, either sign, and a drift of up to +-100 ppm: the same motion, so the true offset is
known exactly; signals with a physical lag between them, wheel speeds against a gyro, would add
that lag), a CSV of a vehicle standing
still, and unrelated logs (a PX4 ULog, an ArduPilot DataFlash log). ``ingest.testday.plan`` must
put every file in the right run, find each offset within 5 ms or half the slower stream's sample
period and each drift within 10 ppm, and refuse to align the vehicle at rest, with the reason.

    python bench/testday.py [--days N] [--quick] [--json] [--seed S]
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import statistics
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ingest.simrun import write_sim_run  # noqa: E402
from ingest.testday import plan  # noqa: E402
from sims.campaign import run  # noqa: E402
from sims.scenario import preset_scenario  # noqa: E402
from workbench.core import mcaptools as mt  # noqa: E402
from workbench.core.config import Config  # noqa: E402
from workbench.core.logfile import LogReader  # noqa: E402

FIELD = ROOT.parent / "shared" / "field_logs"
TB3 = FIELD / "ros2_turtlebot3_burger_cmdvel"
LONG_S = 180.0
UNRELATED = ("ulog_px4_auav_x21__pyulog_sample.ulg", "dataflash_arducopter_joeydouglas_2014-10-18_21-12-23.bin")


@dataclass(frozen=True)
class Truth:
    name: str  # file name in the day folder (the first piece for a split recording)
    run: str  # which run it belongs to (the robot's name), or "" for one of its own
    offset_s: float | None = None  # the logger clock -> the robot's: t_robot = t_csv + offset + drift...
    drift_ppm: float | None = None
    period_s: float | None = None  # the slower stream's sample period
    span_s: float | None = None  # how long the logger recorded
    at_rest: bool = False


IMU_MAPPING = """description = "a logger's own record of the vehicle's IMU (synthetic test day)"
format = "csv"
[time]
column = "time_s"
unit = "s"
[[topic]]
name = "/imu"
[topic.fields]
"angular_velocity.x" = { column = "gx", unit = "rad/s" }
"angular_velocity.y" = { column = "gy", unit = "rad/s" }
"angular_velocity.z" = { column = "gz", unit = "rad/s" }
"linear_acceleration.x" = { column = "ax", unit = "m/s^2" }
"linear_acceleration.y" = { column = "ay", unit = "m/s^2" }
"linear_acceleration.z" = { column = "az", unit = "m/s^2" }
"""


def _reclock(t_ns: np.ndarray, offset_s: float, drift_ppm: float) -> np.ndarray:
    """Times on the logger's clock: t_log = t - offset - drift * (t - t0), in seconds."""
    t = t_ns.astype(np.float64) / 1e9
    return t - offset_s - drift_ppm * 1e-6 * (t - t[0])


def _csv(path: Path, t_ns: np.ndarray, vel: np.ndarray, offset_s: float, drift_ppm: float) -> None:
    """A logger CSV of wheel speeds on its own clock."""
    rows = ["time_s,left_rad_s,right_rad_s"] + [
        f"{a:.6f},{b:.5f},{c:.5f}"
        for a, b, c in zip(_reclock(t_ns, offset_s, drift_ppm), vel[:, 0], vel[:, 1], strict=True)
    ]
    path.write_text("\n".join(rows) + "\n")


def _imu_csv(
    path: Path, imu: dict[str, np.ndarray], offset_s: float, drift_ppm: float, every: int, rng: np.random.Generator
) -> tuple[float, float]:
    """A logger that records the vehicle's IMU (every ``every``-th sample, its own noise added) on
    its own clock, with its mapping beside it; returns its sample period and span (s)."""
    t = imu["log_time"][::every]
    cols = [imu[f"angular_velocity.{a}"][::every] + rng.normal(0, 0.002, t.size) for a in "xyz"]
    cols += [imu[f"linear_acceleration.{a}"][::every] + rng.normal(0, 0.02, t.size) for a in "xyz"]
    rows = ["time_s,gx,gy,gz,ax,ay,az"] + [
        f"{tt:.6f}," + ",".join(f"{c[i]:.6f}" for c in cols) for i, tt in enumerate(_reclock(t, offset_s, drift_ppm))
    ]
    path.write_text("\n".join(rows) + "\n")
    path.with_suffix(".toml").write_text(IMU_MAPPING)
    return float(np.median(np.diff(t))) / 1e9, float(t[-1] - t[0]) / 1e9


def _offset_drift(rng: np.random.Generator) -> tuple[float, float]:
    """An offset of 0.05 s to 10 min (log-uniform, either sign) and a drift within +-100 ppm."""
    return float(rng.choice([-1, 1]) * np.exp(rng.uniform(np.log(0.05), np.log(600.0)))), float(rng.uniform(-100, 100))


def _pieces(src: Path, day: Path, stem: str, drop: str, k: int) -> list[str]:
    """``src`` without topic ``drop``, cut into k pieces named <stem>_<i>.mcap in ``day``."""
    keep = tuple(t.topic for t in mt.info(src).topics if t.topic != drop)  # drop "": keep every topic
    whole = day / f".{stem}-whole.mcap"
    mt.filter_file(src, whole, mt.Selection(topics=keep))
    info = mt.info(whole)
    span = (info.end_ns - info.start_ns) / 1e9
    rep = mt.split(whole, day, every_s=span / k + 1e-3)
    whole.unlink()
    names = []
    for i, p in enumerate(rep.outputs):
        dest = day / f"{stem}_{i}.mcap"
        Path(p).rename(dest)
        names.append(dest.name)
    return names


def _sim_robot(day: Path, name: str, seed: int, rng: np.random.Generator, cfg: Config, runs: int) -> list[Truth]:
    """A robot's day: ``runs`` simulated field runs back to back (each one second after the last),
    as one recording."""
    parts, shifts, at = [], [], 0
    for k in range(runs):
        sc = preset_scenario(["field-1", "field-2", "field-3"][(seed + k) % 3], 0, cfg, seed=1000 * seed + k)
        rec = run(sc, cfg, "physics")
        one = day / f".{name}-{k}.mcap"
        write_sim_run(rec, one, cfg)
        info = mt.info(one)
        parts.append(one)
        shifts.append(at)
        at += info.end_ns - info.start_ns + 1_000_000_000
    src = day / f".{name}.mcap"
    mt.merge(parts, src, shifts_ns=shifts)
    for one in parts:
        one.unlink()
    with LogReader(src) as r:
        imu = r.read_columns("/imu")
    pieces = _pieces(src, day, name, "", int(rng.integers(2, 6)))
    off, drift = _offset_drift(rng)
    period, span = _imu_csv(day / f"{name}-logger.csv", imu, off, drift, 2, rng)  # the logger at 50 Hz
    src.unlink()
    return [*[Truth(p, name) for p in pieces], Truth(f"{name}-logger.csv", name, off, drift, period, span)]


def _turtlebot(day: Path, rng: np.random.Generator) -> list[Truth]:
    bag = next(TB3.glob("*.mcap"))
    with LogReader(bag) as r:
        imu = r.read_columns("/imu")
    pieces = _pieces(bag, day, "turtlebot", "", int(rng.integers(2, 6)))
    off, drift = _offset_drift(rng)
    # the robot's own IMU (20 Hz) as a logger recorded it: the real motion, the real irregular times
    period, span = _imu_csv(day / "turtlebot-logger.csv", imu, off, drift, 1, rng)
    return [
        *[Truth(p, "turtlebot") for p in pieces],
        Truth("turtlebot-logger.csv", "turtlebot", off, drift, period, span),
    ]


def _at_rest(day: Path, rng: np.random.Generator) -> Truth:
    t = (1_700_000_000 + np.arange(0, 60, 0.02)) * 1e9
    vel = rng.normal(0.0, 0.003, (t.size, 2))
    _csv(day / "parked-tracks.csv", t.astype(np.int64), vel, 0.0, 0.0)
    return Truth("parked-tracks.csv", "", at_rest=True)


def make_day(day: Path, seed: int, cfg: Config, runs: int = 8) -> list[Truth]:
    rng = np.random.default_rng([seed, 30])
    day.mkdir(parents=True)
    truths = _sim_robot(day, "robot-a", 2 * seed, rng, cfg, runs)
    if seed % 2:  # a second robot of the same kind, on the same clock as the first
        truths += _sim_robot(day, "robot-b", 2 * seed + 1, rng, cfg, runs)
    if TB3.is_dir():
        truths += _turtlebot(day, rng)
    truths.append(_at_rest(day, rng))
    for name in UNRELATED:
        if (FIELD / name).is_file():
            shutil.copy(FIELD / name, day / name)
            truths.append(Truth(name, ""))
    return truths


def score(day: Path, truths: list[Truth]) -> dict[str, Any]:
    p = plan(day)
    where: dict[str, tuple[str, Any]] = {}
    for r in p.runs:
        for f in r.files:
            for path in f.recording.files:
                where[path.name] = (r.run_id, f)
    lead = {t.run: where[t.name][0] for t in truths if t.run and t.offset_s is None and t.name in where}
    wrong, offsets, drifts, refused_rest = [], [], [], None
    for a, b in itertools.combinations(sorted(lead), 2):  # two vehicles are two runs
        if lead[a] == lead[b]:
            wrong.append(f"{a} and {b}: both in {lead[a]}")
    for t in truths:
        got = where.get(t.name)
        if got is None:
            wrong.append(f"{t.name}: in no run")
            continue
        rid, f = got
        if t.run:
            if rid != lead.get(t.run):
                wrong.append(f"{t.name}: in {rid}, not with {t.run}")
        elif sum(len(x.recording.files) for x in next(r for r in p.runs if r.run_id == rid).files) > 1:
            wrong.append(f"{t.name}: grouped into {rid}, but belongs to no run")
        if t.offset_s is not None and rid == lead.get(t.run):
            # the time error over the logger's whole span: at its start, and at its end with the drift
            d_off = f.offset_ns / 1e9 - t.offset_s
            d_drift = (f.drift_ppm - (t.drift_ppm or 0.0)) * 1e-6
            err_ms = abs(d_off) * 1e3
            worst_ms = max(err_ms, abs(d_off + d_drift * (t.span_s or 0.0)) * 1e3)
            tol_ms = max(5.0, 0.5 * (t.period_s or 0) * 1e3)
            offsets.append(
                {
                    "file": t.name,
                    "error_ms": err_ms,
                    "worst_ms": worst_ms,
                    "tolerance_ms": tol_ms,
                    "true_s": t.offset_s,
                    "span_s": t.span_s,
                }
            )
            drifts.append({"file": t.name, "error_ppm": abs(d_drift) * 1e6, "span_s": t.span_s})
        if t.at_rest:
            refused_rest = "at rest" in f.reason or "no motion" in f.reason
    rest_reasons = [a["reason"] for a in p.tried if "parked" in a["other"] and not a["ok"]]
    return {
        "files": len(truths),
        "runs": len(p.runs),
        "wrong": wrong,
        "offsets": offsets,
        "drifts": drifts,
        "at_rest_refused": bool(refused_rest) or any("no motion" in r for r in rest_reasons),
        "at_rest_reason": rest_reasons[0] if rest_reasons else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--days", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="3 days")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    days = 3 if args.quick else args.days
    cfg = Config()
    results = []
    with tempfile.TemporaryDirectory() as d:
        for k in range(days):
            day = Path(d) / f"day-{k}"
            truths = make_day(day, args.seed + k, cfg)
            res = score(day, truths)
            results.append(res)
            if not args.json:
                worst = max((o["error_ms"] for o in res["offsets"]), default=0.0)
                print(
                    f"day {k}: {res['files']} files, {res['runs']} runs, {len(res['wrong'])} misplaced, "
                    f"worst offset error {worst:.2f} ms",
                    file=sys.stderr,
                )
                for w in res["wrong"]:
                    print(f"  {w}", file=sys.stderr)
    offs = [o for r in results for o in r["offsets"]]
    # the drift is judged where the logger ran 3 minutes or more (a 60 s log holds +-100 ppm as 6 ms)
    drifts = [x["error_ppm"] for r in results for x in r["drifts"] if (x["span_s"] or 0) >= LONG_S]
    short = [x["error_ppm"] for r in results for x in r["drifts"] if (x["span_s"] or 0) < LONG_S]
    errs = [o["error_ms"] for o in offs]
    summary = {
        "days": days,
        "files": sum(r["files"] for r in results),
        "misplaced": sum(len(r["wrong"]) for r in results),
        "wrong": [w for r in results for w in r["wrong"]],
        "offsets": len(offs),
        "offsets_within_tolerance": sum(o["error_ms"] <= o["tolerance_ms"] for o in offs),
        "spans_within_tolerance": sum(o["worst_ms"] <= o["tolerance_ms"] for o in offs),
        "worst_time_error_ms": max((o["worst_ms"] for o in offs), default=None),
        "offset_error_ms": {
            "median": statistics.median(errs) if errs else None,
            "p90": float(np.percentile(errs, 90)) if errs else None,
            "max": max(errs) if errs else None,
        },
        "drift_error_ppm": {
            "median": statistics.median(drifts) if drifts else None,
            "p90": float(np.percentile(drifts, 90)) if drifts else None,
            "max": max(drifts) if drifts else None,
        },
        "drifts_judged": len(drifts),
        "drifts_within_10ppm": sum(x <= 10 for x in drifts),
        "short_logs_drift_error_ppm_max": max(short) if short else None,
        "at_rest_refused": sum(r["at_rest_refused"] for r in results),
        "at_rest_reason": next((r["at_rest_reason"] for r in results if r["at_rest_reason"]), None),
        "real_logs": TB3.is_dir(),
    }
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    print(json.dumps(summary, indent=1))
    ok = (
        not summary["misplaced"]
        and summary["spans_within_tolerance"] == len(offs)
        and summary["drifts_within_10ppm"] == len(drifts)
        and summary["at_rest_refused"] == days
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
