"""Benchmark: alignment + DSE + Table VI peaks over IMU rows, polars pipeline vs pandas, with peak memory.

Target (issue 5): the polars pipeline at least 5x faster than an equivalent pandas one over
10 million IMU rows (200 Hz) with 1 million sonar rows aligned onto them. Each implementation
runs in its own process so that its peak resident memory is its own.

    python bench/bench_analysis.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

G = 9.80665
WEIGHTS = (0.2, 0.2, 0.1, 0.1, 0.2, 0.2)


def data(n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    t = np.arange(n, dtype=np.int64) * 5_000_000
    d: dict[str, np.ndarray] = {"t": t}
    for k in ("ax", "ay", "az", "wx", "wy", "wz"):
        d[k] = rng.normal(size=n)
    d["az"] += G
    m = n // 10
    d["ts"] = np.sort(rng.integers(0, int(t[-1]), m)).astype(np.int64)
    d["r"] = rng.uniform(0.2, 5.0, m)
    return d


def run_polars(d: dict[str, np.ndarray]) -> dict[str, float]:
    import polars as pl  # noqa: PLC0415

    imu = pl.DataFrame({k: d[k] for k in ("t", "ax", "ay", "az", "wx", "wy", "wz")})
    sonar = pl.DataFrame({"t": d["ts"], "r": d["r"]})
    dt = pl.col("t").diff().cast(pl.Float64) / 1e9
    ch = [
        (pl.col("ay") / G).alias("c0"),
        (pl.col("ax") / G).alias("c1"),
        (pl.col("az") / G).alias("c2"),
        (pl.col("wz").diff() / dt).alias("c3"),
        (pl.col("wx").diff() / dt).alias("c4"),
        (pl.col("wy").diff() / dt).alias("c5"),
    ]
    out = (
        imu.lazy()
        .join_asof(sonar.lazy(), on="t", strategy="backward")
        .with_columns(ch)
        .with_columns(dse=pl.sum_horizontal([pl.col(f"c{i}").abs() * w for i, w in enumerate(WEIGHTS)]))
        .select(
            [pl.col(f"c{i}").get(pl.col(f"c{i}").abs().arg_max()).alias(f"peak{i}") for i in range(6)]
            + [pl.col("dse").max(), pl.col("r").mean()]
        )
        .collect()
    )
    return {k: float(v) for k, v in out.row(0, named=True).items()}


def run_pandas(d: dict[str, np.ndarray]) -> dict[str, float]:
    import pandas as pd  # noqa: PLC0415

    imu = pd.DataFrame({k: d[k] for k in ("t", "ax", "ay", "az", "wx", "wy", "wz")})
    sonar = pd.DataFrame({"t": d["ts"], "r": d["r"]})
    df = pd.merge_asof(imu, sonar, on="t", direction="backward")
    dt = df["t"].diff() / 1e9
    c = pd.DataFrame(
        {
            "c0": df["ay"] / G,
            "c1": df["ax"] / G,
            "c2": df["az"] / G,
            "c3": df["wz"].diff() / dt,
            "c4": df["wx"].diff() / dt,
            "c5": df["wy"].diff() / dt,
        }
    )
    dse = (c.abs() * list(WEIGHTS)).sum(axis=1, skipna=False)
    out = {f"peak{i}": float(c[f"c{i}"].loc[c[f"c{i}"].abs().idxmax()]) for i in range(6)}
    out["dse"] = float(dse.max())
    out["r"] = float(df["r"].mean())
    return out


def child(impl: str, n: int) -> None:
    d = data(n)
    t0 = time.perf_counter()
    res = (run_polars if impl == "polars" else run_pandas)(d)
    wall = time.perf_counter() - t0
    print(
        json.dumps(
            {"seconds": wall, "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "result": res}
        )
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 million rows")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--child", choices=["polars", "pandas"], help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    n = args.n or (1_000_000 if args.quick else 10_000_000)
    if args.child:
        child(args.child, n)
        return 0
    runs: dict[str, list[dict]] = {"polars": [], "pandas": []}
    for _ in range(args.repeat):
        for impl in ("polars", "pandas"):
            res = subprocess.run(
                [sys.executable, __file__, "--child", impl, "--n", str(n)], capture_output=True, text=True, check=True
            )
            runs[impl].append(json.loads(res.stdout))
    a, b = runs["polars"][0]["result"], runs["pandas"][0]["result"]
    assert all(abs(a[k] - b[k]) <= 1e-9 * max(1.0, abs(b[k])) for k in a), (a, b)  # the same answer
    tp = statistics.median(r["seconds"] for r in runs["polars"])
    tq = statistics.median(r["seconds"] for r in runs["pandas"])
    mp = statistics.median(r["maxrss_mb"] for r in runs["polars"])
    mq = statistics.median(r["maxrss_mb"] for r in runs["pandas"])
    rows = [
        {
            "metric": f"alignment + DSE + peaks, {n:,} IMU rows",
            "unit": "s",
            "ours": round(tp, 3),
            "peer": round(tq, 3),
            "peer_name": "pandas (same pipeline)",
            "ratio": round(tq / tp, 2),
        },
        {
            "metric": "peak memory of that process",
            "unit": "MB",
            "ours": round(mp),
            "peer": round(mq),
            "peer_name": "pandas (same pipeline)",
            "ratio": round(mq / mp, 2),
        },
    ]
    if args.json:
        print(json.dumps({"rows": rows}, indent=2))
        return 0
    print(f"{n:,} IMU rows at 200 Hz, {n // 10:,} sonar rows; median of {args.repeat} runs, each in its own process")
    for r in rows:
        print(
            f"{r['metric']:44} polars {r['ours']:>9} {r['unit']}   pandas {r['peer']:>9} {r['unit']}   ratio {r['ratio']}x"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
