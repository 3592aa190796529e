"""DAgger on a toy: closed-loop successes per round, with and without the echo-memory extras.

python examples/dagger_toy.py OUT [--seeds 0,1,2] [--model bp] [--window 40]

A kinematic campaign of 60 paper-500 runs (written once under OUT/camp), one data set with the
paper's 12 inputs and one with the extras (docs/decisions.md, 18), then for each seed two DAgger
rounds (40 episodes a round, 20 selection scenes, the updown class) on each; prints the selection
successes of rounds 0 / 1 / 2 and the validation losses. About 2 minutes a DAgger run on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.dataset import export
from sims.sweep import sweep
from workbench.core.config import Config
from workbench.core.features import EXTRAS
from workbench.core.text import table
from workbench.model.dagger import DaggerOptions, dagger
from workbench.model.train import TrainOptions


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seeds", default="0,1,2", help="DAgger seeds, comma-separated (default 0,1,2)")
    ap.add_argument("--model", default="bp", help="network (default bp)")
    ap.add_argument("--window", type=int, default=40, help="steps per window (default 40)")
    args = ap.parse_args()
    cfg = Config()
    camp = args.out / "camp"
    if not (camp / "catalog.parquet").is_file():
        sweep("paper-500", camp, cfg, backend="kinematic", workers=1, limit=60, progress=False)
    sets = {}
    for label, extras in (("paper's 12", ()), ("12 + extras", EXTRAS)):
        name = f"w{args.window}{'x' if extras else ''}"
        folder = camp / "datasets" / name
        sets[label] = folder if folder.is_dir() else export(camp, name, window=args.window, rate_hz=20.0, extras=extras)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        for label, folder in sets.items():
            opts = DaggerOptions(
                rounds=2,
                episodes=40,
                select=20,
                backend="kinematic",
                workers=1,
                first_epochs=20,
                seed=seed,
                train=TrainOptions(epochs=10, patience=3, lr=0.005, batch=64, stride=2),
            )
            t0 = time.perf_counter()
            out = args.out / f"{args.model}-{folder.name}-s{seed}"
            m = dagger(folder, args.model, out, opts, cfg, slope_class="updown", progress=False)
            rows.append(
                {
                    "inputs": label,
                    "seed": seed,
                    "successes r0/r1/r2 (of 20)": "/".join(str(r["select"]["successes"]) for r in m["rounds"]),
                    "val loss r0/r1/r2": "/".join(f"{r['val']['loss']:.4f}" for r in m["rounds"]),
                    "seconds": round(time.perf_counter() - t0),
                }
            )
            print(rows[-1], flush=True)
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
