"""Generic CSV / TSV logs, read through a mapping (see ``ingest.mapping``)."""

from __future__ import annotations

import csv
import io
from collections import Counter
from pathlib import Path

import numpy as np

from ingest.base import IngestError, Source
from ingest.mapping import Mapping, apply

NAME = "csv"
MAX_LINE = 1 << 20  # a line longer than this is garbage, not a record


def sniff(head: bytes) -> bool:
    """Text that looks like delimited records."""
    if not head or b"\x00" in head[:4096]:
        return False
    try:
        text = head[:4096].decode("utf-8")
    except UnicodeDecodeError:
        return False
    lines = [ln for ln in text.splitlines()[:5] if ln.strip()]
    return bool(lines) and any(d in lines[0] for d in (",", "\t", ";"))


def _names(header: list[str]) -> list[str]:
    """Column names, repeats numbered: x, x#2, x#3 (the first keeps its plain name)."""
    seen: Counter[str] = Counter()
    out = []
    for h in header:
        h = h.strip()
        seen[h] += 1
        out.append(h if seen[h] == 1 else f"{h}#{seen[h]}")
    return out


def read(path: Path, mapping: Mapping | None) -> Source:
    if mapping is None:
        raise IngestError(f"{path}: a CSV needs a mapping (--mapping FILE, or a shipped one whose 'source' matches)")
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise IngestError(f"{path}: cannot read ({err.strerror})") from err
    text = raw.decode("utf-8", errors="replace")
    if not text.strip():
        raise IngestError(f"{path}: empty file, nothing to ingest")
    delim = mapping.delimiter
    if delim is None:
        first = text.splitlines()[0]
        delim = max((",", "\t", ";"), key=first.count)
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delim)
    src = Source(path, NAME)
    try:
        rows = list(reader)
    except csv.Error as err:
        raise IngestError(f"{path}: not a readable CSV ({err})") from err
    if mapping.header:
        if not rows:
            raise IngestError(f"{path}: no header line")
        names = _names(rows[0])
        body = rows[1:]
        first_line = 2
    else:
        width = max((len(r) for r in rows[:50] if r), default=0)
        names = [str(i) for i in range(width)]
        body = rows
        first_line = 1
    index = {n: i for i, n in enumerate(names)}
    missing = sorted(c for c in mapping.columns_needed() if c not in index)
    if missing:
        raise IngestError(
            f"{path}: the mapping names column '{missing[0]}', which the file does not have (columns: {', '.join(names[:30])})"
        )
    body = [r for r in body if any(cell.strip() for cell in r)]
    n = len(body)
    row_ok = np.array([len(r) == len(names) and sum(len(c) for c in r) < MAX_LINE for r in body], dtype=bool)
    table = {
        c: [r[index[c]] if ok else "" for r, ok in zip(body, row_ok, strict=True)] for c in mapping.columns_needed()
    }
    apply(mapping, table, src, n, row_ok)
    if not row_ok.all():
        src.notes.append(
            f"{int((~row_ok).sum())} malformed lines (wrong number of fields), first at line {first_line + int(np.argmin(row_ok))}"
        )
    return src
