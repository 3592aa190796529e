"""DAgger on a toy: does DAgger improve a weak clone? Held-out closed-loop successes per round.

python examples/dagger_toy.py OUT [--seeds 0,1,2] [--runs 12] [--model bp]

A kinematic campaign of the first RUNS paper-500 scenarios (written once under OUT/camp-RUNS),
one 40-step data set on the 14 inputs (the paper's 12 and the echo memory, docs/decisions.md
18), then for each seed two DAgger rounds (30 episodes a round, 20 selection scenes, the updown
class) and a closed-loop evaluation of round 0, of each later round and of the model DAgger hands
out, on 30 held-out scenes (seeds 100000+, the model driving alone). The test
`tests/apps/test_model.py::test_dagger_improves_a_weak_clone_and_keeps_every_round` runs seed 1 of
this toy. 2.5-3.5 minutes a seed on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.dataset import export
from sims.sweep import sweep
from workbench.core.config import config_from_dict
from workbench.core.features import EXTRAS
from workbench.core.text import table
from workbench.model.closed_loop import evaluate
from workbench.model.dagger import DaggerOptions, dagger
from workbench.model.train import TrainOptions

HELD_OUT = 30  # scenes of the evaluation


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seeds", default="0,1,2", help="DAgger seeds, comma-separated (default 0,1,2)")
    ap.add_argument("--runs", type=int, default=12, help="expert runs of the clone (default 12)")
    ap.add_argument("--model", default="bp", help="network (default bp)")
    args = ap.parse_args()
    # The drive the toy was measured with (the default until 2026-12-21, docs/decisions.md 7).
    cfg = config_from_dict({"vehicle": {"max_accel_mps2": 1.5}})
    camp = args.out / f"camp-{args.runs}"
    if not (camp / "catalog.parquet").is_file():
        sweep("paper-500", camp, cfg, backend="kinematic", workers=2, limit=args.runs, progress=False)
    folder = camp / "datasets" / "w40x"
    if not folder.is_dir():
        folder = export(camp, "w40x", window=40, rate_hz=20.0, extras=EXTRAS)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        opts = DaggerOptions(
            rounds=2,
            episodes=30,
            select=20,
            backend="kinematic",
            workers=2,
            first_epochs=20,
            seed=seed,
            train=TrainOptions(epochs=10, patience=3, lr=0.005, batch=64, stride=2),
        )
        t0 = time.perf_counter()
        out = args.out / f"{args.model}-s{seed}"
        m = dagger(folder, args.model, out, opts, cfg, slope_class="updown", progress=False)
        held = {
            name: evaluate(
                path, "paper-500", runs=HELD_OUT, backend="kinematic", progress=False, drivers=("model",), config=cfg
            )
            for name, path in (("r0", out / "round-0"), ("r1", out / "round-1"), ("r2", out / "round-2"), ("out", out))
        }
        rows.append(
            {
                "seed": seed,
                "selection r0/r1/r2 (of 20)": "/".join(str(r.select["successes"]) for r in m.rounds),
                f"held-out r0/r1/r2 (of {HELD_OUT})": "/".join(
                    str(held[k].drivers["model"].successes) for k in ("r0", "r1", "r2")
                ),
                "handed out": f"round {m.chosen_round}: {held['out'].drivers['model'].successes}",
                "seconds": round(time.perf_counter() - t0),
            }
        )
        print(rows[-1], flush=True)
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
