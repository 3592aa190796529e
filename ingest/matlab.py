"""MATLAB / Simulink ``.mat`` exports (v4-v7, through scipy), read through a mapping like a CSV.

Variables become columns: a vector ``v`` is column ``v``; a matrix's columns are ``m#1``,
``m#2``..; a Simulink "structure with time" ``s`` gives ``s.time`` and ``s.values#k``; a struct's
numeric fields ``s.f``. MATLAB v7.3 files are HDF5: save with ``-v7`` (or as a struct with time).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import IngestError, Source
from ingest.mapping import Mapping, apply
from workbench.core import cdr

NAME = "mat"
MAGIC = b"MATLAB 5.0 MAT-file"


def sniff(head: bytes) -> bool:
    return head.startswith(MAGIC)


def _columns(name: str, value: Any, out: dict[str, np.ndarray]) -> None:
    if hasattr(value, "_fieldnames"):
        for f in value._fieldnames:
            sub = getattr(value, f)
            if f == "signals" and hasattr(sub, "_fieldnames") and "values" in sub._fieldnames:
                _columns(f"{name}.values", sub.values, out)
            else:
                _columns(f"{name}.{f}", sub, out)
        return
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf" or arr.size == 0:
        return
    if arr.ndim == 1 or (arr.ndim == 2 and 1 in arr.shape):
        out[name] = arr.reshape(-1).astype(np.float64)
    elif arr.ndim == 2:
        for k in range(arr.shape[1]):
            out[f"{name}#{k + 1}"] = arr[:, k].astype(np.float64)


def read(path: Path, mapping: Mapping | None, opts: Any = None) -> Source:
    from scipy.io import loadmat  # noqa: PLC0415

    if mapping is None:
        raise IngestError(f"{path}: a .mat export needs a mapping (--mapping FILE) naming its signals")
    try:
        data = loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except NotImplementedError as err:
        raise IngestError(f"{path}: MATLAB v7.3 (HDF5) files are not supported; save with -v7") from err
    except Exception as err:  # scipy raises many kinds on damaged files
        raise IngestError(f"{path}: not a readable .mat file ({type(err).__name__}: {err})") from err
    cols: dict[str, np.ndarray] = {}
    for name, value in data.items():
        if not name.startswith("__"):
            _columns(name, value, cols)
    missing = sorted(c for c in mapping.columns_needed() if c not in cols)
    if missing:
        raise IngestError(
            f"{path}: the mapping names signal '{missing[0]}', which the file does not have (signals: {', '.join(sorted(cols)[:30])})"
        )
    lengths = {len(cols[c]) for c in mapping.columns_needed()}
    if len(lengths) != 1:
        raise IngestError(
            f"{path}: the mapped signals have different lengths {sorted(lengths)}; map signals of one rate per file"
        )
    n = lengths.pop()
    src = Source(path, NAME)
    table: dict[str, Any] = {c: cols[c] for c in mapping.columns_needed()}
    apply(mapping, table, src, n, np.ones(n, dtype=bool))
    _keep_unmapped(src, mapping, cols, n)
    return src


def _keep_unmapped(src: Source, mapping: Mapping, cols: dict[str, np.ndarray], n: int) -> None:
    """Signals the mapping does not name: those of the mapped signals' length become one source
    stream ``/mat/<file stem>`` on the same clock; others are listed with the reason."""
    rest = sorted(c for c in cols if c not in mapping.columns_needed())
    same = [c for c in rest if cols[c].size == n]
    for c in rest:
        if cols[c].size != n:
            src.not_written.append(
                {
                    "source": c,
                    "type": "",
                    "reason": f"{cols[c].size} samples, not the {n} of the mapped signals (another rate)",
                }
            )
    stream = next(iter(src.streams.values()), None)
    if not same or stream is None:
        return
    used: set[str] = set()
    fields, out = [], {"log_time": stream.columns["log_time"]}
    keep = n == stream.n
    if not keep:
        src.notes.append(f"{len(same)} unmapped signals not kept: rows of the mapped signals were quarantined")
        for c in same:
            src.not_written.append({"source": c, "type": "", "reason": "rows were quarantined on the mapped clock"})
        return
    for c in same:
        name = re.sub(r"[^A-Za-z0-9]+", "_", c).strip("_").lower() or "signal"
        name = name if name[0].isalpha() else f"s_{name}"
        while name in used:
            name += "_"
        used.add(name)
        fields.append(("float64", name))
        out[name] = cols[c]
    stem = re.sub(r"[^A-Za-z0-9]+", "_", path_stem(src)).strip("_") or "mat"
    msgtype = f"mat_msgs/msg/{''.join(p[:1].upper() + p[1:] for p in stem.split('_') if p) or 'Signals'}"
    cdr.define(msgtype, fields)
    src.add(
        f"/mat/{stem}",
        out,
        read=n,
        msgtype=msgtype,
        source=f"{len(same)} signals the mapping does not use",
        kind="source",
    )


def path_stem(src: Source) -> str:
    return src.path.stem
