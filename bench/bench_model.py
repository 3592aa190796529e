"""Benchmark: batch-1 inference latency of every model (ONNX Runtime against torch eager, in the
same run), one learned controller step of the Attention-LSTM, training seconds per epoch, the
windows per second each network trains at, and one DAgger round.

Targets: (issue 6) one controller step of the Attention-LSTM (features, window, inference through
the engine the controller picks) in at most 1 ms on one core. Latency does not depend on the
weights, so untrained models of the default sizes are timed; training uses random windows of the
data set's shape (12 features, window 10), batch 20, one thread. (Issue 16) windows per second
trained by each network with DAgger's settings (40-step windows, batch 256, 2 threads; peer: the
paper's batch 20 on one thread, same windows), and one DAgger round (rollouts of 100 physics
episodes by the round-0 model mixed with the expert, 2 workers, then the warm-started retraining)
on a data set made here from 40 paper-500 runs (``--quick``: 10 runs, 10 episodes). Target: a
round in at most 5 minutes on 2 cores.

    python bench/bench_model.py [--quick] [--json]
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
import torch  # noqa: E402

from analysis.dataset import FEATURES, TARGETS  # noqa: E402
from bench._table import print_rows  # noqa: E402
from workbench.core.controller import Observation  # noqa: E402
from workbench.model import onnx_io, registry  # noqa: E402
from workbench.model.checkpoint import Checkpoint, save  # noqa: E402
from workbench.model.policy import LearnedController  # noqa: E402
from workbench.model.train import TrainOptions  # noqa: E402

WINDOW = 10


def checkpoint(name: str) -> Checkpoint:
    torch.manual_seed(0)
    net = registry.build(name, len(FEATURES), len(TARGETS), WINDOW)
    stats = {
        "x_mean": torch.zeros(len(FEATURES)),
        "x_std": torch.ones(len(FEATURES)),
        "y_mean": torch.full((2,), 5.0),
        "y_std": torch.ones(2),
    }
    meta = {
        "features": list(FEATURES),
        "targets": list(TARGETS),
        "window": WINDOW,
        "rate_hz": 20.0,
        "slope_class": "pooled",
    }
    cfg = registry.config_to_dict(registry.spec(name).config())
    return Checkpoint(name, cfg, net.state_dict(), meta, stats)


def per_call(fn: object, n: int, repeat: int) -> float:
    """Median over ``repeat`` rounds of the mean time of ``n`` calls, in ms."""
    call = fn
    for _ in range(min(50, n)):
        call()  # type: ignore[operator]
    rounds = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            call()  # type: ignore[operator]
        rounds.append((time.perf_counter() - t0) / n * 1e3)
    return statistics.median(rounds)


def epoch_seconds(name: str, windows: int, repeat: int) -> float:
    torch.manual_seed(0)
    net = registry.build(name, len(FEATURES), len(TARGETS), WINDOW)
    x = torch.randn(windows, WINDOW, len(FEATURES))
    y = torch.randn(windows, 2)
    opt = torch.optim.Adam(net.parameters(), lr=0.005)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for i in range(0, windows, 20):
            opt.zero_grad(set_to_none=True)
            loss = torch.nn.functional.mse_loss(net(x[i : i + 20]), y[i : i + 20])
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def train_rate(name: str, windows: int, window: int, batch: int, threads: int) -> float:
    """Windows per second of one training pass (forward, backward, clip, Adam step)."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net = registry.build(name, len(FEATURES), len(TARGETS), window)
    x = torch.randn(windows, window, len(FEATURES))
    y = torch.randn(windows, 2)
    opt = torch.optim.Adam(net.parameters(), lr=0.005)
    t0 = time.perf_counter()
    for i in range(0, windows, batch):
        opt.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(net(x[i : i + batch]), y[i : i + batch])
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
    rate = windows / (time.perf_counter() - t0)
    torch.set_num_threads(1)
    return rate


def dagger_round(quick: bool) -> tuple[float, float, float, int]:
    """(round seconds, rollout seconds, retraining seconds, training windows) of DAgger round 1."""
    from analysis.dataset import export  # noqa: PLC0415
    from sims.sweep import sweep  # noqa: PLC0415
    from workbench.core.config import Config  # noqa: PLC0415
    from workbench.model.dagger import ROUND_TRAINING, DaggerOptions, dagger  # noqa: PLC0415

    runs, episodes = (10, 10) if quick else (40, 100)
    with tempfile.TemporaryDirectory() as d:
        camp = Path(d) / "camp"
        sweep("paper-500", camp, Config(), backend="physics", workers=2, limit=runs, progress=False)
        ds = export(camp, "w40", window=40)
        opts = DaggerOptions(
            rounds=1,
            episodes=episodes,
            select=0,
            train=TrainOptions(**{**ROUND_TRAINING.__dict__, "threads": 2, **({"epochs": 3} if quick else {})}),
            first_epochs=3 if quick else 60,
        )
        m = dagger(ds, "attention_lstm", Path(d) / "dagger", opts, progress=False)
    r1 = m.rounds[1]
    torch.set_num_threads(1)
    return r1.rollout_seconds + r1.train_seconds, r1.rollout_seconds, r1.train_seconds, r1.train_windows


def row(
    metric: str, unit: str, ours: float, peer: float | None, peer_name: str | None, lower_better: bool = True
) -> dict:
    ratio = None
    if peer is not None and ours > 0:
        ratio = round(peer / ours if lower_better else ours / peer, 2)
    return {
        "metric": metric,
        "unit": unit,
        "ours": round(ours, 4),
        "peer": None if peer is None else round(peer, 4),
        "peer_name": peer_name,
        "ratio": ratio,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer calls and a smaller epoch")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    calls = 200 if args.quick else 2000
    repeat = 3 if args.quick else args.repeat
    windows = 2000 if args.quick else 10000
    out = []
    x = np.zeros((1, WINDOW, len(FEATURES)), dtype=np.float32)
    with tempfile.TemporaryDirectory() as d:
        # The target: one full controller step of the Attention-LSTM.
        folder = Path(d) / "attention_lstm"
        folder.mkdir()
        ck = checkpoint("attention_lstm")
        save(ck, folder / "model.pt")
        onnx_io.export(ck, folder / "model.onnx")
        obs = Observation(0, (1.2, 3.0, float("inf"), 4.0, 2.2), 0.01, 0.05, 0.1, 10.0, (0.3, 0.1, 9.7))
        fast = LearnedController(folder / "model.pt")
        fast.reset(0.0)
        eager = LearnedController(folder / "model.pt", engine="torch")
        eager.reset(0.0)
        step_fast = per_call(lambda: fast.step(obs), calls, repeat)
        step_eager = per_call(lambda: eager.step(obs), calls, repeat)
        out.append(
            row(
                f"attention_lstm controller step ({fast.engine}), 1 core",
                "ms",
                step_fast,
                step_eager,
                "same step, torch eager",
            )
        )
        for name in registry.SPECS:
            ck = checkpoint(name)
            pol = ck.policy()
            path = onnx_io.export(ck, Path(d) / f"{name}.onnx")
            sess = onnx_io.session(path) if path else None
            xt = torch.from_numpy(x)

            def eager_call(p: torch.nn.Module = pol, t: torch.Tensor = xt) -> object:
                with torch.inference_mode():
                    return p(t)

            t_eager = per_call(eager_call, calls, repeat)
            if sess is not None:
                t_ort = per_call(lambda s=sess: s.run(None, {"features": x}), calls, repeat)
                out.append(row(f"{name} batch-1 inference, ONNX Runtime", "ms", t_ort, t_eager, "torch eager"))
            else:
                out.append(row(f"{name} batch-1 inference, torch eager (no onnxruntime)", "ms", t_eager, None, None))
    for name in registry.NETWORKS:
        s = epoch_seconds(name, windows, max(1, repeat // 2))
        out.append(row(f"{name} training, {windows} windows, batch 20, 1 thread", "s/epoch", s, None, None))
    rate_windows = 2560 if args.quick else 10240
    for name in registry.NETWORKS:
        ours = statistics.median(train_rate(name, rate_windows, 40, 256, 2) for _ in range(max(1, repeat // 2)))
        peer = statistics.median(train_rate(name, rate_windows, 40, 20, 1) for _ in range(max(1, repeat // 2)))
        out.append(
            row(
                f"{name} training, 40-step windows, batch 256, 2 threads",
                "windows/s",
                ours,
                peer,
                "batch 20, 1 thread (the paper's batch)",
                lower_better=False,
            )
        )
    total, rollouts, retrain, n_windows = dagger_round(args.quick)
    out.append(row("one DAgger round of the attention_lstm (rollouts + retraining), 2 cores", "s", total, None, None))
    if args.json:
        print(json.dumps({"rows": out}, indent=2))
        return 0
    print(f"median of {repeat} rounds of {calls} calls; torch {torch.__version__}, 1 thread")
    print(f"DAgger round: rollouts {rollouts:.1f} s, retraining {retrain:.1f} s on {n_windows} windows")
    print_rows(out, digits=4)
    return 0


if __name__ == "__main__":
    sys.exit(main())
