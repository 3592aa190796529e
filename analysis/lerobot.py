"""A data set's steps as a LeRobot v3.0 data set (the layout ``LeRobotDataset`` opens).

One episode per run, in split order (train, then val, then test), so the splits are episode
ranges in ``meta/info.json``. Per frame: ``observation.state`` (the 12 features, float32, named),
``action`` (the 2 drive-wheel speeds, float32), ``timestamp`` (s from the run's first step),
``frame_index``, ``episode_index``, ``index`` and ``task_index``; one task per slope kind.
Written with pyarrow only: LeRobot itself is not needed to write it.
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
_DATA = "data/chunk-000/file-000.parquet"
_EPISODES = "meta/episodes/chunk-000/file-000.parquet"


def _pa() -> Any:
    try:
        import pyarrow as pa  # noqa: PLC0415
        import pyarrow.parquet as pq  # noqa: PLC0415
    except ImportError:
        raise AnalysisError(" lerobot needs pyarrow: pip install pyarrow", param="format") from None
    return pa, pq


def _stats(a: np.ndarray) -> dict[str, list[Any]]:
    s = summary_stats(a.reshape(a.shape[0], -1))
    return {k: (v if isinstance(v, list) else [v]) for k, v in s.items()}


def write_lerobot(
    root: Path,
    steps: pl.DataFrame,
    episodes: pl.DataFrame,
    order: list[str],
    fps: int,
    features: tuple[str, ...] = FEATURES,
) -> None:
    """Write the runs of ``order`` (their steps from ``steps``) under ``root``."""
    pa, pq = _pa()
    kinds = dict(zip(episodes["run_id"].to_list(), episodes["slope_kind"].to_list(), strict=True))
    splits = dict(zip(episodes["run_id"].to_list(), episodes["split"].to_list(), strict=True))
    task_names = sorted({kinds[r] for r in order}, key=list(TASKS).index)
    task_index = {k: i for i, k in enumerate(task_names)}
    part = steps.filter(pl.col("run_id").is_in(order))
    part = part.join(
        pl.DataFrame({"run_id": order, "episode_index": np.arange(len(order), dtype=np.int64)}), on="run_id"
    )
    part = part.sort("episode_index", "step")
    n = part.height
    state = part.select(features).to_numpy().astype(np.float32)
    action = part.select(TARGETS).to_numpy().astype(np.float32)
    frame = part["step"].to_numpy().astype(np.int64)
    ep = part["episode_index"].to_numpy().astype(np.int64)
    task = np.array([task_index[kinds[r]] for r in part["run_id"].to_list()], dtype=np.int64)
    cols: dict[str, np.ndarray] = {
        "observation.state": state,
        "action": action,
        "timestamp": (frame / fps).astype(np.float32),
        "frame_index": frame,
        "episode_index": ep,
        "index": np.arange(n, dtype=np.int64),
        "task_index": task,
    }
    arrays = {
        k: pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), v.shape[1]) if v.ndim == 2 else pa.array(v)
        for k, v in cols.items()
    }
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(arrays), root / _DATA)

    starts = np.searchsorted(ep, np.arange(len(order)))
    ends = np.r_[starts[1:], n]
    ep_cols: dict[str, Any] = {
        "episode_index": pa.array(np.arange(len(order), dtype=np.int64)),
        "tasks": pa.array([[TASKS[kinds[r]]] for r in order], type=pa.list_(pa.string())),
        "length": pa.array((ends - starts).astype(np.int64)),
        "data/chunk_index": pa.array(np.zeros(len(order), dtype=np.int64)),
        "data/file_index": pa.array(np.zeros(len(order), dtype=np.int64)),
        "dataset_from_index": pa.array(starts.astype(np.int64)),
        "dataset_to_index": pa.array(ends.astype(np.int64)),
    }
    per_ep = {k: [_stats(v[a:b]) for a, b in zip(starts, ends, strict=True)] for k, v in cols.items()}
    for key, rows in per_ep.items():
        for stat in rows[0]:
            ep_cols[f"stats/{key}/{stat}"] = pa.array([r[stat] for r in rows])
    ep_cols["meta/episodes/chunk_index"] = pa.array(np.zeros(len(order), dtype=np.int64))
    ep_cols["meta/episodes/file_index"] = pa.array(np.zeros(len(order), dtype=np.int64))
    pq.write_table(pa.table(ep_cols), root / _EPISODES)

    # tasks: a pandas-style frame indexed by the task text, as LeRobot reads it back
    names = [TASKS[k] for k in task_names]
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
    tasks = pa.table(
        {"task_index": pa.array(np.arange(len(names), dtype=np.int64)), "__index_level_0__": pa.array(names)}
    ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    pq.write_table(tasks, root / "meta" / "tasks.parquet")

    (root / "meta" / "stats.json").write_text(json.dumps({k: _stats(v) for k, v in cols.items()}, indent=1))
    bounds, i = {}, 0
    for s in ("train", "val", "test"):
        k = sum(1 for r in order if splits[r] == s)
        if k:
            bounds[s] = f"{i}:{i + k}"
        i += k
    scalar = {"dtype": None, "shape": [1], "names": None}
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "tracked_transport_vehicle",
        "total_episodes": len(order),
        "total_frames": n,
        "total_tasks": len(names),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": bounds,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [len(features)], "names": list(features)},
            "action": {"dtype": "float32", "shape": [len(TARGETS)], "names": list(TARGETS)},
            "timestamp": {**scalar, "dtype": "float32"},
            **{k: {**scalar, "dtype": "int64"} for k in ("frame_index", "episode_index", "index", "task_index")},
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
