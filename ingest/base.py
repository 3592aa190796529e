"""What every ingester shares: the decoded source, quarantine, integrity checks, and the MCAP output.

An ingester turns one source file into a ``Source``: per contract topic, columns of flat field
names with ``log_time`` in int64 nanoseconds, plus every record it could not use, with the
reason. ``finish`` then screens the streams (non-finite values, duplicate and non-monotonic
times), writes the contract MCAP atomically, and builds the integrity report that is printed,
attached to the file as JSON, and summarised in the ``ingest`` metadata record.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench import __version__
from workbench.core.contract import ATTACHMENT_INTEGRITY, METADATA_INGEST, METADATA_RUN, TOPIC_BY_NAME
from workbench.core.errors import WorkbenchError
from workbench.core.logfile import LogWriter

MAX_EXAMPLES = 20  # quarantined records kept verbatim per topic and reason
GAP_FACTOR = 5.0
MAX_TIME_NS = (2**31 - 1) * 1_000_000_000  # builtin_interfaces/Time holds int32 seconds


class IngestError(WorkbenchError):
    """A source cannot be ingested at all (unknown format, unreadable, mapping wrong)."""


@dataclass
class Stream:
    """One topic decoded from a source: columns of equal length, ``log_time`` first."""

    topic: str
    msgtype: str
    columns: dict[str, Any]
    read: int = 0  # records of the source that were meant for this topic

    @property
    def n(self) -> int:
        return int(np.asarray(self.columns["log_time"]).size)


@dataclass
class Source:
    path: Path
    format: str
    streams: dict[str, Stream] = field(default_factory=dict)
    quarantine: list[tuple[str, str, str]] = field(default_factory=list)  # (topic, where, reason)
    notes: list[str] = field(default_factory=list)
    clock: str = "source"  # which clock the log times come from
    clock_offset_ns: int | None = None  # other clock minus this one, when a second clock exists

    def add(self, topic: str, columns: dict[str, Any], read: int | None = None, msgtype: str | None = None) -> None:
        spec = TOPIC_BY_NAME.get(topic)
        mt = msgtype or (spec.msgtype if spec else None)
        if mt is None:
            raise IngestError(f"{self.path}: topic {topic} is not in the contract; the mapping must give its type")
        n = int(np.asarray(columns["log_time"]).size)
        self.streams[topic] = Stream(topic, mt, columns, read if read is not None else n)

    def reject(self, topic: str, where: str, reason: str) -> None:
        self.quarantine.append((topic, where, reason))


def _select(columns: dict[str, Any], keep: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in columns.items():
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == keep.size:
            out[k] = v[keep]
        else:
            out[k] = v
    return out


def screen(src: Source) -> None:
    """Quarantine non-finite values (inf is a valid sonar range) and bad timestamps, in place."""
    for topic, st in list(src.streams.items()):
        t = np.asarray(st.columns["log_time"], dtype=np.int64)
        if t.size == 0:
            continue
        keep = np.ones(t.size, dtype=bool)
        # Times a ROS 2 stamp can hold (int32 seconds): anything else is a corrupt record.
        for name in ("log_time", "header.stamp"):
            col = st.columns.get(name)
            if isinstance(col, np.ndarray) and col.shape == t.shape and col.dtype.kind in "iu":
                out_of_range = np.asarray((col < 0) | (col >= MAX_TIME_NS))
                for i in np.nonzero(out_of_range & keep)[0].tolist():
                    src.reject(topic, f"record {i}", f"{name} out of range")
                keep &= ~out_of_range
        for name, col in st.columns.items():
            if (
                name == "log_time"
                or not isinstance(col, np.ndarray)
                or col.dtype.kind != "f"
                or col.shape[:1] != t.shape
            ):
                continue
            nonfinite = np.isnan(col) if name == "range" else ~np.isfinite(col)
            bad = np.asarray(nonfinite).reshape(t.size, -1).any(axis=1)
            for i in np.nonzero(bad & keep)[0][:MAX_EXAMPLES].tolist():
                src.reject(topic, f"record {i}", f"non-finite value in {name}")
            for _ in range(max(0, int((bad & keep).sum()) - MAX_EXAMPLES)):
                src.reject(topic, "", f"non-finite value in {name}")
            keep &= ~bad
        # Time must increase strictly: a repeat is a duplicate, a step back is out of order.
        last = None
        order_ok = np.ones(t.size, dtype=bool)
        tk = t[keep]
        idx = np.nonzero(keep)[0]
        if tk.size > 1 and (np.diff(tk) <= 0).any():
            for j, i in enumerate(idx.tolist()):
                ti = int(tk[j])
                if last is not None and ti == last:
                    order_ok[i] = False
                    src.reject(topic, f"record {i}", "duplicate timestamp")
                elif last is not None and ti < last:
                    order_ok[i] = False
                    src.reject(topic, f"record {i}", "timestamp goes backwards")
                else:
                    last = ti
        keep &= order_ok
        if not keep.all():
            st.columns = _select(st.columns, keep)


def _rates(t: np.ndarray) -> dict[str, float | int]:
    if t.size < 2:
        return {"rate_hz": 0.0, "jitter_ms": 0.0, "gaps": 0, "max_gap_s": 0.0}
    dt = np.diff(t).astype(np.float64) / 1e9
    med = float(np.median(dt))
    gaps = int((dt > GAP_FACTOR * med).sum()) if med > 0 else 0
    return {
        "rate_hz": round(1.0 / med, 3) if med > 0 else 0.0,
        "jitter_ms": round(float(np.std(dt)) * 1e3, 3),
        "gaps": gaps,
        "max_gap_s": round(float(dt.max()), 6),
    }


def report(src: Source, sha: str, written: dict[str, int]) -> dict[str, Any]:
    """The integrity report of one source (what was read, written, quarantined and why)."""
    by_topic: dict[str, Counter[str]] = {}
    examples: dict[str, list[dict[str, str]]] = {}
    for topic, where, reason in src.quarantine:
        by_topic.setdefault(topic, Counter())[reason] += 1
        ex = examples.setdefault(topic, [])
        if len(ex) < MAX_EXAMPLES and where:
            ex.append({"where": where, "reason": reason})
    topics = {}
    for topic in sorted(set(src.streams) | set(by_topic)):
        st = src.streams.get(topic)
        t = np.asarray(st.columns["log_time"], dtype=np.int64) if st else np.zeros(0, dtype=np.int64)
        q = sum(by_topic.get(topic, Counter()).values())
        topics[topic] = {
            "type": st.msgtype if st else "",
            "read": (st.read if st else 0),
            "written": written.get(topic, 0),
            "quarantined": q,
            "reasons": dict(by_topic.get(topic, Counter())),
            "examples": examples.get(topic, []),
            "first_ns": int(t[0]) if t.size else None,
            "last_ns": int(t[-1]) if t.size else None,
            **_rates(t),
        }
    return {
        "source_file": src.path.name,
        "sha256": sha,
        "format": src.format,
        "clock": src.clock,
        "clock_offset_s": None if src.clock_offset_ns is None else src.clock_offset_ns / 1e9,
        "topics": topics,
        "notes": src.notes,
        "records_read": sum(v["read"] for v in topics.values()),
        "records_written": sum(written.values()),
        "records_quarantined": len(src.quarantine),
    }


def balanced(rep: dict[str, Any]) -> bool:
    """Every record read was either written or quarantined."""
    return all(v["read"] == v["written"] + v["quarantined"] for v in rep["topics"].values())


def write_run(
    sources: list[tuple[Source, str]], out: Path, run_id: str, ingester_version: str, meta: dict[str, str] | None = None
) -> list[dict[str, Any]]:
    """Screen the sources of one run ((source, sha256) pairs), write them as one contract MCAP at
    ``out`` (atomically) and return one integrity report per source."""
    reports = []
    streams: dict[str, Stream] = {}
    for src, sha in sources:
        screen(src)
        written = {topic: st.n for topic, st in src.streams.items() if st.n}
        reports.append(report(src, sha, written))
        for topic, st in src.streams.items():
            if not st.n:
                continue
            if topic in streams:
                raise IngestError(f"{src.path}: topic {topic} also comes from another file of this run; map it once")
            streams[topic] = st
    if not streams:
        quarantined = sum(r["records_quarantined"] for r in reports)
        raise IngestError(f"{sources[0][0].path}: no usable records ({quarantined} quarantined); nothing written")
    meta = meta or {}
    with LogWriter(out) as w:
        for topic, st in streams.items():
            w.add_topic(topic, st.msgtype)
            cols = {k: v for k, v in st.columns.items() if k != "log_time"}
            w.write_columns(topic, np.asarray(st.columns["log_time"], dtype=np.int64), cols)
        times = [v["first_ns"] for r in reports for v in r["topics"].values() if v["first_ns"] is not None]
        read = sum(r["records_read"] for r in reports)
        wrote = sum(r["records_written"] for r in reports)
        quar = sum(r["records_quarantined"] for r in reports)
        w.add_metadata(
            METADATA_RUN,
            {
                "run_id": run_id,
                "source": "field",
                "scenario": meta.get("scenario", ""),
                "condition": meta.get("condition", ""),
                "slope_kind": meta.get("slope_kind", ""),
                "slope_deg": meta.get("slope_deg", ""),
                "seed": "",
                "vehicle_config_hash": "",
                "software_version": __version__,
                "start_ns": str(min(times)) if times else "",
            },
        )
        w.add_metadata(
            METADATA_INGEST,
            {
                "source_file": ", ".join(src.path.name for src, _ in sources),
                "sha256": ", ".join(sha for _, sha in sources),
                "format": ", ".join(sorted({src.format for src, _ in sources})),
                "ingester_version": ingester_version,
                "integrity_summary": f"{read} read, {wrote} written, {quar} quarantined",
            },
        )
        w.add_attachment(ATTACHMENT_INTEGRITY, json.dumps(reports, indent=1, default=_json_default).encode())
    return reports


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return str(o)
