"""ROS 1 bags and ROS 2 bags (sqlite3 or MCAP storage): every topic kept, contract topics chosen
from the data.

Every topic of the bag is written under its own name as ROS 2 CDR with a ros2msg schema: ROS 2
payloads byte for byte, ROS 1 messages converted (their definitions, from the bag, translated to
ROS 2; the header's sequence number dropped). A type without a definition anywhere (not in the
bag, not in rosbags' ROS 2 type store) is kept as raw CDR bytes on a schemaless channel, with the
reason. Contract topics are written in addition, each from the best-scoring stream of its type
(``ingest.select``): sensor_msgs/Imu -> /imu, nav_msgs/Odometry -> /odom, sensor_msgs/NavSatFix ->
/gps, sensor_msgs/JointState -> /tracks/state (joints named left/right), geometry_msgs/Twist or
TwistStamped -> /cmd_vel, sensor_msgs/Range -> /sonar/a.. (in name order), /tf as it is.

Time base per stream: header stamps where messages have them and they are sane, else the bag's
receive times (``ingest.base.time_base``); both are kept. ROS 1 bags are re-indexed from their
chunks (``ingest.ros1bag``), so a cut or torn bag keeps every complete chunk; a damaged ROS 2 MCAP
bag goes through the workbench's own ``recover`` first.
"""

from __future__ import annotations

import sqlite3
import struct
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import (
    ROS_NAMESPACE,
    Damage,
    IngestError,
    RawStream,
    Source,
    file_bytes,
    kept_payloads,
    ros_namespace,
    time_base,
)
from ingest.mapping import Mapping
from ingest.ros1bag import read_bag
from ingest.select import Candidate, derive
from workbench.core import cdr
from workbench.core.contract import TOPIC_BY_NAME
from workbench.core.doctor import doctor, recover
from workbench.core.errors import WorkbenchError
from workbench.core.logfile import LogReader, RawCollector
from workbench.core.payloads import Builder, Payloads

NAME = "rosbag"
ROS1_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format 3\x00"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SONARS = ("/sonar/a", "/sonar/b", "/sonar/c", "/sonar/d", "/sonar/e")
CONTRACT_OF_TYPE = {
    "sensor_msgs/msg/Imu": "/imu",
    "nav_msgs/msg/Odometry": "/odom",
    "sensor_msgs/msg/NavSatFix": "/gps",
    "sensor_msgs/msg/JointState": "/tracks/state",
    "geometry_msgs/msg/Twist": "/cmd_vel",
    "geometry_msgs/msg/TwistStamped": "/cmd_vel",
}


def sniff(head: bytes) -> bool:
    return head.startswith((ROS1_MAGIC, SQLITE_MAGIC, MCAP_MAGIC))


@dataclass
class BagTopic:
    """One topic as the bag holds it: receive times and CDR payloads, with its definition."""

    name: str
    msgtype: str  # pkg/msg/Name
    known: bool  # a definition is registered with workbench.core.cdr
    receive: np.ndarray
    payloads: Sequence[bytes]  # Payloads where packed
    read: int  # messages the bag holds for the topic (what its framing walk counted)
    reason: str = ""
    metadata: dict[str, str] = field(default_factory=dict)


# ------------------------------------------------------------------------------ the three kinds


def _ros1(path: Path, src: Source) -> list[BagTopic]:
    bag = read_bag(path)
    src.damage = bag.damage
    by_topic: dict[str, list[int]] = {}
    for cid, conn in bag.connections.items():
        by_topic.setdefault(conn.topic, []).append(cid)
    out = []
    for cid in bag.messages:
        if cid not in bag.connections:
            src.not_written.append(
                {
                    "source": f"<connection {cid}>",
                    "reason": f"{len(bag.messages[cid])} messages of a connection whose record was lost",
                }
            )
    for topic, cids in sorted(by_topic.items()):
        conn = bag.connections[cids[0]]
        parts = [bag.messages.pop(c).finish() for c in cids if c in bag.messages]
        t, raws = _in_time_order(parts)
        known, reason = True, ""
        try:
            cdr.register_ros1(conn.msgtype, conn.msgdef)
            known = cdr.known(conn.msgtype)
        except (WorkbenchError, ValueError) as err:
            known, reason = False, f"its ROS 1 definition does not parse ({err})"
        if not known and not reason:
            reason = f"no usable definition of {conn.msgtype} in the bag"
        payloads: Sequence[bytes] = []
        keep = np.ones(t.size, dtype=bool)
        if known:
            payloads, bad = _ros1_to_cdr(conn.msgtype, raws)
            for i in bad:
                keep[i] = False
                src.reject(src.source_topic(topic), f"t={t[i]}", f"does not decode as ROS 1 {conn.msgtype}")
            if not keep.all():
                payloads = kept_payloads(payloads, keep)
        else:
            payloads = raws
        bt = BagTopic(topic, conn.msgtype, known, t[keep], payloads, len(raws), reason, {"md5sum": conn.md5})
        if not known:
            bt.metadata["encoding_note"] = "ROS 1 serialisation (not CDR): no definition to convert it with"
        out.append(bt)
    return out


def _in_time_order(parts: list[tuple[np.ndarray, Payloads]]) -> tuple[np.ndarray, Payloads]:
    """The times and payloads of a topic's connections, one after another, stably sorted by time."""
    if not parts:
        return np.zeros(0, dtype=np.int64), Payloads.of([])
    t = np.concatenate([p[0] for p in parts])
    raws = parts[0][1] if len(parts) == 1 else Payloads.join([p[1] for p in parts])
    if t.size > 1 and bool((t[1:] < t[:-1]).any()):
        order = np.argsort(t, kind="stable")
        return t[order], raws.take(order)
    return t, raws


def by_size(payloads: Sequence[bytes]) -> list[tuple[int, list[int] | None]]:
    """The payloads' indices grouped by length: (size, indices), indices None when every
    payload has that one size."""
    if isinstance(payloads, Payloads):
        lens = payloads.sizes()
    else:
        lens = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    if lens.size == 0:
        return []
    if bool((lens == lens[0]).all()):
        return [(int(lens[0]), None)]
    sizes, inverse = np.unique(lens, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    bounds = np.cumsum(np.bincount(inverse, minlength=sizes.size))[:-1]
    return [(int(s), g.tolist()) for s, g in zip(sizes.tolist(), np.split(order, bounds), strict=True)]


def split_rows(rows: np.ndarray) -> list[bytes]:
    """The rows of an (n, size) uint8 array as n bytes objects."""
    buf, size = rows.tobytes(), rows.shape[1]
    return [buf[i : i + size] for i in range(0, len(buf), size)]


def _ros1_rows(msgtype: str, raws: Payloads, size: int) -> Payloads | None:
    """ROS 1 messages of one size converted to CDR ``SLICE_BYTES`` at a time, packed (in a file
    past 64 MiB); None unless every slice converts in one numpy pass. Each slice is converted
    behind the topic's first message, so that every message is held to that one's layout, as a
    conversion of the whole topic at once would."""
    first = raws.rows(0, 1)
    out = Builder()
    width = None
    for _, rows in _slices(raws, size):
        try:
            enc = cdr.ros1_rows_to_cdr(msgtype, np.concatenate([first, rows]))
        except (cdr.CdrError, WorkbenchError, ValueError, struct.error):
            return None
        if not isinstance(enc, np.ndarray) or (width is not None and enc.shape[1] != width):
            return None
        width = enc.shape[1]
        out.add(enc[1:], owned=True)
    return out.finish(np.arange(1, len(raws) + 1, dtype=np.int64) * (width or 0))


def _ros1_to_cdr(msgtype: str, packed: Payloads) -> tuple[Sequence[bytes], list[int]]:
    """CDR payloads of ROS 1 messages (grouped by size, each group in one numpy pass where the
    messages share a layout; packed where every message converts in one, a slice at a time);
    indices of the messages that do not decode."""
    size = packed.size()
    if size and len(packed) >= 8:
        converted = _ros1_rows(msgtype, packed, size)
        if converted is not None:
            return converted, []
    raws = list(packed)
    out: list[bytes] = [b""] * len(raws)
    bad: list[int] = []
    for size, group in by_size(raws):
        idx = list(range(len(raws))) if group is None else group
        if len(idx) >= 8 and size:
            joined = b"".join(raws) if group is None else b"".join(raws[i] for i in idx)
            rows = np.frombuffer(joined, dtype=np.uint8).reshape(len(idx), size)
            try:
                enc = cdr.ros1_rows_to_cdr(msgtype, rows)
                conv = split_rows(enc) if isinstance(enc, np.ndarray) else enc
                if group is None:
                    out = list(conv)
                else:
                    for i, c in zip(idx, conv, strict=True):
                        out[i] = c
                continue
            except (cdr.CdrError, WorkbenchError, ValueError, struct.error):
                pass
        for i in idx:
            try:
                out[i] = cdr.ros1_to_cdr(msgtype, raws[i])
            except (cdr.CdrError, WorkbenchError, ValueError, struct.error, IndexError, UnicodeDecodeError):
                bad.append(i)
    return out, bad


def _typestore_definition(msgtype: str) -> str | None:
    """The ros2msg definition of a type rosbags' ROS 2 type stores know (newest first)."""
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    for store in (Stores.ROS2_JAZZY, Stores.ROS2_HUMBLE):
        ts = get_typestore(store)
        if msgtype in ts.types:
            return str(ts.generate_msgdef(msgtype, ros_version=2)[0])
    return None


def _define(msgtype: str, text: str | None) -> tuple[bool, str]:
    if not text:
        text = _typestore_definition(msgtype)
        if text is None:
            return False, f"no definition of {msgtype} in the bag or in the ROS 2 type stores: kept as raw CDR bytes"
    try:
        cdr.register_schema(msgtype, text)
    except (WorkbenchError, ValueError) as err:
        return False, f"its definition does not parse ({err}): kept as raw CDR bytes"
    return (
        (True, "")
        if cdr.known(msgtype)
        else (False, f"its definition of {msgtype} is incomplete: kept as raw CDR bytes")
    )


def _ros2_sqlite(path: Path, src: Source) -> list[BagTopic]:
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error as err:
        raise IngestError(f"{path}: not a readable ROS 2 bag ({err})") from err
    try:
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not {"topics", "messages"} <= tables:
            raise IngestError(f"{path}: an sqlite3 file without the topics and messages tables of a ROS 2 bag")
        defs: dict[str, str] = {}
        if "message_definitions" in tables:
            for typ, enc, text in db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                if enc == "ros2msg" and text:
                    defs[typ] = text
        out = []
        for tid, name, typ, fmt in db.execute("SELECT id, name, type, serialization_format FROM topics ORDER BY name"):
            rows = db.execute(
                "SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY timestamp, id", (tid,)
            ).fetchall()
            known, reason = _define(typ, defs.get(typ)) if fmt == "cdr" else (False, f"serialisation {fmt!r}, not CDR")
            t = np.array([r[0] for r in rows], dtype=np.int64)
            out.append(BagTopic(name, typ, known, t, [bytes(r[1]) for r in rows], len(rows), reason, {"ros_type": typ}))
    except sqlite3.Error as err:
        raise IngestError(f"{path}: the bag's database is damaged ({err}); try 'sqlite3 {path.name} .recover'") from err
    finally:
        db.close()
    return out


def _ros2_mcap(path: Path, src: Source) -> list[BagTopic]:
    # One pass: the doctor, which decompresses and checks every chunk, hands each sound chunk's
    # messages to a collector; a damaged file goes through recover and is read from its copy.
    collect: RawCollector | None = RawCollector(path)
    rep = doctor(path, sink=collect)
    tmp = None
    read_from = path
    if not rep.ok:
        collect = None  # what it gathered is not read: free it before the copy is read
        tmp = tempfile.TemporaryDirectory(prefix="wb-recover-")
        read_from = Path(tmp.name) / "recovered.mcap"
        rr = recover(path, read_from)
        d = src.damage
        d.notes.append(f"the bag's MCAP is damaged ({rep.problems[0]}): read through 'workbench recover'")
        for a, b in rr.skipped:
            d.skip(a, b, "damaged bytes (recover)")
        lost = [v for v in rr.lost.values() if v is not None]
        d.records_lost_estimated = sum(lost) if lost else None
        d.estimate_basis = "the file's summary statistics" if lost else None
        if any("truncated" in p for p in rep.problems):
            d.truncated = "the MCAP ends without its footer (cut or torn)"
        d.notes.extend(rr.notes)
    d = src.damage
    d.bytes_total = path.stat().st_size
    out = []
    try:
        with LogReader(read_from) as r:
            listed = r.topics()
            if rep.ok and collect is not None and collect.consistent and collect.count == rep.messages:
                raw = {topic: collect.messages(info.channel_id) for topic, info in sorted(listed.items())}
            else:  # read again (recovered, or indexes the scan does not match): one pass for every topic
                collect = None
                raw = r.raw_topics(sorted(listed))
            for topic, info in sorted(listed.items()):
                schema = r.schema(topic)
                t, payloads = raw.pop(topic)
                if info.message_encoding != "cdr":
                    known, reason = False, f"message encoding {info.message_encoding!r}, not CDR"
                else:
                    text = schema.data.decode("utf-8", "replace") if schema and schema.encoding == "ros2msg" else None
                    known, reason = _define(info.msgtype, text)
                out.append(
                    BagTopic(topic, info.msgtype, known, t, payloads, int(t.size), reason, {"ros_type": info.msgtype})
                )
                d.records_scanned += int(t.size)
    finally:
        if tmp is not None:
            tmp.cleanup()
    d.bytes_scanned = d.bytes_total
    return out


# ------------------------------------------------------------------------------ decoding


SLICE_BYTES = 64 * 1024 * 1024  # payloads decoded at a time (a long log's topic is not joined whole)


def _slices(payloads: Sequence[bytes], size: int) -> Iterator[tuple[int, np.ndarray]]:
    """Equal-size payloads as (first index, rows (m, size) uint8), ``SLICE_BYTES`` at a time
    (views of packed ``Payloads`` in memory; from a file, each slice read while the last is used)."""
    step = max(1, SLICE_BYTES // max(size, 1))
    starts = list(range(0, len(payloads), step))
    if isinstance(payloads, Payloads):  # from a file, the next slice read while this one is decoded
        yield from zip(starts, payloads.row_slices([*starts, len(payloads)]), strict=True)
        return
    for a in starts:
        part = payloads[a : a + step]
        yield a, np.frombuffer(b"".join(part), dtype=np.uint8).reshape(len(part), size)


def decode_payloads(msgtype: str, payloads: Sequence[bytes]) -> dict[str, Any]:
    """CDR payloads of one type as columns, in order (grouped by size for the numpy path; one
    size is decoded ``SLICE_BYTES`` at a time, an array that never changes, such as most
    drivers' covariances, kept as one broadcast row)."""
    groups = by_size(payloads)
    if len(groups) == 1:
        n = len(payloads)
        slices = (rows for _, rows in _slices(payloads, groups[0][0]))
        direct = cdr.decode_one_layout(msgtype, slices, n, constant_arrays=True)
        if direct is not None:
            return direct
        parts = [cdr.decode_blocks(msgtype, [rows]) for _, rows in _slices(payloads, groups[0][0])]
        joined = cdr.concat_columns(parts)
        if joined is not None:
            return joined
        rows = Payloads.of(payloads).rows()
        return cdr.decode_blocks(msgtype, [rows])
    return cdr.decode_many(msgtype, list(payloads))


def _stamps(msgtype: str, payloads: Sequence[bytes]) -> np.ndarray | None:
    """Header stamps of CDR payloads whose type starts with a std_msgs/Header (or a TFMessage's
    first transform), else None."""
    fields = cdr.fields_of(msgtype)
    if fields and fields[0].type == "std_msgs/msg/Header":
        at = 4
    elif msgtype == "tf2_msgs/msg/TFMessage":
        at = 8
    else:
        return None
    out = np.zeros(len(payloads), dtype=np.int64)
    for size, group in by_size(payloads):
        if size < at + 8:
            continue  # too short to hold a stamp: 0
        idx = np.arange(len(payloads)) if group is None else np.asarray(group)
        for a, rows in _slices(payloads if group is None else kept_payloads(payloads, np.asarray(group)), size):
            sec = rows[:, at : at + 4].copy().view("<i4")[:, 0].astype(np.int64)
            nsec = rows[:, at + 4 : at + 8].copy().view("<u4")[:, 0].astype(np.int64)
            out[idx[a : a + rows.shape[0]]] = sec * 1_000_000_000 + nsec
    return out


def _contract_of(bt: BagTopic, sonar: dict[str, str]) -> str | None:
    """The contract topic a source topic can feed (by its type, name or sonar slot), if any."""
    contract = CONTRACT_OF_TYPE.get(bt.msgtype) or sonar.get(bt.name)
    named = TOPIC_BY_NAME.get(bt.name)
    if named is not None and named.msgtype == bt.msgtype:
        # a topic named as a contract topic of its type is that topic: /tracks/cmd (commands, a
        # JointState) is not the measured /tracks/state its type alone would make it
        contract = bt.name
    if bt.name in ("/tf", "/tf_static") and bt.msgtype == "tf2_msgs/msg/TFMessage":
        contract = bt.name
    return contract


def _decoded(src: Source, bt: BagTopic, sonar: dict[str, str]) -> dict[str, Any] | None:
    """The columns of a topic that can feed a contract topic (None: it cannot, or it does not
    decode, which the notes say)."""
    if _contract_of(bt, sonar) is None or not bt.known or not bt.payloads:
        return None
    try:
        return decode_payloads(bt.msgtype, bt.payloads)
    except (cdr.CdrError, WorkbenchError) as err:
        src.notes.append(f"{bt.name}: does not decode as {bt.msgtype} ({err}); kept as a source stream only")
        return None


def _candidates(
    bt: BagTopic,
    decoded: dict[str, Any] | None,
    lt: np.ndarray,
    pt: np.ndarray,
    base: str,
    offset: int | None,
    sonar: dict[str, str],
) -> list[Candidate]:
    contract = _contract_of(bt, sonar)
    if contract is None or decoded is None:
        return []
    cols = {"log_time": lt, "publish_time": pt, **decoded}
    msgtype = bt.msgtype
    if bt.msgtype == "geometry_msgs/msg/Twist":
        cols = {
            "log_time": lt,
            "publish_time": pt,
            "header.stamp": lt,
            "header.frame_id": "base_link",
            **{f"twist.{k}": v for k, v in cols.items() if k not in ("log_time", "publish_time")},
        }
        msgtype = "geometry_msgs/msg/TwistStamped"
    elif bt.msgtype == "sensor_msgs/msg/JointState":
        tracks = _tracks(cols)
        if tracks is None:
            return []
        cols = tracks
    identical = contract == bt.name and msgtype == bt.msgtype
    return [
        Candidate(
            bt.name,
            contract,
            msgtype,
            cols,
            len(bt.payloads),
            base,
            offset,
            identical,
            bt.payloads if identical else None,
        )
    ]


def _tracks(cols: dict[str, Any]) -> dict[str, Any] | None:
    """A JointState's left and right joints (by name; else its first two) as /tracks/state."""
    names = cols.get("name")
    first = names[0] if isinstance(names, np.ndarray) and names.dtype == object and names.size else names
    if first is None or len(first) < 2:
        return None
    lower = [str(x).lower() for x in first]
    left = next((i for i, x in enumerate(lower) if "left" in x), 0)
    right = next((i for i, x in enumerate(lower) if "right" in x), 1)
    out = {k: v for k, v in cols.items() if k in ("log_time", "publish_time", "header.stamp", "header.frame_id")}
    out["name"] = ["left", "right"]
    for key in ("position", "velocity", "effort"):
        v = cols.get(key)
        if isinstance(v, np.ndarray) and v.ndim == 2 and v.shape[1] > max(left, right):
            out[key] = v[:, [left, right]]
    return out if "velocity" in out or "position" in out else None


# ------------------------------------------------------------------------------ the reader


def read(path: Path, mapping: Mapping | None, opts: Any = None) -> Source:
    src = Source(path, NAME, clock="bag receive time")
    head = file_bytes(path, 16, empty_ok=True)
    try:
        if head.startswith(ROS1_MAGIC):
            topics = _ros1(path, src)
        elif head.startswith(SQLITE_MAGIC):
            topics = _ros2_sqlite(path, src)
        else:
            topics = _ros2_mcap(path, src)
    except IngestError:
        raise
    except WorkbenchError as err:
        raise IngestError(f"{path}: not a readable ROS bag ({err})") from err
    overrides = dict(getattr(opts, "topics", {}) or {})
    if mapping is not None:
        for source, contract in mapping.topic_map:
            if source not in {bt.name for bt in topics}:
                raise IngestError(
                    f"{path}: the mapping names topic {source}, which the bag does not have (topics: {', '.join(sorted(bt.name for bt in topics))})"
                )
            overrides.setdefault(contract, source)
    # Range topics fill /sonar/a.. in name order, around the groups an override gives.
    taken = {c for c in overrides if c in SONARS}
    free = [g for g in SONARS if g not in taken]
    routed_sources = set(overrides.values())
    sonar_topics = sorted(
        bt.name for bt in topics if bt.msgtype == "sensor_msgs/msg/Range" and bt.name not in routed_sources
    )
    sonar = dict(zip(sonar_topics, free, strict=False))
    cands: list[Candidate] = []
    for bt in topics:
        if not bt.payloads and bt.read == 0:
            src.not_written.append({"source": bt.name, "type": bt.msgtype, "reason": "no messages in the bag"})
            continue
        decoded = _decoded(src, bt, sonar)
        stamp = None if decoded is None else decoded.get("header.stamp")
        if isinstance(stamp, np.ndarray) and stamp.dtype == np.int64 and stamp.shape == bt.receive.shape:
            stamps: np.ndarray | None = stamp  # decoded already: no second pass over the payloads
        else:
            stamps = _stamps(bt.msgtype, bt.payloads) if bt.known else None
        lt, pt, base, offset = time_base(bt.receive, stamps)
        raw = RawStream(
            src.source_topic(bt.name),
            bt.msgtype if bt.known else "",
            cdr.schema_bundle(bt.msgtype) if bt.known else "",
            lt,
            pt,
            bt.payloads,
            bt.read,
            bt.name,
            base,
            offset,
            reason=bt.reason,
            metadata=bt.metadata,
        )
        src.add_raw(raw)
        mine = _candidates(bt, decoded, lt, pt, base, offset, sonar)
        routed = [contract for contract, source in overrides.items() if source == bt.name]
        if routed:
            # An override routes this topic: it feeds the contract topics named, and no other.
            mine = [c for c in mine if c.contract in routed]
            for contract in routed:
                if not any(c.contract == contract for c in mine):
                    mine.extend(_as(src, bt, contract, lt, pt, base, offset))
        cands.extend(mine)
    derive(src, cands, opts, overrides)
    if not src.raw and not src.streams:
        raise IngestError(f"{path}: the bag holds no messages")
    ns = ros_namespace([bt.name for bt in topics], _frame_ids(src))
    if ns is not None:
        src.vehicle[ROS_NAMESPACE] = ns
    return src


def _frame_ids(src: Source) -> list[str]:
    """Every frame id the decoded streams name (headers, child frames, transforms)."""
    out: set[str] = set()
    for st in src.streams.values():
        for key, v in st.columns.items():
            if not key.endswith("frame_id"):
                continue
            if isinstance(v, str):
                out.add(v)
            elif isinstance(v, np.ndarray) and v.dtype.kind in "OUS" and v.size:
                if all(step == 0 for step in v.strides):  # one id broadcast to every row (``cdr.Target``)
                    out.add(str(v.flat[0]))
                else:
                    out.update(str(x) for x in set(v.ravel().tolist()))
    return sorted(out)


def _as(
    src: Source, bt: BagTopic, contract: str, lt: np.ndarray, pt: np.ndarray, base: str, offset: int | None
) -> list[Candidate]:
    spec = TOPIC_BY_NAME.get(contract)
    if spec is None or spec.msgtype != bt.msgtype:
        raise IngestError(
            f"{src.path}: --topic {contract}={bt.name}: {bt.name} is {bt.msgtype}, {contract} needs {spec.msgtype if spec else 'a contract type'}"
        )
    cols = {"log_time": lt, "publish_time": pt, **decode_payloads(bt.msgtype, bt.payloads)}
    return [Candidate(bt.name, contract, bt.msgtype, cols, len(bt.payloads), base, offset, False)]


__all__ = ["Damage", "decode_payloads", "read", "sniff"]
