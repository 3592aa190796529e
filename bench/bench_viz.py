"""Benchmark: building the rerun recording of a 10-minute, 200 Hz run, against per-sample rr.log.

Targets (issue 7): logging through columns (``send_columns``) at least 20x faster than one
``rr.log`` call per sample of the same data, in the same run; and the recording of a 10-minute,
200 Hz run built in at most 5 s end to end (MCAP decode with a cold cache, analysis, logging,
saving the .rrd). The run is synthetic but written by the contract's own writer: /imu and /odom
at 200 Hz, five sonar groups at 20 Hz, track speeds at 50 Hz, expert decisions at 20 Hz.
The peer logs exactly the entities and samples ours does (from the same loaded data, so its
time excludes the MCAP decode that ours includes), each sample with its own ``rr.log``.

    python bench/bench_viz.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402

from bench._table import print_rows  # noqa: E402
from ingest.simrun import SimRecord, write_sim_run  # noqa: E402
from workbench.core.config import Config  # noqa: E402
from workbench.viz.data import load  # noqa: E402
from workbench.viz.recording import build_run, save  # noqa: E402

EPOCH = 1_700_000_000 * 1_000_000_000


def synthetic_run(minutes: float, path: Path, cfg: Config) -> Path:
    """A driving run of ``minutes`` with every contract topic, written to ``path``."""
    rng = np.random.default_rng(7)

    def times(hz: float) -> np.ndarray:
        return EPOCH + (np.arange(int(minutes * 60 * hz)) * (1e9 / hz)).astype(np.int64)

    ti, to = times(200), times(200)
    s = (ti - EPOCH) / 1e9
    yaw = 0.3 * np.sin(s / 20)
    half = yaw / 2
    quat = np.stack([0 * s, 0 * s, np.sin(half), np.cos(half)], axis=1)
    so = (to - EPOCH) / 1e9
    pos = np.stack([0.9 * so, 3 * np.sin(so / 30), 0 * so], axis=1)
    tw = times(50)
    tc = times(20)
    n = ti.size
    return write_sim_run(
        SimRecord(
            run_id="synthetic-10min",
            scenario={"name": "synthetic", "condition": 0, "slope_kind": "flat", "slope_deg": 0.0, "obstacles": []},
            outcome="success",
            metrics={},
            imu_t=ti,
            imu_quat=quat,
            imu_gyro=rng.normal(0, 0.02, (n, 3)),
            imu_accel=rng.normal(0, 0.2, (n, 3)) + np.array([0.0, 0.0, 9.81]),
            sonar_t=[tc] * 5,
            sonar_range=[np.where(rng.random(tc.size) < 0.5, np.inf, rng.uniform(0.3, 5, tc.size)) for _ in range(5)],
            wheel_t=tw,
            wheel_speed=np.full((tw.size, 2), 5.5),
            cmd_t=tc,
            cmd_speed=np.full((tc.size, 2), 5.5),
            odom_t=to,
            odom_pos=pos,
            odom_quat=quat,
            odom_lin=np.zeros((to.size, 3)),
            odom_ang=np.zeros((to.size, 3)),
            decision_t=tc,
            decision_condition=np.zeros(tc.size, dtype=np.uint8),
            decision_mask=np.zeros(tc.size, dtype=np.uint8),
            decision_theta=np.zeros(tc.size),
            decision_target=np.zeros(tc.size),
            decision_scale=np.ones(tc.size),
            decision_phase=["cruise"] * tc.size,
            decision_ranges=np.full((tc.size, 5), np.inf),
            stab_t=ti,
            stab_dse=np.zeros(n),
            stab_terms=np.zeros((n, 6)),
            stab_slope=np.zeros(n),
            stab_factor=np.ones(n),
            stab_exceeded=np.zeros(n, dtype=bool),
            stab_over=np.zeros((n, 7), dtype=bool),
            sonar_fov=[math.radians(8.0)] * 5,
            sonar_limits=[(0.2, 5.0)] * 5,
        ),
        path,
        cfg,
    )


def ours(path: Path, out: Path, cfg: Config) -> float:
    shutil.rmtree(path.parent / ".cache", ignore_errors=True)  # decode the MCAP every time
    t0 = time.perf_counter()
    rec, bp, _, _ = build_run(path, cfg)
    save(rec, bp, out)
    return time.perf_counter() - t0


def ours_logging(path: Path, out: Path, cfg: Config) -> float:
    """Only the logging (data already decoded and cached), for the like-for-like ratio."""
    build_run(path, cfg)  # warm the cache
    t0 = time.perf_counter()
    rec, bp, _, _ = build_run(path, cfg)
    save(rec, bp, out)
    return time.perf_counter() - t0


def peer(path: Path, out: Path, cfg: Config) -> tuple[float, int]:
    """The same entities and samples, one ``rr.log`` per sample (data loaded beforehand)."""
    d = load(path, cfg)
    lab = d.run_id
    series: list[tuple[str, np.ndarray, np.ndarray]] = []
    imu = d.imu
    assert imu is not None and d.dse is not None and d.odom is not None
    t = imu["log_time"].to_numpy()
    for a in ("roll", "pitch", "yaw"):
        series.append((f"/plots/attitude/{a}/{lab}", t, np.degrees(imu[a].to_numpy())))
    for a in "xyz":
        series.append((f"/plots/rates/{a}/{lab}", t, imu[f"angular_velocity.{a}"].to_numpy()))
        series.append((f"/plots/acceleration/{a}/{lab}", t, imu[f"linear_acceleration.{a}"].to_numpy()))
        series.append((f"/plots/angular_acceleration/{a}/{lab}", t, imu[f"alpha_{a}"].to_numpy()))
    series.append((f"/plots/dse/index/{lab}", d.dse["log_time"].to_numpy(), d.dse["dse"].to_numpy()))
    for kind, fr in (("cmd", d.tracks_cmd), ("measured", d.tracks_state)):
        assert fr is not None
        for side in ("left", "right"):
            series.append((f"/plots/tracks/{kind}_{side}/{lab}", fr["log_time"].to_numpy(), fr[side].to_numpy()))
    rec = rr.RecordingStream("bench-peer")
    rec.save(str(out))
    t0 = time.perf_counter()
    calls = 0
    for ent, ts, vs in series:
        for ti, v in zip(ts.tolist(), vs.tolist(), strict=True):
            rec.set_time("run_time", duration=np.timedelta64(ti - d.t0, "ns"))
            rec.set_time("source_time", timestamp=np.datetime64(ti, "ns"))
            rec.log(ent, rr.Scalars(v))
            calls += 1
    od = d.odom
    pos = od.select("x", "y", "z").to_numpy()
    quat = od.select("qx", "qy", "qz", "qw").to_numpy()
    for ti, p, q in zip(od["log_time"].to_list(), pos, quat, strict=True):
        rec.set_time("run_time", duration=np.timedelta64(ti - d.t0, "ns"))
        rec.set_time("source_time", timestamp=np.datetime64(ti, "ns"))
        rec.log(f"/world/{lab}/vehicle", rr.Transform3D(translation=p, quaternion=rr.Quaternion(xyzw=q)))
        rec.log(f"/world/{lab}/trajectory", rr.Points3D([p]))
        calls += 2
    for g, fr in d.sonar.items():
        for ti, r in zip(fr["log_time"].to_list(), fr["range"].to_list(), strict=True):
            reach = r if math.isfinite(r) else 5.0
            rec.set_time("run_time", duration=np.timedelta64(ti - d.t0, "ns"))
            rec.set_time("source_time", timestamp=np.datetime64(ti, "ns"))
            rec.log(f"/world/{lab}/vehicle/sonar/{g}", rr.LineStrips3D([[[0.6, 0, 0.4], [0.6 + reach, 0, 0.4]]] * 3))
            rec.log(
                f"/world/{lab}/vehicle/sonar/{g}/hit", rr.Points3D([[0.6 + reach, 0, 0.4]] if math.isfinite(r) else [])
            )
            calls += 2
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - t0, calls


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a 1-minute run instead of 10 minutes")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg = Config()
    minutes = 1.0 if args.quick else 10.0
    with tempfile.TemporaryDirectory() as d:
        run = synthetic_run(minutes, Path(d) / "run.mcap", cfg)
        built = [ours(run, Path(d) / "ours.rrd", cfg) for _ in range(args.repeat)]
        logged = [ours_logging(run, Path(d) / "ours2.rrd", cfg) for _ in range(args.repeat)]
        peer_s, calls = peer(run, Path(d) / "peer.rrd", cfg)  # once: minutes of rr.log calls
    label = f"{minutes:g}-minute 200 Hz run"
    lo = statistics.median(logged)
    out = [
        {
            "metric": f"recording of a {label} (decoded data to .rrd): send_columns vs per-sample rr.log",
            "unit": "s",
            "ours": round(lo, 3),
            "peer": round(peer_s, 3),
            "peer_name": f"rr.log per sample ({calls} calls)",
            "ratio": round(peer_s / lo, 1),
        },
        {
            "metric": f"recording of a {label}, end to end (MCAP decode, analysis, .rrd)",
            "unit": "s",
            "ours": round(statistics.median(built), 3),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        },
    ]
    if args.json:
        print(json.dumps({"rows": out}, indent=2))
        return 0
    print(f"medians of {args.repeat} (ours); the peer ran once; rerun-sdk {rr.__version__}")
    print_rows(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
