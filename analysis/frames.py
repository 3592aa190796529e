"""MCAP topics as polars frames, through the fast reader, with a rebuildable parquet cache.

The cache lives in ``<campaign>/cache/`` when the run sits in ``<campaign>/runs/`` (else beside
the file in ``.cache/``), keyed by the MCAP's sha256 and ``ANALYSIS_VERSION``: safe to delete,
rebuilt on demand. Times stay integer nanoseconds (``log_time``).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import TypeVar

import numpy as np
import polars as pl

from workbench.core.catalog import local_copy
from workbench.core.errors import ContractError, WorkbenchError
from workbench.core.files import path_problem, sha256_of, write_parquet_atomic
from workbench.core.logfile import LogReader, in_fields

ANALYSIS_VERSION = "1"
STRATEGIES = ("hold", "nearest", "linear")


T = TypeVar("T")


class AnalysisError(WorkbenchError):
    """An analysis cannot run on the given data (a missing topic, too short a run, ...)."""


def cache_dir(path: Path) -> Path:
    return path.parent.parent / "cache" if path.parent.name == "runs" else path.parent / ".cache"


def _cache_key(path: Path, digest: str, topic: str, fields: Sequence[str] | None = None) -> Path:
    """The parquet cache file of one topic of a run (or of its ``fields``): keyed by the file's
    content and our version."""
    part = "" if fields is None else "-" + hashlib.sha256("\0".join(fields).encode()).hexdigest()[:12]
    return cache_dir(path) / f"{digest[:32]}-v{ANALYSIS_VERSION}-{topic.strip('/').replace('/', '.')}{part}.parquet"


def _cached(path: Path, digest: str, topic: str, fields: Sequence[str] | None) -> pl.DataFrame | None:
    """The topic (or its ``fields``) from the cache, None where it has neither it nor the whole topic."""
    key = _cache_key(path, digest, topic, fields)
    if key.exists():
        return pl.read_parquet(key)
    whole = _cache_key(path, digest, topic)
    if fields is None or not whole.exists():
        return None
    names = [c for c in pl.read_parquet_schema(whole) if c == "log_time" or in_fields(c, fields)]
    return pl.read_parquet(whole, columns=names)


def run_file(path: str | Path) -> Path:
    """``path`` as a run file (a run on a URI: its checked copy, ``catalog.local_copy``), or one
    clear error saying what to give instead."""
    p = local_copy(path)[0]
    problem = path_problem(p, folder_ok=True)
    if problem is not None:
        raise AnalysisError(f"{p}: {'no such run file' if problem == 'no such file or folder' else problem}")
    if p.is_dir():
        hint = f" (e.g. {p / 'runs'}/*.mcap)" if (p / "runs").is_dir() else " (its *.mcap files)"
        raise AnalysisError(f"{p}: is a folder; give the run files{hint}")
    return p


def campaign_runs(paths: list[str] | list[Path], notes: list[str]) -> list[tuple[Path, bool]]:
    """The run files of run files and campaign folders (a folder with ``runs/``: its runs,
    sorted), each with whether it came from a campaign folder (an analysis may
    pass over a folder's run that lacks what it needs, saying so; a run named is analysed or refused).
    A campaign or run on a URI is read from its checked copy (``catalog.local_copy``); a run of it
    that could not be copied is a line in ``notes``."""
    out: list[tuple[Path, bool]] = []
    for path in paths:
        p, missing = local_copy(path)
        notes.extend(f"{m.run_id}: not analysed: {m.reason}" for m in missing)
        if (p / "runs").is_dir():
            out.extend((r, True) for r in sorted((p / "runs").glob("*.mcap")))
        else:
            out.append((p, False))
    return out


def each_run(paths: list[str] | list[Path], analyse: Callable[[Path], T]) -> tuple[list[T], list[str]]:
    """``analyse`` over the runs of ``paths`` (``campaign_runs``): the results, and a line for each
    campaign run it could not analyse (why); a run named on its own that fails raises, as does a
    campaign none of whose runs can be analysed."""
    done: list[T] = []
    passed: list[str] = []
    for run, from_folder in campaign_runs(paths, passed):
        try:
            done.append(analyse(run))
        except AnalysisError as err:
            if not from_folder:
                raise
            passed.append(f"{run.stem}: not analysed: {err}")
    if not done:
        raise AnalysisError(
            "no run to analyse"
            + (f" ({len(passed)} passed over: {passed[0]})" if passed else ": the folders have no runs/*.mcap")
        )
    return done, passed


def topic_frame(
    path: str | Path, topic: str, *, cache: bool = True, fields: Sequence[str] | None = None
) -> pl.DataFrame:
    """One topic of a run as a frame (fixed arrays as Array columns), cached as parquet.

    ``fields``: only these and ``log_time`` (a field's name or a prefix: ``"orientation"``), read
    and kept without the topic's other fields (a long log's /imu has 37 numbers a message; the DSE
    needs 10)."""
    p = run_file(path)
    key = None
    if cache:
        digest = sha256_of(p)
        hit = _cached(p, digest, topic, fields)
        if hit is not None:
            return hit
        key = _cache_key(p, digest, topic, fields)
    with LogReader(p) as r:
        if topic not in r.topics():
            raise AnalysisError(
                f"{p}: the run has no {topic} topic, which this analysis needs (topics: {', '.join(sorted(r.topics()))})"
            )
        try:
            frame = r.read_frame(topic, fields=fields)
        except ContractError as err:
            raise AnalysisError(str(err)) from err
    if key is not None:
        write_parquet_atomic(frame, key)
    return frame


def topic_frames(
    path: str | Path,
    topics: list[str],
    reader: LogReader | None = None,
    digest: str | None = None,
    fields: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, pl.DataFrame]:
    """Several topics of a run, as ``topic_frame`` gives each, from one pass over the file.

    Topics share chunks; reading them through one reader that keeps the decompressed chunks
    decodes every chunk once instead of once per topic. Cached topics are read from the cache.
    ``fields``: per topic, only these fields (as ``topic_frame``'s); a topic not in it is read whole.
    ``reader`` and ``digest``: the run already open, and its sha256, for a caller that read its
    metadata from the same reader (the data set export: one open and one hash per run).
    """
    p = run_file(path)
    if digest is None:
        digest = sha256_of(p)
    out: dict[str, pl.DataFrame] = {}
    missing = []
    wanted = fields or {}
    for t in topics:
        hit = _cached(p, digest, t, wanted.get(t))
        if hit is not None:
            out[t] = hit
        else:
            missing.append((t, _cache_key(p, digest, t, wanted.get(t))))
    if missing:
        with nullcontext(reader) if reader is not None else LogReader(p) as r, r.keep_chunks():
            for t, key in missing:
                if t not in r.topics():
                    raise AnalysisError(f"{p}: the run has no {t} topic, which this analysis needs")
                try:
                    out[t] = r.read_frame(t, fields=wanted.get(t))
                except ContractError as err:
                    raise AnalysisError(str(err)) from err
                write_parquet_atomic(out[t], key)
    return out


def align(
    left: pl.DataFrame,
    right: pl.DataFrame,
    strategy: str = "hold",
    tolerance_ns: int | None = None,
    on: str = "log_time",
) -> pl.DataFrame:
    """Right's columns on left's clock: ``hold`` (last value at or before), ``nearest``, or
    ``linear`` (interpolated between the neighbours), each within ``tolerance_ns`` (None: any)."""
    if strategy not in STRATEGIES:
        raise AnalysisError(f"unknown alignment strategy {strategy!r}; use {', '.join(STRATEGIES)}")
    r = right.sort(on)
    lt = left.sort(on)
    if strategy in ("hold", "nearest"):
        return lt.join_asof(r, on=on, strategy="backward" if strategy == "hold" else "nearest", tolerance=tolerance_ns)
    numeric = [c for c, t in r.schema.items() if c != on and t.is_numeric()]
    before = lt.join_asof(
        r.select(on, *numeric).with_columns(pl.col(on).alias("_t0")), on=on, strategy="backward", tolerance=tolerance_ns
    )
    after = lt.select(on).join_asof(
        r.select(on, *numeric).with_columns(pl.col(on).alias("_t1")).rename({c: f"{c}__1" for c in numeric}),
        on=on,
        strategy="forward",
        tolerance=tolerance_ns,
    )
    both = pl.concat([before, after.drop(on)], how="horizontal")
    span = (pl.col("_t1") - pl.col("_t0")).cast(pl.Float64)
    w = pl.when(span > 0).then((pl.col(on) - pl.col("_t0")).cast(pl.Float64) / span).otherwise(0.0)
    return both.with_columns([(pl.col(c) + (pl.col(f"{c}__1") - pl.col(c)) * w).alias(c) for c in numeric]).drop(
        ["_t0", "_t1", *[f"{c}__1" for c in numeric]]
    )


def resample(
    frame: pl.DataFrame, rate_hz: float, strategy: str = "hold", tolerance_ns: int | None = None
) -> pl.DataFrame:
    """``frame`` on a fixed grid of ``rate_hz`` from its first to its last sample (see ``align``)."""
    if rate_hz <= 0 or frame.height == 0:
        raise AnalysisError(f"resampling needs a positive rate and samples, got {rate_hz} Hz and {frame.height} rows")
    t0, t1 = int(frame["log_time"].min()), int(frame["log_time"].max())  # type: ignore[arg-type]
    grid = pl.DataFrame({"log_time": np.arange(t0, t1 + 1, round(1e9 / rate_hz), dtype=np.int64)})
    return align(grid, frame, strategy, tolerance_ns)
