"""Benchmark: real-time factor of the physics prototype on paper-500 and on hard-300, and the
wall time of the paper-500 sweep.

Targets (issues 3 and 15): a full closed-loop episode (expert controller, five sonar groups, IMU
with its attitude filter, encoders, the soil law with ruts and track arcs, logging to a record)
runs at >= 100x real time on one core on paper-500 scenes (smooth planes); hard-300 (rough ISO
8608 ground, two or three obstacles) is reported as what it costs; paper-500 on 2 workers is
reported as wall time. There is no peer to measure against in the same run: the paper's
RecurDyn/Simulink co-simulation is not available (peer columns are null).

    python bench/bench_sim.py [--quick] [--json]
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

from sims.campaign import run  # noqa: E402
from sims.scenario import encounter, preset_scenario  # noqa: E402
from sims.sweep import sweep  # noqa: E402
from workbench.core.config import Config  # noqa: E402

EPISODES = [
    (1, "flat", 0.0),
    (4, "uphill", 12.0),
    (8, "downhill", 10.0),
    (11, "cross", 8.0),
    (13, "flat", 0.0),
    (15, "uphill", 9.0),
]


def rtf_once(cfg: Config, episodes: list[tuple[int, str, float]]) -> float:
    sim = wall = 0.0
    for i, (cond, kind, slope) in enumerate(episodes):
        sc = encounter(cond, kind, slope, seed=i, config=cfg)
        t0 = time.perf_counter()
        rec = run(sc, cfg, "physics")
        wall += time.perf_counter() - t0
        sim += rec.metrics["time_s"]
    return sim / wall


def _timed(cfg: Config, episode: tuple[int, str, float]) -> float:
    t0 = time.perf_counter()
    run(encounter(*episode, seed=0, config=cfg), cfg, "physics")
    return time.perf_counter() - t0


def rtf_hard(cfg: Config, indices: list[int]) -> float:
    sim = wall = 0.0
    for i in indices:
        sc = preset_scenario("hard-300", i, cfg)
        t0 = time.perf_counter()
        rec = run(sc, cfg, "physics")
        wall += time.perf_counter() - t0
        sim += rec.metrics["time_s"]
    return sim / wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes and the first 60 sweep runs")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg = Config()
    episodes = EPISODES[:3] if args.quick else EPISODES
    # Once per process: the compiled kernels come from numba's cache (or are compiled) on their
    # first call. Timed apart, so that the repetitions measure the episodes alone.
    first = [_timed(cfg, episodes[0]) for _ in range(2)]
    rtfs = [rtf_once(cfg, episodes) for _ in range(args.repeat)]
    hard = [rtf_hard(cfg, [0, 1, 2] if args.quick else [0, 1, 2, 3, 4, 5]) for _ in range(args.repeat)]
    limit = 60 if args.quick else None
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        rows = sweep("paper-500", d, cfg, backend="physics", workers=2, limit=limit, progress=False).rows
        wall = time.perf_counter() - t0
    ok = sum(r["outcome"] == "success" for r in rows)
    sweep_name = f"paper-500{' (first 60 runs)' if limit else ''} wall time, 2 workers"
    out = [
        {
            "metric": "real-time factor, closed-loop physics episode (paper-500 scenes), 1 core",
            "unit": "x",
            "ours": round(statistics.median(rtfs), 1),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        },
        {
            "metric": "real-time factor, closed-loop physics episode (hard-300 scenes), 1 core",
            "unit": "x",
            "ours": round(statistics.median(hard), 1),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        },
        {"metric": sweep_name, "unit": "s", "ours": round(wall, 1), "peer": None, "peer_name": None, "ratio": None},
    ]
    if args.json:
        print(json.dumps({"rows": out, "sweep_success": f"{ok}/{len(rows)}", "first_episode_s": first}, indent=2))
        return 0
    print(f"episodes per repetition: {len(episodes)}; median of {args.repeat}; sweep success {ok}/{len(rows)}")
    print(
        f"one-time cost per process (importing the physics backend, loading its compiled kernels): the first episode took {first[0]:.2f} s, "
        f"the same episode again {first[1]:.2f} s"
    )
    print(f"{'metric':72} {'ours':>8}  unit")
    for r in out:
        print(f"{r['metric']:72} {r['ours']:>8}  {r['unit']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
