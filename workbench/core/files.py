"""Small file helpers shared by the stages: content hashes, atomic parquet, the campaign catalogue."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

_DIGESTS: dict[tuple[str, int, int, int], str] = {}


def sha256_of(path: str | Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks (remembered per path, size, mtime, inode)."""
    st = os.stat(path)
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
    if key in _DIGESTS:
        return _DIGESTS[key]
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    digest = h.hexdigest()
    if settled(st):
        if len(_DIGESTS) > 256:
            _DIGESTS.clear()
        _DIGESTS[key] = digest
    return digest


def settled(st: os.stat_result, age_s: float = 2.0) -> bool:
    """Whether a file was last written ``age_s`` ago or more: only then can a later rewrite not
    keep its size, inode and (coarse, per clock tick) modification time, so a memo keyed on them
    is safe."""
    import time  # noqa: PLC0415

    return time.time_ns() - st.st_mtime_ns > age_s * 1e9


CATALOG = "catalog.parquet"


def write_parquet_atomic(frame: Any, path: str | Path) -> Path:
    """Write a polars frame to ``path`` through a temporary name, renamed only on success."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        frame.write_parquet(tmp)
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
    return p


def merge_catalog(campaign: str | Path, rows: list[dict[str, Any]]) -> Path:
    """Add ``rows`` to ``campaign/catalog.parquet``: rows of the same run id are replaced, other
    rows kept (sweeps and ingests share one catalogue); written atomically, sorted by run id."""
    import polars as pl  # noqa: PLC0415 - only campaign writers need polars
    from filelock import FileLock  # noqa: PLC0415

    path = Path(campaign) / CATALOG
    path.parent.mkdir(parents=True, exist_ok=True)
    frame = (
        pl.DataFrame(rows, infer_schema_length=None)
        if rows
        else pl.DataFrame({"run_id": []}, schema={"run_id": pl.String})
    )
    # Read, merge and replace under one lock: two writers at once (two ingests, an ingest and a
    # sweep) each see the other's rows.
    with FileLock(str(path.with_name(f".{CATALOG}.lock")), timeout=600):
        if path.exists():
            old = pl.read_parquet(path)
            if "run_id" in old.columns and frame.height:
                old = old.filter(~pl.col("run_id").is_in(frame["run_id"].to_list()))
            frame = pl.concat([old, frame], how="diagonal_relaxed")
        return write_parquet_atomic(frame.sort("run_id"), path)


def recorded_digests(campaign: str | Path) -> dict[str, str]:
    """run_id -> the sha256 of its MCAP as the catalogue recorded it when the run was written."""
    import polars as pl  # noqa: PLC0415

    cat = Path(campaign) / CATALOG
    if not cat.exists():
        return {}
    df = pl.read_parquet(cat)
    if "mcap_sha256" not in df.columns:
        return {}
    return {r: d for r, d in zip(df["run_id"].to_list(), df["mcap_sha256"].to_list(), strict=True) if d}
