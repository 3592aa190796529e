"""Checkpoints of plain tensors and values, loaded with ``torch.load(weights_only=True)`` only.

A checkpoint is one dict: ``format`` and ``version`` (what this reader accepts), the model's name
and config, its state dict, the feature and target names, the normalisation statistics (tensors),
window length, control rate, slope class, the training run ids, the seed and library versions.
``Policy`` wraps a model with that normalisation so it maps raw features (SI units, the data
set's) to raw drive-wheel speeds (rad/s); the ONNX export is of a ``Policy``.
"""

from __future__ import annotations

import platform
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from workbench.core.files import atomic_file
from workbench.model import registry
from workbench.model.registry import ModelError

FORMAT = "tracked-workbench/checkpoint"
VERSION = 1
MAX_BYTES = 512 * 1024 * 1024  # no model here comes near; a bigger file is not ours


class Policy(nn.Module):
    """Raw features ``(B, T, 12)`` -> raw targets ``(B, 2)``: normalise, run the net, denormalise."""

    def __init__(self, net: nn.Module, stats: dict[str, torch.Tensor]) -> None:
        super().__init__()
        self.net = net
        for k in ("x_mean", "x_std", "y_mean", "y_std"):
            self.register_buffer(k, stats[k].float().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = self.get_buffer
        return self.net((x - b("x_mean")) / b("x_std")) * b("y_std") + b("y_mean")

    def normalise_x(self, x: np.ndarray) -> np.ndarray:
        """Raw windows as the net sees them (for closed-form fits)."""
        b = self.get_buffer
        return ((x - b("x_mean").numpy()) / b("x_std").numpy()).astype(np.float32)

    def normalise_y(self, y: np.ndarray) -> np.ndarray:
        b = self.get_buffer
        return ((y - b("y_mean").numpy()) / b("y_std").numpy()).astype(np.float32)


@dataclass
class Checkpoint:
    model: str
    config: dict[str, Any]
    state: dict[str, torch.Tensor]
    meta: dict[str, Any]  # features, targets, window, rate_hz, slope_class, train_runs, seed, ...
    stats: dict[str, torch.Tensor]
    path: Path | None = None  # where it was loaded from

    @property
    def features(self) -> list[str]:
        return list(self.meta["features"])

    @property
    def window(self) -> int:
        return int(self.meta["window"])

    def net(self) -> nn.Module:
        cfg = registry.config_from_dict(self.model, self.config)
        net = registry.build(self.model, len(self.features), len(self.meta["targets"]), self.window, cfg)
        net.load_state_dict(self.state)
        return net.eval()

    def policy(self) -> Policy:
        return Policy(self.net(), self.stats).eval()


def versions() -> dict[str, str]:
    return {"torch": torch.__version__.split("+")[0], "numpy": np.__version__, "python": platform.python_version()}


def save(ck: Checkpoint, path: Path) -> Path:
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "model": ck.model,
        "config": ck.config,
        "state_dict": {k: v.detach().cpu().clone() for k, v in ck.state.items()},
        "stats": {k: v.detach().cpu().clone() for k, v in ck.stats.items()},
        "meta": ck.meta,
    }
    with atomic_file(path) as tmp:
        torch.save(payload, tmp)
    return path


def load(path: str | Path) -> Checkpoint:
    """Read a checkpoint; anything else gives one ``ModelError`` line and nothing is unpickled."""
    p = Path(path)
    if p.is_dir():
        p = p / "model.pt"
    if not p.is_file():
        raise ModelError(f"{p}: no such checkpoint; give a model.pt written by 'workbench train' (or its folder)")
    size = p.stat().st_size
    if size > MAX_BYTES:
        raise ModelError(f"{p}: {size} bytes is far larger than any workbench checkpoint; refusing to read it")
    if not zipfile.is_zipfile(p):
        raise ModelError(f"{p}: not a workbench checkpoint (not a torch zip archive; a bare pickle is never loaded)")
    try:
        raw = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # weights_only refuses any object that is not plain data
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        if "weights_only" in str(err) or "Unsupported global" in str(err):
            first = "it holds objects other than tensors and plain values, which are never unpickled"
        raise ModelError(f"{p}: not a usable workbench checkpoint: {first[:200]}") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ModelError(f"{p}: a torch file, but not a workbench checkpoint (no format {FORMAT!r}); retrain it")
    if raw.get("version") != VERSION:
        raise ModelError(f"{p}: checkpoint version {raw.get('version')!r}; this workbench reads version {VERSION}")
    try:
        ck = Checkpoint(
            model=str(raw["model"]),
            config=dict(raw["config"]),
            state=dict(raw["state_dict"]),
            meta=dict(raw["meta"]),
            stats={k: raw["stats"][k] for k in ("x_mean", "x_std", "y_mean", "y_std")},
            path=p,
        )
        registry.spec(ck.model)
        n = len(ck.meta["features"])
        if ck.stats["x_mean"].shape != (n,) or ck.window < 1:
            raise ValueError("statistics and features disagree")
        _check_numbers(ck, p)
        ck.net()  # the state dict must fit the model it names
    except ModelError:
        raise
    except Exception as err:
        raise ModelError(
            f"{p}: a damaged workbench checkpoint ({type(err).__name__}: {str(err)[:120]}); retrain it"
        ) from None
    return ck


MIN_STD = 1e-12  # a normalisation deviation at or below this divides by (almost) zero


def _check_numbers(ck: Checkpoint, p: Path) -> None:
    """Refuse a checkpoint whose normalisation or weights hold NaN or infinity, or whose deviations
    are zero or negative (training writes 1 for a constant column): such a model answers NaN, or
    drives on numbers that mean nothing, with no other sign."""
    for k, v in ck.stats.items():
        t = torch.as_tensor(v)
        if not bool(torch.isfinite(t).all()):
            raise ModelError(f"{p}: its normalisation {k} holds NaN or infinite values; retrain it")
        if k.endswith("_std") and bool((t <= MIN_STD).any()):
            raise ModelError(f"{p}: its normalisation {k} has a zero or negative deviation; retrain it")
    for name, w in ck.state.items():
        if isinstance(w, torch.Tensor) and w.is_floating_point() and not bool(torch.isfinite(w).all()):
            raise ModelError(f"{p}: its weights {name} hold NaN or infinite values; retrain it")


def check_features(ck: Checkpoint, manifest: dict[str, Any], where: str) -> None:
    """Refuse a data set whose features, targets or window differ from the checkpoint's."""
    if list(manifest["features"]) != ck.features:
        raise ModelError(
            f"{where}: the data set's features {manifest['features']} differ from the checkpoint's {ck.features}; "
            "export the data set with the same workbench version or retrain"
        )
    if list(manifest["targets"]) != list(ck.meta["targets"]):
        raise ModelError(f"{where}: the data set's targets {manifest['targets']} differ from the checkpoint's")
    if int(manifest["window"]) != ck.window or float(manifest["rate_hz"]) != float(ck.meta["rate_hz"]):
        raise ModelError(
            f"{where}: windows of {manifest['window']} steps at {manifest['rate_hz']} Hz, but the checkpoint "
            f"wants {ck.window} at {ck.meta['rate_hz']} Hz; export the data set with --window/--rate to match"
        )
