"""What every ingester shares: the decoded source, its damage, time bases, screening, the
integrity report, and the MCAP output.

An ingester turns one source file into a ``Source`` holding two kinds of streams:

- *source streams*: every stream the file holds, under its own name (a bag's topics, a ULog's
  uORB topics, a DataFlash log's message types, a CSV's unmapped columns), as ``RawStream``
  (encoded payloads with their schema, kept byte for byte) or as ``Stream`` (columns of a message
  type generated from the file's own format definitions);
- *contract streams* (``Stream``): the log contract's topics (/imu, /sonar/*, /tracks/*, /odom,
  /gps, /cmd_vel, /tf), each fed by one named source stream.

``Damage`` counts what the reader scanned (bytes, records), skipped (byte ranges, with the records
they are estimated to have held) and whether the file ends mid-record; counts come from the
file's own framing, not from what a parser returned. ``write_run`` screens every stream (one
outlying or repeated time quarantines that record only), writes the MCAP atomically and returns
the integrity report that is printed, attached as JSON and summarised in metadata.
"""

from __future__ import annotations

import bisect
import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ingest.imu import ACCEL_CONVENTIONS
from workbench import __version__
from workbench.core import cdr
from workbench.core.contract import (
    ANALYSIS_NEEDS,
    ATTACHMENT_INTEGRITY,
    METADATA_INGEST,
    METADATA_RUN,
    TOPIC_BY_NAME,
    analyses_missing,
)
from workbench.core.errors import WorkbenchError
from workbench.core.logfile import LogWriter
from workbench.core.payloads import Payloads
from workbench.core.plausibility import TopicSpan, span_warnings
from workbench.core.rotations import matrix_from_rpy

MAX_EXAMPLES = 20  # quarantined records kept verbatim per topic and reason
GAP_FACTOR = 5.0
MAX_TIME_NS = (2**31 - 1) * 1_000_000_000  # builtin_interfaces/Time holds int32 seconds
SOURCE_PREFIX = "/source"  # where a source stream goes when its own name is a contract topic's
# What a log can say of the vehicle it comes from (``Source.vehicle``). Two logs that give one of
# these with different values come from different vehicles (``ingest.testday`` never joins them).
MAVLINK_ID = "MAVLink system id"  # SYSID_THISMAV (ArduPilot), MAV_SYS_ID (PX4)
FC_UUID = "flight controller uuid"  # PX4's sys_uuid
FC_BOARD = "flight controller board"  # PX4's ver_hw
ROS_NAMESPACE = "ROS namespace"  # the prefix every frame id (tf_prefix) or every topic of a bag shares
VEHICLE_IDS = (MAVLINK_ID, FC_UUID, FC_BOARD, ROS_NAMESPACE)
GLOBAL_TOPICS = frozenset(
    {"tf", "tf_static", "rosout", "rosout_agg", "parameter_events", "clock", "diagnostics", "robot_description"}
)
# First names of topics and frames that name a sensor, a driver or a frame, never a vehicle.
NOT_A_NAMESPACE = frozenset(
    {
        "imu", "gps", "gnss", "fix", "odom", "odometry", "cmd_vel", "scan", "joint_states", "camera",
        "mavros", "tracks", "sonar", "battery", "sensor", "sensors", "map", "world", "earth", "utm",
        "base_link", "base_footprint", "velodyne", "lidar", "tf", "navsat", "ekf", "stability",
    }
)  # fmt: skip


def ros_namespace(topics: list[str], frames: list[str]) -> str | None:
    """The vehicle's namespace in a ROS log: the first name every frame id shares
    (``robot1/base_link``, ``robot1/imu_link``: a tf prefix), else the one every topic of two or
    more shares (``/robot1/imu``, ``/robot1/odom``); None where there is none (one robot, names
    without a prefix, or a prefix that names a sensor or a driver)."""

    def shared(names: list[str], least: int) -> str | None:
        parts = [[x for x in n.split("/") if x] for n in names]
        parts = [p for p in parts if p and p[0] not in GLOBAL_TOPICS]
        if len(parts) < least or any(len(p) < 2 for p in parts):
            return None
        first = {p[0] for p in parts}
        ns = first.pop() if len(first) == 1 else None
        return ns if ns is not None and ns.lower() not in NOT_A_NAMESPACE else None

    named = [f for f in frames if f and f.strip("/").lower() not in NOT_A_NAMESPACE]
    return shared(named, 1) or shared(topics, 2)


class IngestError(WorkbenchError):
    """A source cannot be ingested at all (unknown format, unreadable, mapping wrong)."""


def inside_folder(folder: Path, name: str, what: str, mf: Path, whose: str = "the manifest's folder") -> Path:
    """``folder/name`` if it resolves (symlinks included) inside ``folder``, else an error naming
    ``mf`` (the file that named it) and ``whose`` folder it must stay in."""
    if not isinstance(name, str) or not name or "\0" in name or Path(name).is_absolute():
        raise IngestError(
            f"{mf}: {what} {name!r} must be a path relative to {whose}"
            + (" (it holds a NUL byte)" if isinstance(name, str) and "\0" in name else "")
        )
    try:
        p = (folder / name).resolve()
    except (OSError, RuntimeError) as err:  # a symlink loop
        raise IngestError(f"{mf}: {what} {name!r} cannot be resolved ({err}): a symlink loop?") from err
    if not p.is_relative_to(folder.resolve()):
        raise IngestError(f"{mf}: {what} {name!r} leads outside {whose}; only files inside it are read")
    return p


@dataclass(frozen=True)
class ReadOptions:
    """What a user says about a whole ingest: which source stream feeds which contract topic
    (``--topic /imu=/imu/data_raw``), and how the IMU is mounted (``--imu-mount``)."""

    topics: dict[str, str] = field(default_factory=dict)  # contract topic -> source stream
    imu_mount: str | None = None  # auto (default) | none | "R,P,Y" degrees
    accel_convention: str | None = None  # auto (default) | specific-force | gravity

    def check(self) -> None:
        for contract in self.topics:
            if contract not in TOPIC_BY_NAME:
                raise IngestError(
                    f" {contract}=...: {contract} is not a contract topic (known: {', '.join(sorted(TOPIC_BY_NAME))})",
                    param="topic",
                )
        parse_mount(self.imu_mount)
        parse_accel(self.accel_convention)


def parse_mount(text: str | None) -> tuple[str, np.ndarray | None]:
    """``auto`` | ``none`` | ``R,P,Y`` (degrees: the sensor's roll, pitch, yaw in base_link)."""
    if text is None or text == "auto":
        return "auto", None
    if text == "none":
        return "none", None
    try:
        r, p, y = (math.radians(float(x)) for x in text.split(","))
    except ValueError as err:
        raise IngestError(f" {text!r}: use auto, none or R,P,Y in degrees (e.g. 0,0,90)", param="imu_mount") from err
    return "given", matrix_from_rpy(r, p, y)


def parse_accel(text: str | None) -> str:
    """``auto`` | ``specific-force`` | ``gravity`` (the driver reports gravity: specific force = -reading)."""
    value = text or "auto"
    if value not in ACCEL_CONVENTIONS:
        raise IngestError(
            f" {text!r}: use auto, specific-force (REP-145: +g on z at rest, level) or gravity "
            "(the driver reports gravity: -g on z at rest, level)",
            param="accel_convention",
        )
    return value


@dataclass
class Damage:
    """What a reader found while walking a file's own framing."""

    bytes_total: int = 0
    bytes_scanned: int = 0
    records_scanned: int = 0  # records the framing walk found (complete ones)
    skipped: list[dict[str, Any]] = field(default_factory=list)  # {start, end, bytes, why, estimated_records}
    records_lost_estimated: int | None = 0
    estimate_basis: str | None = None
    truncated: str | None = None  # where and how the file ends mid-record
    notes: list[str] = field(default_factory=list)

    def skip(self, start: int, end: int, why: str) -> None:
        self.skipped.append({"start": start, "end": end, "bytes": end - start, "why": why, "estimated_records": None})

    @property
    def clean(self) -> bool:
        return not self.skipped and self.truncated is None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Stream:
    """One topic of the output as columns of equal length (``log_time`` first, int64 ns; an
    optional ``publish_time`` column keeps the other clock)."""

    topic: str
    msgtype: str
    columns: dict[str, Any]
    read: int = 0  # records of the source that were meant for this topic
    source: str = ""  # the source stream it comes from (the file's own name for it)
    kind: str = "contract"  # contract | source
    time_base: str = ""
    stamp_offset_ns: int | None = None
    payloads: Sequence[bytes] | None = None  # the source's own encoded messages, one per row (written as they are)

    @property
    def n(self) -> int:
        return int(np.asarray(self.columns["log_time"]).size)


@dataclass
class RawStream:
    """A source stream kept byte for byte: payloads (CDR unless ``encoding`` says otherwise)."""

    topic: str
    msgtype: str  # "" when no definition exists anywhere
    schema: str  # ros2msg text, "" with msgtype ""
    log_time: np.ndarray
    publish_time: np.ndarray
    payloads: Sequence[bytes]  # Payloads where packed
    read: int
    source: str
    time_base: str = "receive time"
    stamp_offset_ns: int | None = None
    encoding: str = "cdr"
    reason: str = ""  # why it is raw bytes without a schema
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.log_time.size)


@dataclass
class Source:
    path: Path
    format: str
    streams: dict[str, Stream] = field(default_factory=dict)
    raw: dict[str, RawStream] = field(default_factory=dict)
    quarantine: list[tuple[str, str, str]] = field(default_factory=list)  # (topic, where, reason)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # physically implausible findings (also in doctor)
    derived: dict[str, tuple[str, ...]] = field(default_factory=dict)  # topic -> column prefixes the ingest computed
    clock: str = "source"  # which clock the log times come from
    clock_offset_ns: int | None = None  # other clock minus this one, when a second clock exists
    damage: Damage = field(default_factory=Damage)
    choices: list[dict[str, Any]] = field(default_factory=list)  # contract topic -> source chosen, and why
    not_written: list[dict[str, str]] = field(default_factory=list)  # source streams left out, and why
    mounting: dict[str, Any] | None = None
    time_problems: dict[str, dict[str, Any]] = field(default_factory=dict)  # source stream -> repeats, steps back
    static_tf: tuple[Any, ...] = ()  # sensor frames from the mapping (written as /tf_static)
    vehicle: dict[str, str] = field(default_factory=dict)  # what the log says of its vehicle (``VEHICLE_IDS``)

    def add(
        self,
        topic: str,
        columns: dict[str, Any],
        read: int | None = None,
        msgtype: str | None = None,
        *,
        source: str = "",
        kind: str = "contract",
        time_base: str = "",
    ) -> Stream:
        spec = TOPIC_BY_NAME.get(topic)
        mt = msgtype or (spec.msgtype if spec else None)
        if mt is None:
            raise IngestError(f"{self.path}: topic {topic} is not in the contract; the mapping must give its type")
        n = int(np.asarray(columns["log_time"]).size)
        st = Stream(topic, mt, columns, read if read is not None else n, source or topic, kind, time_base or self.clock)
        self.streams[topic] = st
        return st

    def add_raw(self, raw: RawStream) -> None:
        self.raw[raw.topic] = raw

    def reject(self, topic: str, where: str, reason: str) -> None:
        self.quarantine.append((topic, where, reason))

    def source_topic(self, name: str) -> str:
        """The output topic of a source stream named ``name``: its own name, made a topic, unless a
        contract topic of another meaning has it (then under /source)."""
        topic = name if name.startswith("/") else "/" + name
        return SOURCE_PREFIX + topic if topic in TOPIC_BY_NAME else topic


# ============================================================================== time bases


def time_base(receive: np.ndarray, stamps: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, str, int | None]:
    """(log_time, publish_time, description, stamp offset) of a stream.

    Header stamps are the time base when they are sane: non-decreasing (but for a few records) and
    inside the recording's span once one constant offset (their median distance to the receive
    clock) is removed; log times are then the stamps minus that offset, so every stream stays on
    the receive clock, and the receive times are kept as publish times. Otherwise the receive
    times are the log times and the stamps (where set) the publish times.
    """
    receive = np.asarray(receive, dtype=np.int64)
    if stamps is None or not receive.size:
        return receive, receive, "receive time (no header stamps)", None
    stamps = np.asarray(stamps, dtype=np.int64)
    set_ = stamps > 0
    if not set_.any():
        return receive, receive, "receive time (header stamps are zero)", None
    offset = int(np.median(stamps[set_] - receive[set_]))
    shifted = stamps - offset
    span = int(receive.max() - receive.min())
    tol = max(1_000_000_000, span // 20)
    inside = (shifted >= receive.min() - tol) & (shifted <= receive.max() + tol) & set_
    steps = np.diff(shifted[inside])
    sane = (
        inside.mean() >= 0.99
        and (steps.size == 0 or (steps >= 0).mean() >= 0.99)
        and _distinct(shifted[inside], steps) >= 0.9 * inside.sum()
    )
    if sane:
        return (
            np.where(set_, shifted, receive),
            receive,
            "header stamps (their offset to the receive clock removed)",
            offset,
        )
    why = "outside the recording" if inside.mean() < 0.99 else "not increasing"
    return receive, np.where(set_, stamps, receive), f"receive time (header stamps {why})", offset


def _distinct(t: np.ndarray, steps: np.ndarray) -> int:
    """How many distinct values ``t`` holds (``steps``: its differences): counted from the steps
    where it never decreases, else after a merge sort, which takes stamps that run in order for
    long stretches in about one pass (``np.unique`` hashes an hour of 1 kHz stamps in 0.9 s)."""
    if not t.size:
        return 0
    if not bool((steps >= 0).all()):
        steps = np.diff(np.sort(t, kind="stable"))
    return 1 + int(np.count_nonzero(steps))


# ============================================================================== screening


def order_screen(t: np.ndarray, same: Any = None) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """Keep the longest non-decreasing run of times; every other record is quarantined as a
    duplicate (its time is kept already), an outlier ahead (a single time far ahead of the rest
    costs that record only) or a step back. Records that share one time are kept unless
    ``same(i, j)`` says record i repeats record j's content (a true duplicate): several distinct
    transforms of one /tf burst arrive with one receive time."""
    n = t.size
    steps = np.diff(t)
    if n < 2 or bool((steps > 0).all()):
        return np.ones(n, dtype=bool), []
    keep = np.zeros(n, dtype=bool)
    if bool((steps >= 0).all()):
        keep[:] = True
    else:
        tails: list[int] = []  # smallest tail value of a non-decreasing run of each length
        tails_idx: list[int] = []
        prev = np.full(n, -1, dtype=np.int64)
        for i, v in enumerate(t.tolist()):
            k = bisect.bisect_right(tails, v)
            if k == len(tails):
                tails.append(v)
                tails_idx.append(i)
            else:
                tails[k] = v
                tails_idx[k] = i
            prev[i] = tails_idx[k - 1] if k > 0 else -1
        i = tails_idx[-1]
        while i >= 0:
            keep[i] = True
            i = int(prev[i])
    values = t.tolist()
    out: list[tuple[int, str]] = []
    # equal times among the kept: a repeat of the same content is a duplicate, distinct content stays
    dup: set[int] = set()
    group: list[int] = []
    for i in np.nonzero(keep)[0].tolist():
        if group and values[group[0]] != values[i]:
            group = []
        if group and (same is None or any(same(i, k) for k in group)):
            keep[i] = False
            dup.add(i)
            out.append((i, "duplicate timestamp"))
        else:
            group.append(i)
    kept_times = set(t[keep].tolist())
    kept_idx = np.nonzero(keep)[0]
    for i in np.nonzero(~keep)[0].tolist():
        if i in dup:
            continue
        v = values[i]
        if v in kept_times:
            out.append((i, "duplicate timestamp"))
            continue
        k = int(np.searchsorted(kept_idx, i))
        before = values[kept_idx[k - 1]] if k > 0 else None
        if before is not None and v < before:
            out.append((i, "timestamp goes backwards"))
        else:
            out.append((i, "outlying timestamp (ahead of the records after it)"))
    out.sort()
    return keep, out


def row_equality(columns: dict[str, Any], payloads: Sequence[bytes] | None, derived: tuple[str, ...] = ()) -> Any:
    """``same(i, j)``: whether rows i and j of a stream hold the same content (every column but the
    log and publish times and those the ingest ``derived`` itself, by prefix, such as an estimated
    orientation; the encoded payloads where a stream has them)."""
    if payloads is not None:
        return lambda i, j: payloads[i] == payloads[j]
    cols = [
        v
        for k, v in columns.items()
        if k not in ("log_time", "publish_time") and not k.startswith(derived or ("\0",)) and isinstance(v, np.ndarray)
    ]
    n = int(np.asarray(columns["log_time"]).size)
    cols = [c for c in cols if c.shape[:1] == (n,)]

    def same(i: int, j: int) -> bool:
        for c in cols:
            a, b = c[i], c[j]
            if isinstance(a, np.ndarray):
                if a.shape != b.shape or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                    return False
            elif not (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))):
                return False
        return True

    return same


def _select(columns: dict[str, Any], keep: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in columns.items():
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == keep.size:
            # a value broadcast to every row (``cdr.Target``'s constant arrays) stays one row
            out[k] = np.broadcast_to(v[0], (int(keep.sum()), *v.shape[1:])) if v.strides[0] == 0 and v.size else v[keep]
        else:
            out[k] = v
    return out


def _reject_many(src: Source, topic: str, idx: list[int], reason: str) -> None:
    for i in idx[:MAX_EXAMPLES]:
        src.reject(topic, f"record {i}", reason)
    for _ in range(max(0, len(idx) - MAX_EXAMPLES)):
        src.reject(topic, "", reason)


def _time_checks(
    src: Source, topic: str, t: np.ndarray, stamps: np.ndarray | None, order: bool = True, same: Any = None
) -> np.ndarray:
    """Times a ROS 2 stamp can hold, then (with ``order``) the order screen; returns the records
    to keep. Source streams are kept in full: their time problems are counted, not dropped."""
    keep = np.ones(t.size, dtype=bool)
    for name, col in (("log_time", t), ("header.stamp", stamps)):
        if isinstance(col, np.ndarray) and col.shape == t.shape and col.dtype.kind in "iu":
            bad = np.asarray((col < 0) | (col >= MAX_TIME_NS)) & keep
            _reject_many(src, topic, np.nonzero(bad)[0].tolist(), f"{name} out of range")
            keep &= ~bad
    idx = np.nonzero(keep)[0]
    if not order:
        steps = np.diff(t[keep])
        if steps.size and (steps <= 0).any():
            src.time_problems[topic] = {
                "repeated": int((steps == 0).sum()),
                "backwards": int((steps < 0).sum()),
                "kept": "a source stream is kept whole; MCAP orders it by time",
            }
        return keep
    ok, rejected = order_screen(t[keep], None if same is None else (lambda i, j: same(int(idx[i]), int(idx[j]))))
    by_reason: dict[str, list[int]] = {}
    for j, reason in rejected:
        by_reason.setdefault(reason, []).append(int(idx[j]))
    for reason, items in by_reason.items():
        _reject_many(src, topic, items, reason)
    keep[idx[~ok]] = False
    return keep


def screen(src: Source) -> None:
    """Quarantine non-finite values (inf is a valid sonar range) and bad times, in place."""
    for topic, st in list(src.streams.items()):
        t = np.asarray(st.columns["log_time"], dtype=np.int64)
        if t.size == 0:
            continue
        keep = np.ones(t.size, dtype=bool)
        for name, col in st.columns.items():
            if (
                st.kind == "source"  # a source stream is kept whole: NaN is a value some logs write
                or name in ("log_time", "publish_time")
                or not isinstance(col, np.ndarray)
                or col.dtype.kind != "f"
                or col.shape[:1] != t.shape
            ):
                continue
            one = col[:1] if col.strides[0] == 0 else col  # a value broadcast to every row is checked once
            nonfinite = np.isnan(one) if name == "range" else ~np.isfinite(one)
            bad = np.broadcast_to(np.asarray(nonfinite).reshape(one.shape[0], -1).any(axis=1), t.shape) & keep
            _reject_many(src, topic, np.nonzero(bad)[0].tolist(), f"non-finite value in {name}")
            keep &= ~bad
        stamps = st.columns.get("header.stamp")
        rows = np.nonzero(keep)[0]
        eq = row_equality(st.columns, st.payloads, src.derived.get(topic, ()))
        sub = _time_checks(
            src,
            topic,
            t[keep],
            stamps[keep] if isinstance(stamps, np.ndarray) and stamps.shape == t.shape else None,
            order=st.kind == "contract",
            same=lambda i, j, eq=eq, rows=rows: eq(int(rows[i]), int(rows[j])),
        )
        keep[np.nonzero(keep)[0][~sub]] = False
        if not keep.all():
            st.columns = _select(st.columns, keep)
            if st.payloads is not None:
                st.payloads = kept_payloads(st.payloads, keep)
    for topic, raw in src.raw.items():
        keep = _time_checks(src, topic, raw.log_time, None, order=False)
        if not keep.all():
            raw.log_time, raw.publish_time = raw.log_time[keep], raw.publish_time[keep]
            raw.payloads = kept_payloads(raw.payloads, keep)


def kept_payloads(payloads: Sequence[bytes], which: np.ndarray) -> Sequence[bytes]:
    """The payloads ``which`` (a mask, or indices) selects, in that order (packed where they are)."""
    if isinstance(payloads, Payloads):
        return payloads.take(which)
    idx = np.flatnonzero(which) if which.dtype == bool else which
    return [payloads[i] for i in idx.tolist()]


def joined_payloads(a: Sequence[bytes], b: Sequence[bytes]) -> Sequence[bytes]:
    """``a`` then ``b`` (packed where either is)."""
    if isinstance(a, Payloads) or isinstance(b, Payloads):
        return Payloads.join([a, b])
    return [*a, *b]


# ============================================================================== the report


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
    """The integrity report of one source: per output stream what it came from, its time base,
    what was read, written and quarantined and why; the damage; the choices made."""
    by_topic: dict[str, Counter[str]] = {}
    examples: dict[str, list[dict[str, str]]] = {}
    for topic, where, reason in src.quarantine:
        by_topic.setdefault(topic, Counter())[reason] += 1
        ex = examples.setdefault(topic, [])
        if len(ex) < MAX_EXAMPLES and where:
            ex.append({"where": where, "reason": reason})
    topics = {}
    names = sorted(set(src.streams) | set(src.raw) | set(by_topic))
    for topic in names:
        st = src.streams.get(topic)
        raw = src.raw.get(topic)
        if st is not None:
            t = np.asarray(st.columns["log_time"], dtype=np.int64)
            info = {
                "kind": st.kind,
                "source": st.source,
                "type": st.msgtype,
                "read": st.read,
                "time_base": st.time_base,
                "stamp_offset_s": None if st.stamp_offset_ns is None else st.stamp_offset_ns / 1e9,
            }
        elif raw is not None:
            t = raw.log_time
            info = {
                "kind": "source",
                "source": raw.source,
                "type": raw.msgtype or "(no definition: raw bytes)",
                "read": raw.read,
                "time_base": raw.time_base,
                "stamp_offset_s": None if raw.stamp_offset_ns is None else raw.stamp_offset_ns / 1e9,
            }
            if raw.reason:
                info["note"] = raw.reason
        else:
            t = np.zeros(0, dtype=np.int64)
            info = {"kind": "contract" if topic in TOPIC_BY_NAME else "source", "source": "", "type": "", "read": 0}
        q = sum(by_topic.get(topic, Counter()).values())
        topics[topic] = {
            **info,
            "written": written.get(topic, 0),
            "quarantined": q,
            "reasons": dict(by_topic.get(topic, Counter())),
            "examples": examples.get(topic, []),
            "first_ns": int(t[0]) if t.size else None,
            "last_ns": int(t[-1]) if t.size else None,
            **_rates(t),
        }
        if topic in src.time_problems:
            topics[topic]["time_problems"] = src.time_problems[topic]
    return {
        "source_file": src.path.name,
        "sha256": sha,
        "format": src.format,
        "clock": src.clock,
        "clock_offset_s": None if src.clock_offset_ns is None else src.clock_offset_ns / 1e9,
        "topics": topics,
        "not_written": src.not_written,
        "choices": src.choices,
        "mounting": src.mounting,
        "vehicle": src.vehicle,
        "damage": src.damage.to_dict(),
        "notes": src.notes,
        "warnings": [
            *src.warnings,
            *span_warnings(
                [
                    TopicSpan(k, int(v["written"]), int(v["first_ns"]), int(v["last_ns"]))  # type: ignore[call-overload]
                    for k, v in topics.items()
                    if v["first_ns"] is not None and k != "/tf_static"
                ]
            ),
        ],
        "records_read": sum(v["read"] for v in topics.values()),
        "records_written": sum(written.values()),
        "records_quarantined": len(src.quarantine),
    }


def join_sources(pieces: list[Source]) -> Source:
    """The pieces of one split recording as one source: each topic's rows in the pieces' order
    (per-row columns and payloads concatenated; a constant kept from the first piece), counts,
    quarantine, notes and damage added up."""
    first = pieces[0]
    out = Source(first.path, first.format, clock=first.clock)
    out.mounting, out.static_tf, out.derived = first.mounting, first.static_tf, dict(first.derived)
    out.vehicle = dict(first.vehicle)
    for src in pieces:
        for topic, st in src.streams.items():
            have = out.streams.get(topic)
            if have is None:
                out.streams[topic] = Stream(**{**st.__dict__, "columns": dict(st.columns)})
                continue
            n0, n1 = have.n, st.n
            cols: dict[str, Any] = {}
            for key, value in have.columns.items():
                other = st.columns.get(key)
                per_row = isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == n0
                if per_row and isinstance(other, np.ndarray) and other.ndim == value.ndim and other.shape[0] == n1:
                    cols[key] = np.concatenate([value, other])
                elif per_row:
                    raise IngestError(f"{src.path}: topic {topic} has no column {key} like the pieces before it")
                else:
                    cols[key] = value  # a constant for every row
            have.columns = cols
            have.read += st.read
            if have.payloads is not None:
                have.payloads = joined_payloads(have.payloads, st.payloads or [])
        for topic, raw in src.raw.items():
            had = out.raw.get(topic)
            if had is None:
                out.raw[topic] = RawStream(**{**raw.__dict__, "payloads": raw.payloads})
                continue
            had.log_time = np.concatenate([had.log_time, raw.log_time])
            had.publish_time = np.concatenate([had.publish_time, raw.publish_time])
            had.payloads = joined_payloads(had.payloads, raw.payloads)
            had.read += raw.read
        out.quarantine += src.quarantine
        out.notes += [n for n in src.notes if n not in out.notes]
        out.warnings += [w for w in src.warnings if w not in out.warnings]
        out.choices += [c for c in src.choices if c not in out.choices]
        out.not_written += [w for w in src.not_written if w not in out.not_written]
        for k, v in src.time_problems.items():
            out.time_problems.setdefault(k, v)
        d, e = out.damage, src.damage
        d.bytes_total += e.bytes_total
        d.bytes_scanned += e.bytes_scanned
        d.records_scanned += e.records_scanned
        d.skipped += e.skipped
        d.notes += e.notes
        d.truncated = d.truncated or e.truncated
        if d.records_lost_estimated is not None and e.records_lost_estimated is not None:
            d.records_lost_estimated += e.records_lost_estimated
        else:
            d.records_lost_estimated = None
    return out


def file_bytes(path: Path, head: int | None = None, empty_ok: bool = False) -> bytes:
    """A source's bytes (its first ``head`` bytes where given), or one line saying it cannot be
    read, or (unless ``empty_ok``: the reader says what is missing) that it is empty."""
    try:
        if head is None:
            data = path.read_bytes()
        else:
            with open(path, "rb") as f:
                data = f.read(head)
    except OSError as err:
        raise IngestError(f"{path}: cannot read ({err.strerror})") from err
    if not data and not empty_ok:
        raise IngestError(f"{path}: empty file, nothing to ingest")
    return data


def balanced(rep: dict[str, Any]) -> bool:
    """Every record read was either written or quarantined."""
    return all(v["read"] == v["written"] + v["quarantined"] for v in rep["topics"].values())


def write_run(
    sources: list[tuple[Source, str]], out: Path, run_id: str, ingester_version: str, meta: dict[str, str] | None = None
) -> list[dict[str, Any]]:
    """Screen the sources of one run ((source, sha256) pairs), write them as one MCAP at ``out``
    (atomically) and return one integrity report per source. A stream written from its source's
    own payloads keeps only its log times once written (an hour of IMU: 310 MB of columns)."""
    reports, streams, raws = _screened(sources)
    contract = sorted(t for t in streams if t in TOPIC_BY_NAME and t != "/tf_static")
    missing = analyses_missing(set(contract))
    if missing and reports:
        reports[0]["notes"].append(
            ("nothing to analyse: " if len(missing) == len(ANALYSIS_NEEDS) else "")
            + f"contract topics: {', '.join(contract) or 'none'} ({'; '.join(missing)}); every source stream is kept; "
            "map one with --topic CONTRACT=SOURCE"
        )
    for r in reports:
        r["contract_topics"] = contract
    if not streams and not raws:
        quarantined = sum(r["records_quarantined"] for r in reports)
        raise IngestError(f"{sources[0][0].path}: no usable records ({quarantined} quarantined); nothing written")
    meta = meta or {}
    with LogWriter(out) as w:
        _write_streams(w, streams, raws)
        times = [v["first_ns"] for r in reports for v in r["topics"].values() if v["first_ns"] is not None]
        read = sum(r["records_read"] for r in reports)
        wrote = sum(r["records_written"] for r in reports)
        quar = sum(r["records_quarantined"] for r in reports)
        damaged = sum(not src.damage.clean for src, _ in sources)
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
                **{k: meta[k] for k in ("twin", "synthetic", "ground") if meta.get(k)},
            },
        )
        w.add_metadata(
            METADATA_INGEST,
            {
                "source_file": ", ".join(src.path.name for src, _ in sources),
                "sha256": ", ".join(sha for _, sha in sources),
                "format": ", ".join(sorted({src.format for src, _ in sources})),
                "ingester_version": ingester_version,
                "integrity_summary": f"{read} read, {wrote} written, {quar} quarantined"
                + (f"; {damaged} damaged source(s)" if damaged else ""),
            },
        )
        w.add_attachment(ATTACHMENT_INTEGRITY, json.dumps(reports, indent=1, default=_json_default).encode())
    return reports


def _screened(
    sources: list[tuple[Source, str]],
) -> tuple[list[dict[str, Any]], dict[str, Stream], dict[str, RawStream]]:
    """Each source screened and reported; the run's decoded and raw streams, a topic from one
    file only."""
    reports = []
    streams: dict[str, Stream] = {}
    raws: dict[str, RawStream] = {}
    for src, sha in sources:
        screen(src)
        kept: list[tuple[str, Stream | RawStream]] = [
            *((t, st) for t, st in src.streams.items() if st.n),
            *((t, r) for t, r in src.raw.items() if r.n),
        ]
        reports.append(report(src, sha, {t: x.n for t, x in kept}))
        for topic, x in kept:
            if topic in streams or topic in raws:
                raise IngestError(f"{src.path}: topic {topic} also comes from another file of this run; map it once")
            if isinstance(x, Stream):
                streams[topic] = x
            else:
                raws[topic] = x
    return reports, streams, raws


def _write_streams(w: LogWriter, streams: dict[str, Stream], raws: dict[str, RawStream]) -> None:
    """Every stream into ``w``: decoded ones as columns (or their source's own bytes), raw ones
    with their schema and a note of why they were kept raw."""
    for topic, st in streams.items():
        lt = np.asarray(st.columns["log_time"], dtype=np.int64)
        if st.payloads is not None:  # the source's own bytes, as they are
            w.add_raw_topic(topic, st.msgtype, cdr.schema_bundle(st.msgtype).encode())
            pt = st.columns.get("publish_time")
            st.columns = {"log_time": lt}  # reported and screened: its decoded columns are done with
            w.write_raw(topic, lt, st.payloads, publish_time=None if pt is None else np.asarray(pt, dtype=np.int64))
            continue
        if st.msgtype in cdr.MSGDEFS:
            w.add_topic(topic, st.msgtype)
        else:
            w.add_raw_topic(topic, st.msgtype, cdr.schema_bundle(st.msgtype).encode())
        w.write_columns(topic, lt, {k: v for k, v in st.columns.items() if k != "log_time"})
    for topic, raw in raws.items():
        metadata = dict(raw.metadata)
        if raw.reason:
            metadata["workbench_note"] = raw.reason
        w.add_raw_topic(
            topic,
            raw.msgtype,
            raw.schema.encode(),
            schema_encoding="ros2msg" if raw.msgtype else "",
            message_encoding=raw.encoding,
            metadata=metadata,
        )
        w.write_raw(topic, raw.log_time, raw.payloads, publish_time=raw.publish_time)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return str(o)
