"""Training many models at once: one ``train`` per task on the executor (Table V, tuning),
and a model's settings and training options from ``KEY=VALUE`` overrides.

A long batch resumes: a finished fit leaves ``fit-key.json`` in its folder, the digest of what
determines it (the model, its training options, the data set's files it reads, the training
code and the torch and numpy versions); called again with the same tasks, a fit whose folder
holds the same key is read back from its ``metrics.json`` instead of fitted again. Fitting is
deterministic for a seed (one thread), so a resumed batch gives what an uninterrupted one would.
A warm-started fit (DAgger's rounds, ``init``) is always fitted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from analysis.dataset import read_info
from workbench.core.executor import make_executor
from workbench.core.files import pack, sha256_of, unpack, write_text_atomic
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


FIT_KEY = "fit-key.json"


def _code_digest() -> str:
    """The training code's digest: every module of this package, the torch and numpy versions."""
    h = hashlib.sha256(f"{torch.__version__}\0{np.__version__}\0".encode())
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + b"\0" + sha256_of(path).encode() + b"\0")
    return h.hexdigest()


def _data_digests(folder: Path, code: str) -> dict[str, str]:
    """Per slope class: the digest of the training code and the data set's files a fit reads."""
    sets = read_info(folder)["files"]["sets"]
    out = {}
    for slope_class, files in sets.items():
        h = hashlib.sha256(code.encode())
        for name in ["info.json", *sorted(files.values())]:
            path = folder / name
            h.update(name.encode() + b"\0" + (sha256_of(path) if path.is_file() else "-").encode() + b"\0")
        out[slope_class] = h.hexdigest()
    return out


def _fit_key(task: dict[str, Any], data: dict[str, str]) -> str | None:
    """The digest of what determines a task's fit (``data``: ``_data_digests``); None for a warm
    start (never resumed)."""
    o: TrainOptions = task["opts"]
    if o.init is not None:
        return None
    fields = {k: v for k, v in o.__dict__.items() if k != "init"}
    h = hashlib.sha256(data.get(o.slope_class, "-").encode())
    h.update(json.dumps({"model": task["model"], "options": fields}, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _finished(task: dict[str, Any], key: str | None) -> Trained | None:
    """The fit an earlier run left in the task's folder, if it was made with this key."""
    out = Path(task["out"])
    try:
        if key is None or json.loads((out / FIT_KEY).read_text())["key"] != key:
            return None
        return Trained.from_json(json.loads((out / "metrics.json").read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def run_fits(
    folder: Path, tasks: list[dict[str, Any]], workers: int, executor: str, address: str | None, label: str | None
) -> list[Trained]:
    """Every task one ``train`` on the executor (the data set packed once for Ray workers, their
    model folders unpacked here); results in the order of ``tasks``. ``label``: a progress bar.
    A result's ``checkpoint`` names the worker's copy where it ran on Ray; the task's ``out``
    is where its folder lies here. Fits an earlier run finished with the same key are kept."""
    data = _data_digests(folder, _code_digest())
    keys: list[str | None] = []
    results: dict[int, Trained] = {}
    for i, t in enumerate(tasks):
        t["index"] = i
        keys.append(_fit_key(t, data))
        kept = _finished(t, keys[i])
        if kept is not None:
            results[i] = kept
    todo = [t for t in tasks if t["index"] not in results]
    for t in todo:  # a fit redone in a folder is not an earlier fit's until its own key is written
        (Path(t["out"]) / FIT_KEY).unlink(missing_ok=True)
    if results and label is not None:
        print(f"{label}: {len(results)} of {len(tasks)} fits kept from an earlier run (same key)", file=sys.stderr)
    shared = pack(folder) if executor == "ray" and todo else None
    with make_executor(executor, workers, address) as ex:
        it = ex.map_unordered(_job, todo, shared)
        if label is not None:
            from tqdm import tqdm  # noqa: PLC0415

            it = tqdm(it, total=len(todo), desc=label, unit="fit")
        for r in it:
            if r.get("_failed"):
                raise ModelError(f"a fit failed ({label or 'training'}): {r['error']}")
            index = int(r["index"])
            if "files" in r:
                unpack(r.pop("files"), r.pop("out"))
            key = keys[index]
            if key is not None:
                write_text_atomic(Path(tasks[index]["out"]) / FIT_KEY, json.dumps({"key": key}))
            results[index] = r["trained"]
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


__all__ = ["FIT_KEY", "run_fits", "split_overrides"]
