"""Training: one loop for every network (Adam, batch 20, early stopping on the validation runs,
gradient clipping), closed-form fits for ridge, and nothing to fit for the Table I lookup.

Normalisation lives in one place, the checkpoint's ``Policy`` (its buffers hold the training
runs' statistics): windows go in raw (SI units, as the data set stores them), the net sees them
normalised, drive-wheel speeds come out in rad/s. The loss (MSE) is taken on the targets in units
of their standard deviation. An epoch visits every ``stride``-th training window (a fresh seeded
offset and order each epoch): neighbouring windows at 20 Hz differ by one step, so a stride
trades nothing but repetition for speed.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from analysis.dataset import Windows, norm, read_info
from analysis.frames import AnalysisError
from workbench.core.config import Config
from workbench.core.features import FEATURES
from workbench.core.files import write_text_atomic
from workbench.core.stats import block_bootstrap_means
from workbench.model import onnx_io, registry
from workbench.model.checkpoint import Checkpoint, ModelError, Policy, check_features, load, save, versions
from workbench.model.lookup import LookupConfig


@dataclass(frozen=True)
class TrainOptions:
    slope_class: str = "pooled"
    seed: int = 0
    epochs: int = 2000  # the paper's maximum
    lr: float = 0.005  # the paper's initial learning rate
    batch: int = 20  # the paper's batch size
    patience: int = 20  # epochs without a better validation loss before stopping
    lr_patience: int = 6  # epochs without improvement before the learning rate halves
    clip: float = 1.0  # gradient norm clip
    stride: int = 1
    threads: int = 1
    init: dict[str, Any] | None = None  # a state dict to start from (warm start)
    arch: dict[str, Any] | None = None  # the model's settings beyond its defaults ({"hidden": 128})


@dataclass
class Split:
    x: np.ndarray  # (N, T, features) raw features (SI units)
    y: np.ndarray  # (N, targets): the expert's data sets, drive-wheel speeds in rad/s
    runs: np.ndarray  # episode (run) id per window
    slope: np.ndarray  # slope (deg, signed) per window; NaN where the data set has no slope input


def load_split(folder: Path, slope_class: str, split: str) -> tuple[Split, dict[str, Any]]:
    try:
        w = Windows(folder, slope_class, split, normalise=False)
    except AnalysisError as err:
        raise ModelError(str(err)) from None
    except (OSError, ValueError, KeyError) as err:
        raise ModelError(f"{folder}: not a data set written by 'workbench dataset export' ({err})") from None
    x, y = w.arrays()
    feats = list(w.info["features"])
    if "slope_rad" in feats and len(x):
        slope = np.round(np.degrees(x[:, -1, feats.index("slope_rad")]), 2)
    else:
        slope = np.full(len(x), np.nan)
    return Split(x, y, w.runs, slope), {"stats": w.stats, "info": w.info}


def make_checkpoint(
    model: str,
    mcfg: Any,
    state: dict[str, Any],
    manifest: dict[str, Any],
    folder: Path,
    slope_class: str,
    seed: int,
    stats: dict[str, Any],
    train_runs: list[str] | None = None,
    **extra: Any,
) -> Checkpoint:
    """The one checkpoint builder (``train`` and ``dagger``): the network's settings and weights,
    its data set's inputs and splits (``train_runs`` where they grew beyond the data set's), the
    seed and the library versions; ``extra`` joins the metadata (say ``dagger={...}``)."""
    runs = manifest["sets"][slope_class]["runs"]
    return Checkpoint(
        model=model,
        config=registry.config_to_dict(mcfg),
        state=state,
        meta={
            **input_meta(manifest),
            "slope_class": slope_class,
            "dataset": str(folder.resolve()),
            "train_runs": list(runs["train"] if train_runs is None else train_runs),
            "val_runs": list(runs["val"]),
            "test_runs": list(runs["test"]),
            "seed": seed,
            "versions": versions(),
            **extra,
        },
        stats=stats,
    )


def input_meta(manifest: dict[str, Any]) -> dict[str, Any]:
    """What a checkpoint records of its data set's inputs: features, units, targets, window, rate
    and, with the echo-memory extras, the trigger distance they were computed with."""
    meta = {
        "features": list(manifest["features"]),
        "units": list(manifest["units"]),
        "targets": list(manifest["targets"]),
        "window": int(manifest["window"]),
        "rate_hz": float(manifest["rate_hz"]),
    }
    if "trigger_distance_m" in manifest:
        meta["trigger_distance_m"] = float(manifest["trigger_distance_m"])
    return meta


def stats_tensors(stats: dict[str, Any], features: list[str], targets: list[str]) -> dict[str, torch.Tensor]:
    """The ``Policy`` buffers from a data set's statistics (a constant column: deviation 1)."""
    xm, xs = norm(stats, features)
    ym, ys = norm(stats, targets)
    return {k: torch.from_numpy(v) for k, v in (("x_mean", xm), ("x_std", xs), ("y_mean", ym), ("y_std", ys))}


def torch_windows(w: Windows) -> Any:
    """A data set's windows as a ``torch.utils.data.Dataset`` of ``(T, features)`` / ``(targets,)`` tensors."""

    class _Set(torch.utils.data.Dataset):
        def __len__(self) -> int:
            return len(w)

        def __getitem__(self, k: int) -> tuple[Any, Any]:
            x, y = w[k]
            return torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(np.ascontiguousarray(y))

    return _Set()


def _info(folder: Path) -> dict[str, Any]:
    try:
        return read_info(folder)
    except AnalysisError as err:
        raise ModelError(str(err)) from None


def per_window(pred_raw: np.ndarray, y_raw: np.ndarray, y_std: np.ndarray) -> dict[str, np.ndarray]:
    """Per window, the quantities whose means are the scores: ARE (%) as the paper defines it,
    the loss (squared error of normalised targets), the absolute and the squared error (rad/s),
    each averaged over the targets."""
    err = pred_raw.astype(np.float64) - y_raw
    denom = np.maximum(np.abs(y_raw), 1e-6)
    return {
        "are_pct": 100.0 * np.mean(np.abs(err) / denom, axis=1),
        "loss": np.mean((err / y_std) ** 2, axis=1),
        "mae": np.mean(np.abs(err), axis=1),
        "rmse": np.mean(err**2, axis=1),  # its score is the root of the mean
    }


def scores(pred_raw: np.ndarray, y_raw: np.ndarray, y_std: np.ndarray) -> dict[str, float]:
    """ARE (%) as the paper defines it, loss (MSE of normalised targets), MAE and RMSE (rad/s)."""
    got = {k: float(np.mean(v)) for k, v in per_window(pred_raw, y_raw, y_std).items()}
    return {**got, "rmse": float(np.sqrt(got["rmse"]))}


def predict(net: nn.Module, x: np.ndarray, batch: int = 4096) -> np.ndarray:
    out = []
    with torch.inference_mode():
        for i in range(0, len(x), batch):
            out.append(net(torch.from_numpy(x[i : i + batch])).numpy())
    if out:
        return np.concatenate(out)
    y_mean = dict(net.named_buffers()).get("y_mean")  # a Policy knows its outputs
    return np.zeros((0, 2 if y_mean is None else int(y_mean.numel())), dtype=np.float32)


def models_dir(dataset: Path) -> Path:
    """``campaign/models`` for a data set at ``campaign/datasets/<name>``."""
    return dataset.parent.parent / "models" if dataset.parent.name == "datasets" else dataset / "models"


def _check_options(o: TrainOptions) -> None:
    for name, value, ok in (
        ("epochs", o.epochs, o.epochs >= 1),
        ("batch", o.batch, o.batch >= 1),
        ("stride", o.stride, o.stride >= 1),
        ("patience", o.patience, o.patience >= 1),
        ("lr", o.lr, o.lr > 0 and math.isfinite(o.lr)),
        ("threads", o.threads, o.threads >= 1),
    ):
        if not ok:
            raise ModelError(f" {value}: must be {'> 0' if name == 'lr' else '>= 1'}", param=name)


@dataclass(frozen=True)
class HeldOutScores:
    """The validation and test scores, and the test ARE and slope of every test run."""

    val: dict[str, float]
    test: dict[str, float]
    are_per_run: dict[str, float]
    slope_per_run: dict[str, float | None]  # None: the data set has no slope input


def _held_out_scores(policy: Any, va: Split, te: Split, y_std: np.ndarray) -> HeldOutScores:
    """The validation and test scores, and the test ARE of every run with its slope."""
    val = scores(predict(policy, va.x), va.y, y_std)
    pred = predict(policy, te.x)
    per_run: dict[str, float] = {}
    slopes: dict[str, float | None] = {}
    for rid in np.unique(te.runs):
        m = te.runs == rid
        per_run[str(rid)] = scores(pred[m], te.y[m], y_std)["are_pct"]
        slope = float(te.slope[m][0])
        slopes[str(rid)] = slope if np.isfinite(slope) else None
    return HeldOutScores(val, scores(pred, te.y, y_std), per_run, slopes)


@dataclass(frozen=True)
class Trained:
    """One fit: what was fitted on what, how long it took, how it scores on the held-out splits,
    and where its checkpoint lies. ``to_json()`` is the model folder's ``metrics.json``."""

    model: str
    label: str
    slope_class: str
    seed: int
    dataset: str
    train_windows: int
    test_windows: int
    epochs_run: int
    best_epoch: int
    train_seconds: float
    seconds_per_epoch: float | None
    parameters: int
    fit: dict[str, Any]  # a closed form's own information (ridge); empty for the others
    options: TrainOptions
    val: dict[str, float]  # are_pct, loss, mae, rmse and per target (``scores``)
    test: dict[str, float]
    test_are_per_run: dict[str, float]
    test_slope_per_run: dict[str, float | None]
    history: list[dict[str, float]]  # per epoch: train_loss, val_loss
    checkpoint: str
    onnx: str | None  # None: no onnx package, no export

    @staticmethod
    def from_json(d: dict[str, Any]) -> Trained:
        """A fit from its ``metrics.json`` (a tuning trial's lacks its test scores: empty here)."""
        options = TrainOptions(**{k: v for k, v in d["options"].items() if k != "init"})
        return Trained(
            **{k: d[k] for k in _TRAINED_KEYS},
            fit=d.get("fit", {}),
            options=options,
            test=d.get("test", {}),
            test_are_per_run=d.get("test_are_per_run", {}),
            test_slope_per_run=d.get("test_slope_per_run", {}),
        )

    def to_json(self) -> dict[str, Any]:
        head = {
            k: getattr(self, k)
            for k in ("model", "label", "slope_class", "seed", "dataset", "train_windows", "test_windows")
        }
        return {
            **head,
            "epochs_run": self.epochs_run,
            "best_epoch": self.best_epoch,
            "train_seconds": self.train_seconds,
            "seconds_per_epoch": self.seconds_per_epoch,
            "parameters": self.parameters,
            **({"fit": self.fit} if self.fit else {}),
            "options": self.options.__dict__,
            "val": self.val,
            "test": self.test,
            "test_are_per_run": self.test_are_per_run,
            "test_slope_per_run": self.test_slope_per_run,
            "history": self.history,
            "checkpoint": self.checkpoint,
            "onnx": self.onnx,
        }


_TRAINED_KEYS = (
    *("model", "label", "slope_class", "seed", "dataset", "train_windows", "test_windows", "epochs_run"),
    *("best_epoch", "train_seconds", "seconds_per_epoch", "parameters", "val", "history", "checkpoint", "onnx"),
)


def _fit(
    how: str,
    wrapped: Policy,
    st: dict[str, torch.Tensor],
    tr: Split,
    va: Split,
    o: TrainOptions,
    rng: np.random.Generator,
    progress: bool,
    model: str,
) -> tuple[int, int, list[dict[str, float]], dict[str, Any]]:
    """Fit the policy's network as its kind is fitted (a rule calibrated to the data's scales, a
    closed form, or gradient descent); (best epoch, epochs run, history, the closed form's info)."""
    net = wrapped.net
    if how == "rule":
        net.calibrate(st["x_mean"], st["x_std"], st["y_mean"], st["y_std"])  # type: ignore[operator]
        return 0, 0, [], {}
    if how == "closed-form":
        n_x, n_y = wrapped.normalise_x, wrapped.normalise_y
        return 0, 0, [], net.fit(n_x(tr.x), n_y(tr.y), n_x(va.x), n_y(va.y))  # type: ignore[operator]
    best_epoch, epochs_run, history = fit_policy(wrapped, tr, va, o, rng, progress, f"{model} [{o.slope_class}]")
    return best_epoch, epochs_run, history, {}


def train(
    dataset: str | Path,
    model: str,
    opts: TrainOptions | None = None,
    out: str | Path | None = None,
    config: Config | None = None,
    progress: bool = True,
) -> Trained:
    """Fit ``model`` on a data set; write ``model.pt``, ``model.onnx`` and ``metrics.json`` (its
    ``Trained.to_json()``) to ``out``."""
    o = opts or TrainOptions()
    cfg = config or Config()
    spec = registry.spec(model)
    folder = Path(dataset)
    if not _info(folder)["targets"]:
        raise ModelError(f"{folder}: the data set has no actions (its spec names no [[action]]): nothing to learn")
    _check_options(o)
    torch.set_num_threads(max(1, o.threads))
    torch.manual_seed(o.seed)
    rng = np.random.default_rng(o.seed)
    tr, info = load_split(folder, o.slope_class, "train")
    va, _ = load_split(folder, o.slope_class, "val")
    te, _ = load_split(folder, o.slope_class, "test")
    manifest, stats = info["info"], info["stats"]
    feats, targets = list(manifest["features"]), list(manifest["targets"])
    if len(tr.x) == 0 or len(va.x) == 0:
        raise ModelError(
            f"{folder}: the {o.slope_class} set has no training or validation windows; export it with a val split"
        )
    if model == "lookup" and feats[: len(FEATURES)] != list(FEATURES):
        raise ModelError(f"{folder}: the Table I lookup needs the paper's 12 inputs; train a network on this data set")
    st = stats_tensors(stats, feats, targets)
    y_std = st["y_std"].numpy().astype(np.float64)
    mcfg = (
        LookupConfig(cfg.expert.trigger_distance_m, cfg.expert.omega_s)
        if model == "lookup"
        else registry.make_config(model, o.arch)
    )
    net = registry.build(model, len(feats), len(targets), int(manifest["window"]), mcfg)
    if o.init is not None:  # warm start (DAgger's rounds): the weights of an earlier fit
        net.load_state_dict(o.init)
    wrapped = Policy(net, st)
    t0 = time.perf_counter()
    best_epoch, epochs_run, history, fit_info = _fit(spec.fit, wrapped, st, tr, va, o, rng, progress, model)
    seconds = time.perf_counter() - t0
    net.eval()
    ck = make_checkpoint(model, mcfg, net.state_dict(), manifest, folder, o.slope_class, o.seed, st)
    policy = ck.policy()
    held = _held_out_scores(policy, va, te, y_std)
    dest = Path(out) if out else models_dir(folder) / f"{folder.name}-{o.slope_class}-{model}-s{o.seed}"
    dest.mkdir(parents=True, exist_ok=True)
    save(ck, dest / "model.pt")
    onnx_path = onnx_io.export(ck, dest / "model.onnx")
    result = Trained(
        model=model,
        label=spec.label,
        slope_class=o.slope_class,
        seed=o.seed,
        dataset=str(folder),
        train_windows=len(tr.x),
        test_windows=len(te.x),
        epochs_run=epochs_run,
        best_epoch=best_epoch,
        train_seconds=round(seconds, 3),
        seconds_per_epoch=round(seconds / epochs_run, 4) if epochs_run else None,
        parameters=int(sum(p.numel() for p in net.parameters())),
        fit=fit_info,
        options=o,
        val=held.val,
        test=held.test,
        test_are_per_run=held.are_per_run,
        test_slope_per_run=held.slope_per_run,
        history=history,
        checkpoint=str(dest / "model.pt"),
        onnx=str(onnx_path) if onnx_path else None,
    )
    write_text_atomic(dest / "metrics.json", json.dumps(result.to_json(), indent=1))
    return result


def fit_policy(
    policy: Policy, tr: Split, va: Split, o: TrainOptions, rng: np.random.Generator, progress: bool, label: str
) -> tuple[int, int, list[dict[str, float]]]:
    """Adam on the policy's net, raw windows in and raw speeds out; the loss is the MSE of the
    speeds in units of their standard deviation; early stopping on the validation windows."""
    net = policy.net
    opt = torch.optim.Adam(net.parameters(), lr=o.lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=o.lr_patience)
    x, y = torch.from_numpy(tr.x), torch.from_numpy(tr.y)
    inv_sd = 1.0 / policy.get_buffer("y_std")
    inv_np = inv_sd.numpy()
    best, best_state, best_epoch, history = math.inf, None, 0, []
    bar = None
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=o.epochs, desc=label, unit="epoch", leave=False)
    epoch = 0
    try:
        for epoch in range(1, o.epochs + 1):
            policy.train()
            idx = np.arange(int(rng.integers(o.stride)), len(x), o.stride)
            rng.shuffle(idx)
            total = 0.0
            for i in range(0, len(idx), o.batch):
                b = torch.from_numpy(idx[i : i + o.batch])
                opt.zero_grad(set_to_none=True)
                loss = (((policy(x[b]) - y[b]) * inv_sd) ** 2).mean()
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), o.clip)
                opt.step()
                total += loss.item() * len(b)
            policy.eval()
            val = float(np.mean(((predict(policy, va.x) - va.y) * inv_np) ** 2))
            history.append({"epoch": epoch, "train_loss": total / len(idx), "val_loss": val})
            sched.step(val)
            if val < best - 1e-6:
                best, best_epoch = val, epoch
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            if bar is not None:
                bar.update(1)
                bar.set_postfix(train=f"{total / len(idx):.4f}", val=f"{val:.4f}", best=best_epoch)
            if epoch - best_epoch >= o.patience:
                break
    finally:
        if bar is not None:
            bar.close()
    if best_state is not None:
        net.load_state_dict(best_state)
    return best_epoch, epoch, history


@dataclass(frozen=True)
class Interval:
    """95% interval of a score: the model's, the baseline's, and the baseline's minus the model's."""

    model: tuple[float, float]
    baseline: tuple[float, float]
    baseline_minus_model: tuple[float, float]


@dataclass(frozen=True)
class DatasetScore:
    """A checkpoint scored on a data set's split, beside the constant-action baseline."""

    checkpoint: str
    model: str
    dataset: str
    slope_class: str
    split: str
    windows: int
    episodes: tuple[str, ...]
    scores: dict[str, float]  # are_pct, loss, mae, rmse, mae_<target> per target
    baseline: dict[str, float]  # the same scores of the constant action
    intervals: dict[str, Interval]
    method: str = "moving-block bootstrap, 2 s blocks, 2000 draws, 95%"
    seed: int = 0

    @property
    def better_than_baseline(self) -> dict[str, bool]:
        """Per score (the loss aside): whether the interval of baseline minus model lies above zero."""
        return {k: v.baseline_minus_model[0] > 0 for k, v in self.intervals.items() if k != "loss"}

    def to_json(self) -> dict[str, Any]:
        return {
            "checkpoint": self.checkpoint,
            "model": self.model,
            "dataset": self.dataset,
            "slope_class": self.slope_class,
            "split": self.split,
            "windows": self.windows,
            "episodes": list(self.episodes),
            **{k: self.scores[k] for k in ("are_pct", "loss", "mae", "rmse")},
            "scores": self.scores,
            "baseline": {"name": "constant action (the training split's mean)", **self.baseline},
            "intervals": {
                "method": self.method,
                "seed": self.seed,
                **{
                    k: {f: list(getattr(v, f)) for f in ("model", "baseline", "baseline_minus_model")}
                    for k, v in self.intervals.items()
                },
            },
            "better_than_baseline": self.better_than_baseline,
        }


def _named(pred: np.ndarray, y: np.ndarray, y_std: np.ndarray, targets: list[str]) -> dict[str, np.ndarray]:
    """``per_window`` and each target's absolute error (``mae_<target>``)."""
    err = np.abs(pred.astype(np.float64) - y)
    return {**per_window(pred, y, y_std), **{f"mae_{t}": err[:, k] for k, t in enumerate(targets)}}


def _finish(means: np.ndarray, keys: list[str]) -> np.ndarray:
    """Scores from means of ``_named`` quantities (columns in ``keys`` order): RMSE is a root."""
    out = np.array(means, dtype=np.float64)
    out[..., keys.index("rmse")] = np.sqrt(out[..., keys.index("rmse")])
    return out


def score(checkpoint: str | Path, dataset: str | Path, split: str = "test", seed: int = 0) -> DatasetScore:
    """Score a trained checkpoint on a split of a data set (its features must match), beside the
    constant-action baseline (every step gets the training split's mean action), with 95%
    intervals from a moving-block bootstrap over the split's windows (blocks of 2 s, never across
    an episode): for each score, the model's, the baseline's and the baseline's minus the model's
    (above zero: the model is better)."""
    ck = load(checkpoint)
    folder = Path(dataset)
    manifest = _info(folder)
    check_features(ck, manifest, str(folder))
    cls = str(ck.meta["slope_class"])
    part, _ = load_split(folder, cls, split)
    if not len(part.x):
        raise ModelError(f"{folder}: the {cls} set's {split} split has no windows")
    pred = predict(ck.policy(), part.x)  # raw windows: the checkpoint's Policy normalises
    y_std = ck.stats["y_std"].numpy().astype(np.float64)
    base = np.broadcast_to(ck.stats["y_mean"].numpy().astype(np.float32), part.y.shape)
    targets = list(ck.meta["targets"])
    m, b = _named(pred, part.y, y_std, targets), _named(base, part.y, y_std, targets)
    keys = list(m)
    both = np.column_stack([m[k] for k in keys] + [b[k] for k in keys])  # (windows, 2 x scores)
    point = _finish(both.mean(axis=0).reshape(2, -1), keys)
    block = round(2.0 * float(manifest["rate_hz"]))
    draws = _finish(block_bootstrap_means(both, block, seed=seed, groups=part.runs).reshape(-1, 2, len(keys)), keys)

    def q(v: np.ndarray) -> tuple[float, float]:
        lo, hi = np.quantile(v, (0.025, 0.975))
        return float(lo), float(hi)

    model_s = {k: float(point[0, i]) for i, k in enumerate(keys)}
    base_s = {k: float(point[1, i]) for i, k in enumerate(keys)}
    intervals = {
        k: Interval(q(draws[:, 0, i]), q(draws[:, 1, i]), q(draws[:, 1, i] - draws[:, 0, i]))
        for i, k in enumerate(keys)
    }
    return DatasetScore(
        str(ck.path),
        ck.model,
        str(folder),
        cls,
        split,
        len(part.x),
        tuple(sorted({str(r) for r in part.runs})),
        model_s,
        base_s,
        intervals,
        seed=seed,
    )
