"""LeRobot v3.0 data sets as runs: one run per episode, each scalar or vector feature a topic.

A data set folder holds ``meta/info.json`` (features, fps, the data files' path template),
``meta/episodes/chunk-*/file-*.parquet`` (per episode: its data file and row range) and
``data/chunk-*/file-*.parquet`` (the frames). Each numeric feature of shape ``[n]`` (``n`` up to
``MAX_WIDTH``) becomes the topic ``/lerobot/<feature, dots as slashes>`` with one float64 field
per element, named as the feature names them (else ``v0``, ``v1``, ...); the frame's
``timestamp`` gives the log time, after the episode's ``workbench/start_ns`` where the data set
was written by the workbench (else from 0). Video and image features are listed as not written
(video is left for later). An episode the workbench marked synthetic stays marked synthetic.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from ingest.base import IngestError, Source, inside_folder
from workbench.core import cdr

NAME = "lerobot"
MAX_WIDTH = 256  # elements of one vector feature
MAX_INFO_BYTES = 4 << 20
INDEX = ("timestamp", "frame_index", "episode_index", "index", "task_index")
NUMERIC = {"float32", "float64", "int64", "int32", "int16", "int8", "uint8", "bool"}
_FIELD = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")


def is_dataset(folder: Path) -> bool:
    """Whether ``folder`` is a LeRobot v3 data set (its meta/info.json says so)."""
    info = folder / "meta" / "info.json"
    try:
        if not info.is_file() or info.stat().st_size > MAX_INFO_BYTES:
            return False
        return str(json.loads(info.read_text()).get("codebase_version", "")).startswith("v3")
    except (OSError, ValueError, AttributeError):
        return False


def _info(root: Path) -> dict[str, Any]:
    path = root / "meta" / "info.json"
    try:
        if path.stat().st_size > MAX_INFO_BYTES:
            raise IngestError(f"{path}: over {MAX_INFO_BYTES >> 20} MiB, not a LeRobot info.json")
        info = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise IngestError(f"{path}: not readable as a LeRobot info.json ({err}); give a LeRobot v3 data set") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict) or not info.get("fps"):
        raise IngestError(f"{path}: no features or fps; not a LeRobot v3 data set")
    return info


def episodes(root: Path) -> pl.DataFrame:
    """The episodes table (every meta/episodes parquet file, in order)."""
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise IngestError(f"{root}: no meta/episodes/chunk-*/file-*.parquet; not a LeRobot v3 data set")
    try:
        eps = pl.concat([pl.read_parquet(f) for f in files], how="diagonal_relaxed")
    except (OSError, pl.exceptions.PolarsError) as err:
        raise IngestError(f"{root}: the episodes table cannot be read ({err})") from None
    need = {"episode_index", "dataset_from_index", "dataset_to_index"}
    if not need <= set(eps.columns):
        raise IngestError(f"{root}: the episodes table lacks {', '.join(sorted(need - set(eps.columns)))}")
    return eps.sort("episode_index")


def run_ids(root: Path) -> list[tuple[int, str, bool]]:
    """(episode index, name, synthetic) of each episode: the workbench's episode id where the
    data set carries one, else ``<folder>-ep<index>`` (the runner writes it as ``lerobot-<name>``)."""
    eps = episodes(root)
    own = eps["workbench/episode_id"].to_list() if "workbench/episode_id" in eps.columns else None
    syn = eps["workbench/synthetic"].to_list() if "workbench/synthetic" in eps.columns else None
    stem = re.sub(r"[^A-Za-z0-9_-]+", "_", root.name).strip("_") or "dataset"
    out = []
    for k, idx in enumerate(eps["episode_index"].to_list()):
        rid = str(own[k]) if own and own[k] else f"{stem}-ep{int(idx):06d}"
        out.append((int(idx), rid, bool(syn[k]) if syn else False))
    return out


def _names(spec: dict[str, Any], width: int) -> list[str]:
    names = spec.get("names")
    if isinstance(names, dict):  # LeRobot also writes {"axes": [...]} / {"motors": [...]}
        names = next((v for v in names.values() if isinstance(v, list)), None)
    ok = isinstance(names, list) and len(names) == width and all(isinstance(n, str) for n in names)
    fields = [re.sub(r"[^A-Za-z0-9_]", "_", n) for n in names] if ok and names else []
    if not fields or len(set(fields)) != width or not all(_FIELD.fullmatch(f) for f in fields):
        fields = [f"v{k}" for k in range(width)]
    return fields


def read_episode(root: Path, index: int) -> Source:
    """One episode of the data set at ``root`` as a source: a topic per numeric feature."""
    info = _info(root)
    eps = episodes(root)
    row = eps.filter(pl.col("episode_index") == index)
    if row.height != 1:
        raise IngestError(f"{root}: no episode {index} in the episodes table")
    ep = row.row(0, named=True)
    template = str(info.get("data_path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"))
    chunk, file = int(ep.get("data/chunk_index") or 0), int(ep.get("data/file_index") or 0)
    try:
        rel = template.format(chunk_index=chunk, file_index=file, episode_chunk=chunk, episode_index=index)
    except (KeyError, IndexError, ValueError) as err:
        raise IngestError(f"{root}: data_path {template!r} cannot be filled in ({err})") from None
    data = inside_folder(root, rel, "data_path", root / "meta" / "info.json", "the data set's folder")
    lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
    try:
        # only this episode's rows (row groups outside its index range are not read)
        frame = pl.scan_parquet(data).filter(pl.col("index").is_between(lo, hi - 1, closed="both")).collect()
    except (OSError, pl.exceptions.PolarsError) as err:
        raise IngestError(f"{data}: cannot read the episode's frames ({err})") from None
    frame = frame.filter(pl.col("episode_index") == index).sort("frame_index")
    if frame.height != hi - lo:
        raise IngestError(
            f"{data}: episode {index} should have {hi - lo} frames (the episodes table), has {frame.height}"
        )
    src = Source(path=data, format=NAME)
    start = int(ep.get("workbench/start_ns") or 0)
    ts = frame["timestamp"].cast(pl.Float64).to_numpy()
    t = start + np.round(ts * 1e9).astype(np.int64)
    src.notes.append(
        f"LeRobot {info.get('codebase_version')} episode {index} of {root.name}: {frame.height} frames at "
        f"{info['fps']} fps; log time = " + ("its workbench/start_ns + timestamp" if start else "timestamp from 0")
    )
    for name, spec in info["features"].items():
        if name in INDEX:
            continue
        dtype = str(spec.get("dtype", ""))
        shape = spec.get("shape") or [1]
        width = int(np.prod(shape)) if isinstance(shape, list) and all(isinstance(s, int) for s in shape) else 0
        if dtype in ("video", "image") or dtype not in NUMERIC or name not in frame.columns:
            why = "video and images are left for later" if dtype in ("video", "image") else f"dtype {dtype!r}"
            src.not_written.append(
                {
                    "stream": name,
                    "reason": why if name in frame.columns or dtype in ("video", "image") else "not in the data file",
                }
            )
            continue
        if not 1 <= width <= MAX_WIDTH:
            src.not_written.append({"stream": name, "reason": f"shape {shape} is above {MAX_WIDTH} values"})
            continue
        col = frame[name]
        values = (
            np.asarray(col.to_list(), dtype=np.float64).reshape(frame.height, width)
            if width > 1 or isinstance(col.dtype, pl.List | pl.Array)
            else col.cast(pl.Float64).to_numpy().reshape(-1, 1)
        )
        fields = _names(spec, width)
        camel = "".join(p[:1].upper() + p[1:] for p in re.split(r"[^A-Za-z0-9]+", name) if p) or "Feature"
        msgtype = f"lerobot_msgs/msg/{camel}"
        cdr.define(msgtype, [("float64", f) for f in fields])
        cols: dict[str, Any] = {"log_time": t, **{f: values[:, k] for k, f in enumerate(fields)}}
        src.add(
            "/lerobot/" + name.replace(".", "/"),
            cols,
            read=frame.height,
            msgtype=msgtype,
            source=f"LeRobot feature {name} ({dtype}, shape {shape})",
            kind="source",
            time_base="timestamp",
        )
    return src
