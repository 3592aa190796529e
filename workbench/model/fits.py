"""Training many models at once: one ``train`` per task on the executor (Table V, tuning),
and a model's settings and training options from ``KEY=VALUE`` overrides."""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

from workbench.core.executor import make_executor
from workbench.core.files import pack, unpack
from workbench.model.registry import ModelError, make_config
from workbench.model.train import Trained, TrainOptions, train


def _job(task: dict[str, Any], dataset_tar: bytes | None = None) -> dict[str, Any]:
    """One fit: ``{"index", "trained"}``. With ``dataset_tar`` (a worker that cannot see the
    driver's disk) the data set arrives as bytes and the model folder goes back as bytes."""
    if dataset_tar is None:
        m = train(task["dataset"], task["model"], task["opts"], out=task["out"], progress=False)
        return {"index": task["index"], "trained": m}
    folder = unpack(dataset_tar)
    with tempfile.TemporaryDirectory() as d:
        m = train(folder, task["model"], task["opts"], out=Path(d) / "out", progress=False)
        files = pack(Path(d) / "out")
    return {"index": task["index"], "trained": m, "files": files, "out": task["out"]}


def run_fits(
    folder: Path, tasks: list[dict[str, Any]], workers: int, executor: str, address: str | None, label: str | None
) -> list[Trained]:
    """Every task one ``train`` on the executor (the data set packed once for Ray workers, their
    model folders unpacked here); results in the order of ``tasks``. ``label``: a progress bar.
    A result's ``checkpoint`` names the worker's copy where it ran on Ray; the task's ``out``
    is where its folder lies here."""
    for i, t in enumerate(tasks):
        t["index"] = i
    shared = pack(folder) if executor == "ray" else None
    results: dict[int, Trained] = {}
    with make_executor(executor, workers, address) as ex:
        it = ex.map_unordered(_job, tasks, shared)
        if label is not None:
            from tqdm import tqdm  # noqa: PLC0415

            it = tqdm(it, total=len(tasks), desc=label, unit="fit")
        for r in it:
            if r.get("_failed"):
                raise ModelError(f"a fit failed ({label or 'training'}): {r['error']}")
            if "files" in r:
                unpack(r.pop("files"), r.pop("out"))
            results[int(r["index"])] = r["trained"]
    return [results[i] for i in sorted(results)]


def split_overrides(model: str, values: dict[str, Any], base: TrainOptions) -> TrainOptions:
    """``base`` with a model's overrides: keys of TrainOptions change the training, the rest are
    the model's own settings (checked by ``registry.make_config``)."""
    train_keys = {f.name for f in dataclasses.fields(TrainOptions)} - {"slope_class", "seed", "init", "arch"}
    training: dict[str, Any] = {}
    for k, v in values.items():
        if k in train_keys:
            try:
                training[k] = float(v) if k == "lr" else int(v)
            except (TypeError, ValueError):
                raise ModelError(f"{model}: {k}={v!r} is not a number") from None
    arch = {k: v for k, v in values.items() if k not in train_keys}
    make_config(model, arch)  # unknown settings fail here, before any fit starts
    return dataclasses.replace(base, **training, arch=arch or base.arch)


__all__ = ["run_fits", "split_overrides"]
