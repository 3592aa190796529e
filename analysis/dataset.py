"""Training data sets: the 12 paper features on a fixed control grid, windows that never cross a run.

Per run: /sonar/a..e (no echo -> the group's max range), the slope (deg), roll, pitch and yaw
(rad, yaw relative to the run's first heading) from /imu, and a_x, a_y, a_z (m/s^2) are held onto
a grid at ``rate`` Hz; the targets are the commanded drive-wheel speeds of /tracks/cmd (omega_L,
omega_R, rad/s). Runs are split train/val/test by run id, stratified by condition and slope class;
one data set per slope class (``updown``: flat, uphill, downhill; ``cross``) and one ``pooled``.
Normalisation statistics come from the training runs only. Steps are stored (parquet); a window
is cut only when the loader asks for it.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from analysis.derived import attitude
from analysis.frames import AnalysisError, align, topic_frame
from workbench.core.files import sha256_of
from workbench.core.logfile import LogReader

FEATURES = ("sonar_a", "sonar_b", "sonar_c", "sonar_d", "sonar_e", "slope", "roll", "pitch", "yaw", "a_x", "a_y", "a_z")
UNITS = ("m", "m", "m", "m", "m", "deg", "rad", "rad", "rad", "m/s^2", "m/s^2", "m/s^2")
TARGETS = ("omega_l", "omega_r")
SLOPE_CLASSES = {
    "updown": ("flat", "uphill", "downhill"),
    "cross": ("cross",),
    "pooled": ("flat", "uphill", "downhill", "cross"),
}
SPLITS = ("train", "val", "test")


def run_steps(path: Path, rate_hz: float) -> pl.DataFrame:
    """The features and targets of one run on its control grid."""
    with LogReader(path) as r:
        meta = r.metadata().get("run", {})
        topics = r.topics()
    for t in ("/imu", "/tracks/cmd", "/sonar/a", "/sonar/b", "/sonar/c", "/sonar/d", "/sonar/e"):
        if t not in topics:
            raise AnalysisError(f"{path}: the run has no {t} topic, which a data set needs")
    imu = attitude(topic_frame(path, "/imu"))
    t0, t1 = int(imu["log_time"][0]), int(imu["log_time"][-1])
    step = round(1e9 / rate_hz)
    grid = pl.DataFrame({"log_time": np.arange(t0, t1 + 1, step, dtype=np.int64)})
    yaw0 = float(imu["yaw"][0])
    feats = imu.select(
        "log_time",
        pl.col("roll"),
        pl.col("pitch"),
        ((pl.col("yaw") - yaw0 + np.pi) % (2 * np.pi) - np.pi).alias("yaw"),
        pl.col("linear_acceleration.x").alias("a_x"),
        pl.col("linear_acceleration.y").alias("a_y"),
        pl.col("linear_acceleration.z").alias("a_z"),
    )
    out = align(grid, feats, "hold")
    for g in "abcde":
        son = topic_frame(path, f"/sonar/{g}")
        cap = float(son["max_range"][0]) if son.height else 5.0
        son = son.select(
            "log_time",
            pl.when(pl.col("range").is_infinite() | pl.col("range").is_nan())
            .then(cap)
            .otherwise(pl.col("range"))
            .cast(pl.Float64)
            .alias(f"sonar_{g}"),
        )
        out = align(out, son, "hold")
    cmd = topic_frame(path, "/tracks/cmd")
    vel = np.asarray(np.stack(cmd["velocity"].to_list()), dtype=np.float64).reshape(cmd.height, -1)
    out = align(out, pl.DataFrame({"log_time": cmd["log_time"], "omega_l": vel[:, 0], "omega_r": vel[:, 1]}), "hold")
    slope = float(meta.get("slope_deg") or 0.0)
    if meta.get("slope_kind") == "downhill":
        slope = -abs(slope)
    out = out.with_columns(pl.lit(slope).alias("slope"), pl.int_range(pl.len()).alias("step"))
    return out.drop_nulls().select("step", "log_time", *FEATURES, *TARGETS)


_VAL = (4, 11, 17)  # positions in each block of 20 runs: 14 train, 3 val, 3 test
_TEST = (8, 14, 19)


def _split(runs: list[dict[str, Any]], seed: int) -> dict[str, str]:
    """Run id -> split, stratified by slope class, slope kind and condition.

    Runs are ordered by stratum (seeded order within one) and dealt into the splits in blocks of
    20 (14 / 3 / 3), so every stratum spreads over the splits even when it holds one run.
    """
    rng = np.random.default_rng(seed)
    order: list[str] = []
    strata: dict[tuple[str, str, str], list[str]] = {}
    for r in runs:
        cls = "cross" if r["slope_kind"] == "cross" else "updown"
        strata.setdefault((cls, str(r["slope_kind"]), str(r["condition"]).zfill(2)), []).append(r["run_id"])
    for key in sorted(strata):
        ids = sorted(strata[key])
        rng.shuffle(ids)
        order += ids
    out: dict[str, str] = {}
    per_class: dict[str, int] = {}
    kinds = {r["run_id"]: ("cross" if r["slope_kind"] == "cross" else "updown") for r in runs}
    for rid in order:
        i = per_class.get(kinds[rid], 0)
        per_class[kinds[rid]] = i + 1
        pos = i % 20
        out[rid] = "val" if pos in _VAL else "test" if pos in _TEST else "train"
    return out


def export(campaign: str | Path, name: str, window: int = 10, rate_hz: float = 20.0, seed: int = 0) -> Path:
    """Write ``campaign/datasets/<name>/`` and return its folder."""
    root = Path(campaign)
    files = sorted((root / "runs").glob("*.mcap"))
    if not files:
        raise AnalysisError(f"{root}: the campaign has no runs (nothing in {root / 'runs'})")
    if window < 1 or rate_hz <= 0:
        raise AnalysisError(f"window must be >= 1 step and rate > 0 Hz, got {window} and {rate_hz}")
    runs = []
    steps = []
    for f in files:
        with LogReader(f) as r:
            meta = r.metadata().get("run", {})
        if meta.get("source") != "sim":
            continue
        st = run_steps(f, rate_hz)
        if st.height < window:
            raise AnalysisError(
                f"{f}: {st.height} control steps at {rate_hz:g} Hz, fewer than the {window}-step window"
            )
        rid = meta["run_id"]
        runs.append(
            {
                "run_id": rid,
                "condition": meta["condition"],
                "slope_kind": meta["slope_kind"],
                "sha256": sha256_of(f),
                "steps": st.height,
            }
        )
        steps.append(st.with_columns(pl.lit(rid).alias("run_id")))
    if not runs:
        raise AnalysisError(f"{root}: no simulated runs with expert commands to learn from")
    split = _split(runs, seed)
    out = root / "datasets" / name
    tmp = out.with_name(f".{name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    all_steps = pl.concat(steps).with_columns(pl.col("run_id").replace_strict(split).alias("split"))
    kinds = {r["run_id"]: r["slope_kind"] for r in runs}
    manifest: dict[str, Any] = {
        "features": list(FEATURES),
        "units": list(UNITS),
        "targets": list(TARGETS),
        "target_units": ["rad/s", "rad/s"],
        "window": window,
        "rate_hz": rate_hz,
        "alignment": "hold (last sample at or before each grid time), no tolerance",
        "seed": seed,
        "sources": {r["run_id"]: r["sha256"] for r in runs},
        "sets": {},
    }
    try:
        for cls, allowed in SLOPE_CLASSES.items():
            ids = {s: sorted(r for r, sp in split.items() if sp == s and kinds[r] in allowed) for s in SPLITS}
            if not any(ids.values()):
                continue
            empty = [s for s in SPLITS if not ids[s]]
            if empty:
                raise AnalysisError(
                    f"{root}: the {cls} data set's {empty[0]} split would be empty ({sum(len(v) for v in ids.values())} runs); simulate more runs"
                )
            part = all_steps.filter(pl.col("run_id").is_in([r for v in ids.values() for r in v]))
            train = part.filter(pl.col("split") == "train")
            stats = {}
            for c in (*FEATURES, *TARGETS):
                v = train[c].to_numpy().astype(np.float64)
                sd = float(np.std(v, ddof=1)) if v.size > 1 else 1.0
                stats[c] = {"mean": float(np.mean(v)) if v.size else 0.0, "std": sd if sd > 0 else 1.0}
            (tmp / cls).mkdir()
            for s in SPLITS:
                part.filter(pl.col("split") == s).sort("run_id", "step").write_parquet(tmp / cls / f"{s}.parquet")
            (tmp / cls / "stats.json").write_text(json.dumps(stats, indent=1))
            manifest["sets"][cls] = {
                "runs": ids,
                "windows": {
                    s: int(
                        sum(
                            max(0, n - window + 1)
                            for n in part.filter(pl.col("split") == s).group_by("run_id").len()["len"].to_list()
                        )
                    )
                    for s in SPLITS
                },
            }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


class Windows:
    """Windows of one split of one data set, cut on demand: ``(T, 12)`` inputs, ``(2,)`` targets.

    Indexing returns numpy arrays; ``torch()`` wraps it as a ``torch.utils.data.Dataset``.
    """

    def __init__(
        self, folder: str | Path, slope_class: str = "pooled", split: str = "train", normalise: bool = True
    ) -> None:
        base = Path(folder)
        self.manifest = json.loads((base / "manifest.json").read_text())
        if slope_class not in self.manifest["sets"]:
            raise AnalysisError(f"{base}: no {slope_class} data set (have: {', '.join(self.manifest['sets'])})")
        self.window = int(self.manifest["window"])
        stats = json.loads((base / slope_class / "stats.json").read_text())
        frame = pl.read_parquet(base / slope_class / f"{split}.parquet")
        x = frame.select(*FEATURES).cast(pl.Float32).to_numpy(order="c")
        y = frame.select(*TARGETS).cast(pl.Float32).to_numpy(order="c")
        if normalise:
            mu = np.array([stats[c]["mean"] for c in FEATURES], dtype=np.float32)
            sd = np.array([stats[c]["std"] for c in FEATURES], dtype=np.float32)
            x = (x - mu) / sd
        self.x, self.y = x, y
        # Window k ends at step ends[k]; a window never spans two runs.
        run = frame["run_id"].to_numpy()
        starts = np.nonzero(np.r_[True, run[1:] != run[:-1]])[0]
        lens = np.diff(np.r_[starts, run.size])
        self.ends = (
            np.concatenate(
                [np.arange(s + self.window - 1, s + n) for s, n in zip(starts, lens, strict=True) if n >= self.window]
            )
            if run.size
            else np.zeros(0, dtype=int)
        )
        self.runs = run[self.ends] if run.size else np.zeros(0, dtype=object)  # run id of each window

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Every window at once: inputs ``(N, T, 12)`` and targets ``(N, 2)`` (float32)."""
        idx = self.ends[:, None] + np.arange(1 - self.window, 1)[None, :]
        return self.x[idx], self.y[self.ends]

    def __len__(self) -> int:
        return int(self.ends.size)

    def __getitem__(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        e = int(self.ends[k])
        return self.x[e - self.window + 1 : e + 1], self.y[e]

    def torch(self) -> Any:
        import torch  # noqa: PLC0415 - only the training side needs torch

        outer = self

        class _Set(torch.utils.data.Dataset):
            def __len__(self) -> int:
                return len(outer)

            def __getitem__(self, k: int) -> tuple[Any, Any]:
                x, y = outer[k]
                return torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(np.ascontiguousarray(y))

        return _Set()
