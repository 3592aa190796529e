"""ROS 1 bags and ROS 2 bags (sqlite3 or MCAP storage) through rosbags, mapped to contract topics by type.

Default topic map (by message type, in topic-name order): the first ``sensor_msgs/Imu`` ->
/imu; ``sensor_msgs/Range`` topics -> /sonar/a .. /sonar/e; the first ``sensor_msgs/JointState``
-> /tracks/state; ``nav_msgs/Odometry`` -> /odom; ``sensor_msgs/NavSatFix`` -> /gps. Other topics
are listed in the report's notes. Message fields keep their ROS names (a ROS 1 header's seq is
dropped, as ROS 2 has none). Log times are the bag's receive times; header stamps are kept.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import IngestError, Source
from ingest.mapping import Mapping
from workbench.core import cdr

NAME = "rosbag"
ROS1_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format 3\x00"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SONARS = ("/sonar/a", "/sonar/b", "/sonar/c", "/sonar/d", "/sonar/e")


def sniff(head: bytes) -> bool:
    return head.startswith((ROS1_MAGIC, SQLITE_MAGIC, MCAP_MAGIC))


def _flatten(obj: Any, prefix: str, out: dict[str, Any]) -> None:
    names = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else []
    for name in names:
        if name.startswith("_") or name.isupper() or name == "seq":
            continue
        value = getattr(obj, name)
        key = prefix + name
        if hasattr(value, "sec") and hasattr(value, "nanosec"):
            out[key] = int(value.sec) * 1_000_000_000 + int(value.nanosec)
        elif isinstance(value, np.ndarray):
            out[key] = value
        elif isinstance(value, list) and value and hasattr(value[0], "__dataclass_fields__"):
            for i, item in enumerate(value):
                _flatten(item, f"{key}.{i}.", out)
        elif isinstance(value, list):
            out[key] = value
        elif hasattr(value, "__dataclass_fields__"):
            _flatten(value, key + ".", out)
        else:
            out[key] = value


def _target_map(conns: list[Any]) -> dict[str, tuple[str, str]]:
    """Source topic -> (contract topic, contract type)."""
    by_type: dict[str, list[str]] = {}
    for c in conns:
        by_type.setdefault(c.msgtype.replace("/msg/", "/"), []).append(c.topic)
    out: dict[str, tuple[str, str]] = {}
    for mt, contract, target in (
        ("sensor_msgs/Imu", "sensor_msgs/msg/Imu", "/imu"),
        ("sensor_msgs/JointState", "sensor_msgs/msg/JointState", "/tracks/state"),
        ("nav_msgs/Odometry", "nav_msgs/msg/Odometry", "/odom"),
        ("sensor_msgs/NavSatFix", "sensor_msgs/msg/NavSatFix", "/gps"),
    ):
        topics = sorted(by_type.get(mt, []))
        if topics:
            out[topics[0]] = (target, contract)
    for topic, target in zip(sorted(by_type.get("sensor_msgs/Range", [])), SONARS, strict=False):
        out[topic] = (target, "sensor_msgs/msg/Range")
    return out


def _fast(msgtype: str, items: list[tuple[int, bytes]], ros1: bool) -> dict[str, Any] | None:
    """Decode a channel whose messages share one byte layout in one numpy view (or None)."""
    if not items or len({len(raw) for _, raw in items}) != 1:
        return None
    size = len(items[0][1])
    rows = np.frombuffer(b"".join(raw for _, raw in items), dtype=np.uint8).reshape(len(items), size)
    try:
        cols = cdr.decode_blocks(msgtype, [rows], ros1=ros1)
    except cdr.CdrError:
        return None
    cols.pop("header.seq", None)
    return {"log_time": np.array([t for t, _ in items], dtype=np.int64), **cols}


def _slow(reader: Any, conn: Any, items: list[tuple[int, bytes]], target: str, src: Source) -> dict[str, Any]:
    good: list[tuple[int, dict[str, Any]]] = []
    for ts, raw in items:
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as err:  # a message that does not decode is quarantined
            src.reject(target, f"t={ts}", f"does not decode ({type(err).__name__})")
            continue
        flat: dict[str, Any] = {}
        _flatten(msg, "", flat)
        good.append((ts, flat))
    cols: dict[str, Any] = {"log_time": np.array([t for t, _ in good], dtype=np.int64)}
    for k in sorted({k for _, f in good for k in f}):
        vals = [f.get(k) for _, f in good]
        if all(isinstance(v, int | float | np.integer | np.floating | bool) for v in vals):
            cols[k] = np.asarray(vals)
        elif all(isinstance(v, np.ndarray) for v in vals) and len({v.shape for v in vals}) == 1:  # type: ignore[union-attr]
            cols[k] = np.stack(vals)  # type: ignore[arg-type]
        elif all(isinstance(v, str) for v in vals) and len(set(vals)) == 1:
            cols[k] = vals[0]
        else:
            arr = np.empty(len(vals), dtype=object)
            arr[:] = vals
            cols[k] = arr
    return cols


def read(path: Path, mapping: Mapping | None) -> Source:
    try:
        from rosbags.highlevel import AnyReader  # noqa: PLC0415 - optional ingest dependency
        from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415
    except ImportError as err:
        raise IngestError("ROS bag ingest needs rosbags: pip install 'tracked-workbench[ingest]'") from err
    bag = path.parent if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").exists() else path
    src = Source(path, NAME, clock="bag receive time")
    try:
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            targets = _target_map(list(reader.connections))
            if mapping is not None and mapping.topic_map:
                by_topic = {c.topic: c for c in reader.connections}
                for source, target in mapping.topic_map:
                    if source not in by_topic:
                        raise IngestError(
                            f"{path}: the mapping names topic {source}, which the bag does not have (topics: {', '.join(sorted(by_topic))})"
                        )
                    targets = {k: v for k, v in targets.items() if v[0] != target}
                    mt = by_topic[source].msgtype
                    targets[source] = (target, mt if "/msg/" in mt else mt.replace("/", "/msg/", 1))
            for c in reader.connections:
                if c.topic not in targets:
                    src.notes.append(f"topic {c.topic} ({c.msgtype}) has no contract topic: not ingested")
            raws: dict[str, list[tuple[int, bytes]]] = {t: [] for t in targets}
            conns = [c for c in reader.connections if c.topic in targets]
            for conn, ts, raw in reader.messages(connections=conns):
                raws[conn.topic].append((int(ts), bytes(raw)))
            ros1 = not reader.is2
            for topic, items in raws.items():
                target, msgtype = targets[topic]
                cols = _fast(msgtype, items, ros1)
                if cols is None:  # several layouts on the channel: message by message
                    conn = next(c for c in conns if c.topic == topic)
                    cols = _slow(reader, conn, items, target, src)
                src.add(target, cols, read=len(items), msgtype=msgtype)
    except IngestError:
        raise
    except Exception as err:  # rosbags raises many kinds on damaged bags
        raise IngestError(f"{path}: not a readable ROS bag ({type(err).__name__}: {err})") from err
    return src
