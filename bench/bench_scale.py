"""Benchmark: what scale-out costs on a local Ray cluster (issue 18).

Targets, in the issue's order:
1. Ray's per-task overhead: the wall time of a task that does nothing, submitted in a batch to a
   fresh local Ray with 2 CPUs (peer: the same tasks on the local spawn process pool, 2 workers).
2. Bytes shipped per run: the MCAP bytes one physics run of paper-500 sends back to the driver
   through the object store (plus the one-off size of the project shipped by ``runtime_env``,
   printed, not a row). No peer.
3. Sweep throughput with 1 worker process: physics runs of paper-500 per second through Ray
   (peer: the local executor with 1 worker).
4. The same with 2 worker processes.

Ray's start-up (seconds, once per driver) is printed apart: it is not a per-task cost. The numbers
feed the projections in docs/scale.md.

    python bench/bench_scale.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._table import print_rows  # noqa: E402
from sims.sweep import sweep  # noqa: E402
from workbench.core.config import Config  # noqa: E402
from workbench.core.executor import EXCLUDES, LocalExecutor, RayExecutor  # noqa: E402


def nothing(task: int) -> dict[str, Any]:
    """A task that does no work: what is left of its wall time is the executor's."""
    return {"_index": task}


def per_task(executor: Any, n: int) -> float:
    """Seconds per no-op task in a batch of ``n`` (after one warm-up batch)."""
    list(executor.map_unordered(nothing, list(range(4))))
    t0 = time.perf_counter()
    out = list(executor.map_unordered(nothing, list(range(n))))
    assert len(out) == n
    return (time.perf_counter() - t0) / n


def code_bytes() -> int:
    """About what ``runtime_env`` ships: the project zipped, without the excluded paths and, as Ray
    does, without what ``.gitignore`` ignores (the files git lists)."""
    import fnmatch  # noqa: PLC0415
    import subprocess  # noqa: PLC0415

    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    files = [ROOT / f for f in listed.stdout.splitlines()] if listed.returncode == 0 else list(ROOT.rglob("*"))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for p in files:
            rel = p.relative_to(ROOT).as_posix()
            parts = rel.split("/")
            if any(fnmatch.fnmatch(part, pat) for pat in EXCLUDES for part in parts) or any(
                fnmatch.fnmatch(rel, pat) for pat in EXCLUDES
            ):
                continue
            if p.is_file():
                z.write(p, rel)
    return buf.tell()


def throughput(kind: str, workers: int, runs: int, repeat: int) -> tuple[float, float]:
    """(runs per second, mean MCAP bytes per run): median over ``repeat`` fresh campaigns."""
    rates, sizes = [], []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            rows = sweep(
                "paper-500",
                Path(d) / "camp",
                Config(),
                backend="physics",
                workers=workers,
                limit=runs,
                executor=kind,
                progress=False,
            ).rows
            rates.append(runs / (time.perf_counter() - t0))
            assert all(r["outcome"] != "failed" for r in rows)
            sizes.append(statistics.mean(Path(r["path"]).stat().st_size for r in rows))
    return statistics.median(rates), statistics.mean(sizes)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer tasks and runs")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    args = ap.parse_args()
    import ray  # noqa: PLC0415 - the optional extra

    n_noop = 200 if args.quick else 1000
    runs = 6 if args.quick else 20
    repeat = 1 if args.quick else 3

    local_rates = {w: throughput("local", w, runs, repeat)[0] for w in (1, 2)}
    ray_rates: dict[int, float] = {}
    run_bytes = 0.0
    startup = {}
    overhead_ray = 0.0
    for w in (1, 2):
        t0 = time.perf_counter()
        ex = RayExecutor(w)
        startup[w] = time.perf_counter() - t0
        if w == 2:
            overhead_ray = statistics.median(per_task(ex, n_noop) for _ in range(repeat))
        ray_rates[w], run_bytes = throughput("ray", w, runs, repeat)
        ray.shutdown()
    with LocalExecutor(2) as pool:  # its workers are up after the warm-up batch, as Ray's are
        overhead_local = statistics.median(per_task(pool, n_noop) for _ in range(repeat))

    rows = [
        {
            "metric": "Ray per-task overhead (no-op task, batch, local Ray 2 CPUs)",
            "unit": "ms/task",
            "ours": round(overhead_ray * 1e3, 3),
            "peer": round(overhead_local * 1e3, 3),
            "peer_name": "local spawn process pool, 2 workers (same batch)",
            "ratio": round(overhead_local / overhead_ray, 2),
        },
        {
            "metric": "bytes shipped back per physics run (MCAP through the object store)",
            "unit": "KB/run",
            "ours": round(run_bytes / 1e3, 1),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        },
    ]
    for w in (1, 2):
        rows.append(
            {
                "metric": f"sweep throughput, paper-500 physics, {w} worker process{'es' if w > 1 else ''} (Ray)",
                "unit": "runs/s",
                "ours": round(ray_rates[w], 3),
                "peer": round(local_rates[w], 3),
                "peer_name": f"local executor, {w} worker{'s' if w > 1 else ''}",
                "ratio": round(ray_rates[w] / local_rates[w], 2),
            }
        )
    if args.json:
        print(json.dumps({"rows": rows}, indent=2))
        return 0
    print(
        f"{runs} runs per sweep, medians of {repeat}; Ray start-up {startup[1]:.1f} s (1 CPU), "
        f"{startup[2]:.1f} s (2 CPUs); project shipped by runtime_env ≈ {code_bytes() / 1e3:.0f} KB zipped, once per job"
    )
    print_rows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
