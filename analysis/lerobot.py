"""A data set's steps as a LeRobot v3.0 data set (the layout ``LeRobotDataset`` opens).

One LeRobot episode per data set episode, in split order (train, then val, then test), so the
splits are episode ranges in ``meta/info.json``. Per frame: ``observation.state`` (the features,
float32, named), ``action`` (the targets, float32, named; a data set without actions has none),
``timestamp`` (s from the episode's first grid step: a dropped step leaves its gap),
``frame_index``, ``episode_index``, ``index`` and ``task_index``. The episodes' metadata carry
where each came from (``workbench/run_id``, ``workbench/episode_id``, ``workbench/start_ns``,
``workbench/synthetic``), which ``workbench ingest`` reads back. Written with pyarrow only:
LeRobot itself is not needed to write it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from analysis.frames import AnalysisError
from workbench.core.features import FEATURES, TARGETS
from workbench.core.stats import summary_stats

CODEBASE_VERSION = "v3.0"
TASKS = {
    "flat": "avoid obstacles on flat ground",
    "uphill": "avoid obstacles climbing a slope",
    "downhill": "avoid obstacles descending a slope",
    "cross": "avoid obstacles across a slope",
}
_DATA = "data/chunk-{chunk:03d}/file-{file:03d}.parquet"
CHUNK_FILES = 1000  # files per chunk folder (LeRobot's chunks_size)
FILE_MB = 100  # the most one data file holds (LeRobot's data_files_size_in_mb)
_EPISODES = "meta/episodes/chunk-000/file-000.parquet"


def _pa() -> Any:
    try:
        import pyarrow as pa  # noqa: PLC0415
        import pyarrow.parquet as pq  # noqa: PLC0415
    except ImportError:
        raise AnalysisError(" lerobot needs pyarrow: pip install pyarrow", param="format") from None
    return pa, pq


def _stats(a: np.ndarray) -> dict[str, list[Any]]:
    """A feature's statistics over its complete frames (a masked frame's NaN left out)."""
    flat = a.reshape(a.shape[0], -1)
    ok = np.isfinite(flat).all(axis=1) if flat.dtype.kind == "f" else np.ones(flat.shape[0], dtype=bool)
    s = summary_stats(flat if ok.all() else flat[ok])
    return {k: (v if isinstance(v, list) else [v]) for k, v in s.items()}


def write_lerobot(
    root: Path,
    steps: pl.DataFrame,
    episodes: pl.DataFrame,
    order: list[str],
    fps: int,
    features: tuple[str, ...] = FEATURES,
    targets: tuple[str, ...] = TARGETS,
    tasks: dict[str, str] | None = None,
    robot_type: str = "tracked_transport_vehicle",
    file_mb: float = FILE_MB,
) -> None:
    """Write the episodes of ``order`` (ids of ``episodes``' ``episode_id``, their steps from
    ``steps``) under ``root``; ``tasks``: each episode's task text (default: by slope kind)."""
    pa, pq = _pa()
    rows = {r["episode_id"]: r for r in episodes.iter_rows(named=True)}
    task_of = tasks or {e: TASKS[rows[e]["slope_kind"]] for e in order}
    if tasks:
        names = list(dict.fromkeys(sorted(task_of[e] for e in order)))
    else:  # by slope kind, in the paper's order
        names = [TASKS[k] for k in sorted({rows[e]["slope_kind"] for e in order}, key=list(TASKS).index)]
    cols, starts, ends = _frames(steps, order, features, targets, fps, [names.index(task_of[e]) for e in order])
    file_of = _files_of(cols, starts, ends, file_mb)
    table = pa.table(
        {
            k: pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), v.shape[1]) if v.ndim == 2 else pa.array(v)
            for k, v in cols.items()
        }
    )
    for f in range(int(file_of.max()) + 1 if len(order) else 1):
        mine = np.nonzero(file_of == f)[0]
        lo, hi = (int(starts[mine[0]]), int(ends[mine[-1]])) if mine.size else (0, 0)
        path = root / _DATA.format(chunk=f // CHUNK_FILES, file=f % CHUNK_FILES)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table.slice(lo, hi - lo), path)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(_episodes_table(pa, cols, rows, order, task_of, starts, ends, file_of), root / _EPISODES)
    pq.write_table(_tasks_table(pa, names), root / "meta" / "tasks.parquet")
    (root / "meta" / "stats.json").write_text(json.dumps({k: _stats(v) for k, v in cols.items()}, indent=1))
    bounds, i = {}, 0
    for s in ("train", "val", "test"):
        k = sum(1 for e in order if rows[e]["split"] == s)
        if k:
            bounds[s] = f"{i}:{i + k}"
        i += k
    scalar = {"dtype": None, "shape": [1], "names": None}
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(order),
        "total_frames": int(ends[-1]) if len(order) else 0,
        "total_tasks": len(names),
        "chunks_size": CHUNK_FILES,
        "data_files_size_in_mb": int(file_mb) if file_mb == int(file_mb) else file_mb,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": bounds,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [len(features)], "names": list(features)},
            **({"action": {"dtype": "float32", "shape": [len(targets)], "names": list(targets)}} if targets else {}),
            "timestamp": {**scalar, "dtype": "float32"},
            **{k: {**scalar, "dtype": "int64"} for k in ("frame_index", "episode_index", "index", "task_index")},
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))


def _frames(
    steps: pl.DataFrame,
    order: list[str],
    features: tuple[str, ...],
    targets: tuple[str, ...],
    fps: int,
    task_of: list[int],
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Every frame's columns, episodes in ``order``, and each episode's [start, end) rows."""
    key = "episode_id" if "episode_id" in steps.columns else "run_id"
    part = steps.filter(pl.col(key).is_in(order))
    part = part.join(pl.DataFrame({key: order, "episode_index": np.arange(len(order), dtype=np.int64)}), on=key)
    part = part.sort("episode_index", "step")
    n = part.height
    step = part["step"].to_numpy().astype(np.int64)
    ep = part["episode_index"].to_numpy().astype(np.int64)
    starts = np.searchsorted(ep, np.arange(len(order)))
    ends = np.r_[starts[1:], n]
    lengths = ends - starts
    cols: dict[str, np.ndarray] = {
        "observation.state": part.select(features).to_numpy().astype(np.float32),
        **({"action": part.select(targets).to_numpy().astype(np.float32)} if targets else {}),
        "timestamp": ((step - np.repeat(step[starts], lengths)) / fps).astype(np.float32) if n else step,
        "frame_index": np.arange(n, dtype=np.int64) - np.repeat(starts, lengths) if n else step,
        "episode_index": ep,
        "index": np.arange(n, dtype=np.int64),
        "task_index": np.asarray(task_of, dtype=np.int64)[ep],
    }
    return cols, starts, ends


def _files_of(cols: dict[str, np.ndarray], starts: np.ndarray, ends: np.ndarray, file_mb: float) -> np.ndarray:
    """The data file of each episode: files of at most ``file_mb`` of whole episodes (a file closes
    before the episode that would pass the size), as LeRobot lays them out."""
    per_frame = sum(v.itemsize * (v.shape[1] if v.ndim == 2 else 1) for v in cols.values())
    budget = max(1, int(file_mb * (1 << 20)) // max(per_frame, 1))
    file_of = np.zeros(len(starts), dtype=np.int64)
    k, used = 0, 0
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        if used and used + (b - a) > budget:
            k, used = k + 1, 0
        file_of[i], used = k, used + (b - a)
    return file_of


def _episodes_table(
    pa: Any,
    cols: dict[str, np.ndarray],
    rows: dict[str, dict[str, Any]],
    order: list[str],
    task_of: dict[str, str],
    starts: np.ndarray,
    ends: np.ndarray,
    file_of: np.ndarray,
) -> Any:
    """meta/episodes: per episode its task, length, data file, row range, statistics and where it
    came from (``workbench/*``)."""
    n = len(order)
    ep_cols: dict[str, Any] = {
        "episode_index": pa.array(np.arange(n, dtype=np.int64)),
        "tasks": pa.array([[task_of[e]] for e in order], type=pa.list_(pa.string())),
        "length": pa.array((ends - starts).astype(np.int64)),
        "data/chunk_index": pa.array(file_of // CHUNK_FILES),
        "data/file_index": pa.array(file_of % CHUNK_FILES),
        "dataset_from_index": pa.array(starts.astype(np.int64)),
        "dataset_to_index": pa.array(ends.astype(np.int64)),
    }
    for col, v in cols.items():
        per = [_stats(v[a:b]) for a, b in zip(starts, ends, strict=True)]
        for stat in per[0]:
            ep_cols[f"stats/{col}/{stat}"] = pa.array([r[stat] for r in per])
    ep_cols["meta/episodes/chunk_index"] = pa.array(np.zeros(n, dtype=np.int64))
    ep_cols["meta/episodes/file_index"] = pa.array(np.zeros(n, dtype=np.int64))
    ep_cols["workbench/run_id"] = pa.array([rows[e]["run_id"] for e in order])
    ep_cols["workbench/episode_id"] = pa.array(list(order))
    ep_cols["workbench/start_ns"] = pa.array([int(rows[e]["start_ns"]) for e in order], type=pa.int64())
    ep_cols["workbench/synthetic"] = pa.array([bool(rows[e]["synthetic"]) for e in order])
    return pa.table(ep_cols)


def _tasks_table(pa: Any, names: list[str]) -> Any:
    """meta/tasks: a pandas-style frame indexed by the task text, as LeRobot reads it back."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }
    return pa.table(
        {"task_index": pa.array(np.arange(len(names), dtype=np.int64)), "__index_level_0__": pa.array(names)}
    ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
