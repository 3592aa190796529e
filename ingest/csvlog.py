"""Generic CSV / TSV logs, read through a mapping (see ``ingest.mapping``).

Text is decoded by what it is: a UTF-8 or UTF-16 byte-order mark, UTF-16 without one, UTF-8,
else latin-1 (said in the report). Every physical line is a record: a line longer than the csv
module's field limit is one quarantined record, and a stray quote that makes the csv module
swallow the lines after it is undone (the swallowed lines are parsed one by one, so only the
line with the quote is quarantined). Every column the mapping does not use is kept in the source
stream ``/csv/<file stem>`` under its own name. Without a mapping, the error shows the header it
read and names the closest shipped mapping.
"""

from __future__ import annotations

import codecs
import csv
import re
import tomllib
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import IngestError, Source, file_bytes
from ingest.mapping import Mapping, apply, parse_mapping, parse_times
from ingest.select import mount_and_orient
from workbench.core import cdr

NAME = "csv"
MAX_LINE = 131072  # the csv module's default field limit: a longer line is garbage, not a record
MAPPINGS_DIR = Path(__file__).with_name("mappings")


def decode_text(raw: bytes) -> tuple[str, str]:
    """(text, encoding) of a text file's bytes."""
    if raw.startswith(codecs.BOM_UTF8):
        return raw[3:].decode("utf-8", errors="replace"), "utf-8 (with BOM)"
    if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        return raw.decode("utf-16", errors="replace"), "utf-16 (with BOM)"
    head = raw[:4096]
    if len(head) >= 4 and head.count(b"\x00") >= len(head) // 3:
        le = head[1::2].count(0) > head[0::2].count(0)
        return raw.decode("utf-16-le" if le else "utf-16-be", errors="replace"), "utf-16 (no BOM)"
    try:
        return raw.decode("utf-8"), "utf-8"
    except UnicodeDecodeError:
        return raw.decode("latin-1"), "latin-1 (not valid UTF-8)"


def sniff(head: bytes) -> bool:
    """Text that looks like delimited records (UTF-8, UTF-16 or latin-1)."""
    if not head:
        return False
    text, enc = decode_text(head[:4096])
    if "\x00" in text or (
        enc.startswith("latin-1") and sum(not (c.isprintable() or c.isspace()) for c in text) > len(text) // 20
    ):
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


def header_of(path: Path) -> list[str]:
    """The first non-empty line of a CSV file, split by its delimiter (comma, tab or semicolon)."""
    with open(path, "rb") as f:
        text, _ = decode_text(f.read(8192))
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    delim = max((",", "\t", ";"), key=first.count)
    return next(csv.reader([first[:2000]], delimiter=delim), [])


def closest_mapping(header: list[str]) -> tuple[str, float] | None:
    """The shipped mapping whose columns best match a header (name, share of its columns found)."""
    best: tuple[str, float] | None = None
    names = set(_names(header))
    for m in sorted(MAPPINGS_DIR.glob("*.toml")):
        try:
            table = tomllib.loads(m.read_text())
        except tomllib.TOMLDecodeError:
            continue
        if table.get("format") != "csv":
            continue

        try:
            need = parse_mapping(table, str(m)).columns_needed()
        except IngestError:
            continue
        share = len(need & names) / max(1, len(need))
        if best is None or share > best[1]:
            best = (m.name, share)
    return best


def _split(text: str, delim: str) -> tuple[list[tuple[int, list[str] | None, str]], int]:
    """Records, one per non-empty physical line: (line number, fields or None, why not)."""
    lines = text.splitlines()
    csv.field_size_limit(MAX_LINE)
    out: list[tuple[int, list[str] | None, str]] = []
    keep: list[tuple[int, str]] = []
    for i, ln in enumerate(lines):
        if not ln.strip():
            continue
        if len(ln) >= MAX_LINE:
            out.append((i + 1, None, f"line longer than {MAX_LINE} characters"))
        else:
            keep.append((i + 1, ln))
    reader = csv.reader((ln for _, ln in keep), delimiter=delim)
    used = 0
    while used < len(keep):
        start = reader.line_num
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as err:
            out.append((keep[used][0], None, f"not parsable as CSV ({err})"))
            used = reader.line_num
            continue
        span = reader.line_num - start
        if span == 1:
            out.append((keep[used][0], row, ""))
        else:
            # A quote left open swallowed the lines after it: parse each of them on its own.
            for j in range(used, used + span):
                parts = next(csv.reader([keep[j][1]], delimiter=delim))
                out.append((keep[j][0], parts, ""))
        used += span
    out.sort(key=lambda r: r[0])
    return out, len(lines)


def read(path: Path, mapping: Mapping | None, opts: Any = None) -> Source:
    raw = file_bytes(path, empty_ok=True)  # a file of blanks is empty too: checked as text below
    text, encoding = decode_text(raw)
    if not text.strip():
        raise IngestError(f"{path}: empty file, nothing to ingest")
    first = next(ln for ln in text.splitlines() if ln.strip())
    if mapping is None:
        delim = max((",", "\t", ";"), key=first.count)
        header = next(csv.reader([first[:2000]], delimiter=delim))
        near = closest_mapping(header)
        hint = (
            f"; the closest shipped mapping is ingest/mappings/{near[0]} ({near[1]:.0%} of its columns found)"
            if near and near[1] > 0
            else ""
        )
        shown = ", ".join(h.strip() for h in header[:12]) + (", ..." if len(header) > 12 else "")
        raise IngestError(
            f"{path}: a CSV needs a mapping (--mapping FILE); its header reads: {shown}{hint}; "
            "write one from the commented template at the top of ingest/mapping.py"
        )
    delim = mapping.delimiter or max((",", "\t", ";"), key=first.count)
    src = Source(path, NAME)
    if encoding != "utf-8":
        src.notes.append(f"text decoded as {encoding}")
    records, n_lines = _split(text, delim)
    if mapping.header:
        if not records or records[0][1] is None:
            raise IngestError(f"{path}: no readable header line")
        names = _names(records[0][1])
        body = records[1:]
    else:
        width = Counter(len(r[1]) for r in records[:50] if r[1] is not None).most_common(1)
        names = [str(i) for i in range(width[0][0] if width else 0)]
        body = records
    index = {n: i for i, n in enumerate(names)}
    missing = sorted(c for c in mapping.columns_needed() if c not in index)
    if missing:
        raise IngestError(
            f"{path}: the mapping names column '{missing[0]}', which the file does not have (columns: {', '.join(names[:30])})"
        )
    n = len(body)
    row_ok = np.array([r[1] is not None and len(r[1]) == len(names) for r in body], dtype=bool)
    why = [r[2] or ("malformed line (wrong number of fields)" if r[1] is not None else "") for r in body]
    cells = [r[1] if ok and r[1] is not None else [""] * len(names) for r, ok in zip(body, row_ok, strict=True)]
    table = {c: [row[index[c]] for row in cells] for c in names}
    lines = [r[0] for r in body]
    apply(mapping, table, src, n, row_ok, reasons=why, lines=lines)
    unmapped = [c for c in names if c not in mapping.columns_needed() and c]
    if unmapped:
        _keep_unmapped(src, mapping, table, unmapped, n, row_ok, why, lines)
    bad = int((~row_ok).sum())
    if bad:
        src.notes.append(f"{bad} malformed lines, first at line {lines[int(np.argmin(row_ok))]}")
    src.damage.bytes_total = src.damage.bytes_scanned = len(raw)
    src.damage.records_scanned = n
    if mapping.header:
        src.notes.append(f"{n} records in {n_lines} lines (1 header line)")
    stream = src.streams.get("/imu")
    if stream is not None:
        mount_and_orient(src, stream.columns, opts)
    return src


def _field_name(col: str, used: set[str]) -> str:
    name = re.sub(r"[^A-Za-z0-9]+", "_", col).strip("_").lower() or "column"
    if not name[0].isalpha():
        name = f"c_{name}"
    while name in used:
        name += "_"
    used.add(name)
    return name


def _keep_unmapped(
    src: Source,
    mapping: Mapping,
    table: dict[str, list[str]],
    columns: list[str],
    n: int,
    row_ok: np.ndarray,
    why: list[str],
    lines: list[int],
) -> None:
    """The columns the mapping does not use, as one source stream of float64 or string fields."""
    if mapping.period_s is not None:
        t = mapping.start_ns + np.arange(n, dtype=np.int64) * round(mapping.period_s * 1e9)
        t_ok = np.ones(n, dtype=bool)
    else:
        assert mapping.time_column is not None
        t, t_ok = parse_times(table[mapping.time_column], mapping.time_unit)
    ok = row_ok & t_ok
    used: set[str] = set()
    fields: list[tuple[str, str]] = []
    cols: dict[str, Any] = {"log_time": t[ok]}
    for c in columns:
        vals = [v for v, k in zip(table[c], ok.tolist(), strict=True) if k]
        fname = _field_name(c, used)
        try:
            cols[fname] = np.array([float(v) if v.strip() else np.nan for v in vals], dtype=np.float64)
            fields.append(("float64", fname))
        except ValueError:
            arr = np.empty(len(vals), dtype=object)
            arr[:] = [v.strip() for v in vals]
            cols[fname] = arr
            fields.append(("string", fname))
    stem = re.sub(r"[^A-Za-z0-9]+", "_", src.path.stem).strip("_") or "csv"
    msgtype = f"csv_msgs/msg/{''.join(p[:1].upper() + p[1:] for p in stem.split('_') if p) or 'Columns'}"
    cdr.define(msgtype, fields)
    topic = f"/csv/{stem}"
    src.add(
        topic,
        cols,
        read=n,
        msgtype=msgtype,
        source=f"{len(columns)} columns the mapping does not use",
        kind="source",
        time_base=src.clock,
    )
    for i in np.nonzero(~ok)[0].tolist()[:2000]:
        src.reject(topic, f"line {lines[i]}", why[i] or "unreadable timestamp")
    for _ in range(max(0, int((~ok).sum()) - 2000)):
        src.reject(topic, "", "unusable record")
