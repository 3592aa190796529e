"""PX4 ULog files: every uORB topic kept, /imu from the best sensor_combined, damage counted.

The file is read by its own framing (message size, type; the ULog specification): format
definitions ('F') become numpy record types, subscriptions ('A') name each message id, and every
data message ('D') of a known id and size is decoded with numpy, so every intact record is kept
whatever surrounds it. Bytes that do not frame are skipped to the next sync message or to the
next data message of a known id and size that is followed by another message; the skipped byte
ranges, the records they probably held and a file that ends mid-message are reported.

Every (topic, instance) is written under its own name (``/name``, or ``/name_<instance>`` above
instance 0) with a message type generated from the log's own format (``ulog_msgs/msg/<Name>``:
arrays kept, nested fields flattened to ``outer_i_inner``, padding left out); logged text
messages become ``/ulog/logging``. /imu comes from sensor_combined (body FRD turned into base_link
FLU) with the orientation of vehicle_attitude.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import FC_BOARD, FC_UUID, MAVLINK_ID, Damage, IngestError, Source, file_bytes
from ingest.mapping import Mapping, imu_from_frd, nearest_before
from ingest.select import Candidate, derive
from workbench.core import cdr
from workbench.core.rotations import quat_to_matrix

NAME = "ulog"
MAGIC = b"ULog\x01\x12\x35"
SYNC = bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])
TYPES = set(b"BFIMPQARDLCSO")
PRIMITIVE = {
    "int8_t": ("i1", "int8"),
    "uint8_t": ("u1", "uint8"),
    "int16_t": ("<i2", "int16"),
    "uint16_t": ("<u2", "uint16"),
    "int32_t": ("<i4", "int32"),
    "uint32_t": ("<u4", "uint32"),
    "int64_t": ("<i8", "int64"),
    "uint64_t": ("<u8", "uint64"),
    "float": ("<f4", "float32"),
    "double": ("<f8", "float64"),
    "bool": ("u1", "bool"),
    "char": ("u1", "uint8"),
}


def sniff(head: bytes) -> bool:
    return head.startswith(MAGIC)


@dataclass
class ULogFile:
    """What the ULog's own framing holds."""

    formats: dict[str, list[tuple[str, str, int]]] = field(default_factory=dict)  # name -> (type, field, count)
    subs: dict[int, tuple[str, int]] = field(default_factory=dict)  # msg_id -> (format name, multi_id)
    data: dict[int, list[tuple[int, int]]] = field(default_factory=dict)  # msg_id -> (payload offset, length)
    logging: list[tuple[int, int, str]] = field(default_factory=list)  # (timestamp us, level, text)
    dropouts: list[int] = field(default_factory=list)  # ms, in file order
    params: int = 0
    info: dict[str, str | float] = field(default_factory=dict)  # 'I' messages: key -> text or number
    param_values: dict[str, str | float] = field(default_factory=dict)  # 'P' messages (the first value of each)
    damage: Damage = field(default_factory=Damage)


def _format(text: str) -> tuple[str, list[tuple[str, str, int]]] | None:
    name, sep, body = text.partition(":")
    if not sep or not name:
        return None
    fields = []
    for item in body.split(";"):
        item = item.strip()
        if not item:
            continue
        typ, _, fname = item.partition(" ")
        m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", typ)
        if not m or not fname:
            return None
        fields.append((m.group(1), fname, int(m.group(2)) if m.group(2) else 0))
    return name, fields


def _key_value(body: bytes, into: dict[str, str | float]) -> None:
    """An 'I' or 'P' message's ``type name`` key and its value (text, or a number of a scalar type)."""
    kl = body[0]
    typ, _, name = body[1 : 1 + kl].decode("ascii", "replace").partition(" ")
    value = body[1 + kl :]
    if not name or name in into:
        return
    if typ.startswith("char"):
        into[name] = value.split(b"\0", 1)[0].decode("utf-8", "replace")
    elif typ in PRIMITIVE and typ != "bool" and len(value) == np.dtype(PRIMITIVE[typ][0]).itemsize:
        into[name] = float(np.frombuffer(value, dtype=PRIMITIVE[typ][0])[0])


def walk(buf: bytes) -> ULogFile:
    """Every complete message of the file by its framing, skipping what does not frame."""
    u = ULogFile()
    d = u.damage
    d.bytes_total = len(buf)
    size_of: dict[int, int] = {}
    pos, n = 16, len(buf)
    while pos < n:
        if pos + 3 > n:
            d.truncated = f"the file ends inside a message header at byte {pos}"
            break
        size, typ = struct.unpack_from("<HB", buf, pos)
        end = pos + 3 + size
        ok = typ in TYPES and size > 0
        if ok and typ == ord("D"):
            ok = size >= 2 and pos + 5 <= n
            if ok:
                (mid,) = struct.unpack_from("<H", buf, pos + 3)
                ok = mid in u.subs and size_of.setdefault(mid, size) == size
        if ok and end > n:
            d.truncated = f"the file ends inside a message at byte {pos} ({n - pos} of its {3 + size} bytes)"
            break
        if ok and typ != ord("D"):
            ok = end <= n and _plausible(buf, pos, typ, size, u)
        if ok and typ == ord("F"):
            parsed = _format(buf[pos + 3 : end].decode("ascii", "replace"))
            ok = parsed is not None
            if parsed is not None:
                u.formats.setdefault(*parsed)
        if not ok:
            nxt = _resync(buf, pos, size_of)
            d.skip(pos, nxt if nxt is not None else n, "bytes that do not frame as ULog messages")
            if nxt is None:
                break
            pos = nxt
            continue
        if typ == ord("A") and size >= 3:
            multi, mid = struct.unpack_from("<BH", buf, pos + 3)
            u.subs[mid] = (buf[pos + 6 : end].decode("ascii", "replace"), multi)
        elif typ == ord("D"):
            (mid,) = struct.unpack_from("<H", buf, pos + 3)
            u.data.setdefault(mid, []).append((pos + 5, size - 2))
            d.records_scanned += 1
        elif typ == ord("L") and size >= 9:
            level, ts = struct.unpack_from("<BQ", buf, pos + 3)
            u.logging.append((ts, level, buf[pos + 12 : end].decode("utf-8", "replace")))
        elif typ == ord("O") and size >= 2:
            u.dropouts.append(struct.unpack_from("<H", buf, pos + 3)[0])
        elif typ in (ord("I"), ord("P")) and size >= 2:
            _key_value(buf[pos + 3 : end], u.info if typ == ord("I") else u.param_values)
            u.params += typ == ord("P")
        pos = end
    d.bytes_scanned = min(pos, n)
    sizes = [3 + ln + 2 for items in u.data.values() for _, ln in items]
    mean = float(np.mean(sizes)) if sizes else None
    for rng in d.skipped:
        rng["estimated_records"] = round(rng["bytes"] / mean) if mean else None
    lost = sum(r["estimated_records"] or 0 for r in d.skipped) + (1 if d.truncated else 0)
    d.records_lost_estimated = lost if mean or d.truncated else None
    d.estimate_basis = "skipped bytes / mean size of a data message (+1 for a cut last message)" if mean else None
    return u


def _printable(b: bytes) -> bool:
    return all(32 <= c < 127 for c in b)


def _plausible(buf: bytes, pos: int, typ: int, size: int, u: ULogFile) -> bool:
    """Whether a message other than data holds what its type says (random bytes seldom do)."""
    body = buf[pos + 3 : pos + 3 + size]
    c = chr(typ)
    if c == "B":
        return pos == 16 and size >= 40
    if c == "S":
        return body[:8] == SYNC
    if c in "OR":
        return size in (2, 3) if c == "R" else size == 2
    if c == "A":
        return size >= 4 and _printable(body[3:]) and (not u.formats or body[3:].decode("ascii") in u.formats)
    if c == "F":
        return _printable(body) and b":" in body
    if c in "IMPQ":
        off = 1 if c in "IPQ" else 2
        if c == "Q":
            off = 2
        if size < off + 1:
            return False
        key_len = body[off - 1]
        key = body[off : off + key_len]
        return 0 < key_len < size and _printable(key) and b" " in key
    if c in "LC":
        level = body[0] if body else 0
        head = 9 if c == "L" else 11
        return size >= head and ord("0") <= level <= ord("7")
    return False


def _resync(buf: bytes, pos: int, size_of: dict[int, int]) -> int | None:
    """The next data message of a known id and size followed by another message that frames,
    or the next sync message, whichever comes first."""
    n = len(buf)
    k = buf.find(SYNC, pos + 4)
    sync_at = k - 3 if k >= 0 else None
    stop = sync_at if sync_at is not None else n
    if size_of and stop - pos > 6:
        seg = np.frombuffer(buf, dtype=np.uint8, count=stop - pos - 1, offset=pos + 1)
        for c in (np.flatnonzero(seg[2:] == ord("D")) + pos + 1).tolist():
            if c + 5 > n:
                break
            size, _, mid = struct.unpack_from("<HBH", buf, c)
            if size_of.get(mid) == size:
                nxt = c + 3 + size
                if nxt == n or (nxt + 3 <= n and buf[nxt + 2] in TYPES):
                    return int(c)
    return sync_at


def _dtype(formats: dict[str, list[tuple[str, str, int]]], name: str, depth: int = 0) -> np.dtype:
    if depth > 8 or name not in formats:
        raise IngestError(f"ULog format {name!r} is not defined (or nests too deep)")
    parts = []
    for typ, fname, count in formats[name]:
        base: Any = np.dtype(PRIMITIVE[typ][0]) if typ in PRIMITIVE else _dtype(formats, typ, depth + 1)
        parts.append((fname, (base, (count,)) if count else base))
    return np.dtype(parts)


def _leaves(
    formats: dict[str, list[tuple[str, str, int]]], name: str, prefix: str = ""
) -> list[tuple[str, str, str, int]]:
    """(column name, record path, ROS type, count) of every leaf, nested structures flattened."""
    out = []
    for typ, fname, count in formats[name]:
        if fname.startswith("_padding"):
            continue
        if typ in PRIMITIVE:
            out.append((prefix + fname, prefix + fname, PRIMITIVE[typ][1], count))
        else:
            for i in range(max(1, count)):
                inner = f"{prefix}{fname}_{i}_" if count else f"{prefix}{fname}_"
                for col, path, ros, c in _leaves(formats, typ):
                    out.append(
                        (inner + col, f"{prefix}{fname}[{i}].{path}" if count else f"{prefix}{fname}.{path}", ros, c)
                    )
    return out


def _get(rec: np.ndarray, path: str) -> np.ndarray:
    arr: Any = rec
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)\[(\d+)\]", part)
        arr = arr[m.group(1)][:, int(m.group(2))] if m else arr[part]
    return np.asarray(arr)


def _camel(name: str) -> str:
    return "".join(p[:1].upper() + p[1:] for p in re.split(r"[^A-Za-z0-9]+", name) if p) or "Topic"


def decode(buf: bytes, u: ULogFile, mid: int) -> dict[str, np.ndarray]:
    """Every data message of one subscription as columns (trailing padding the logger left out
    is restored as zeros)."""
    name, _ = u.subs[mid]
    dt = _dtype(u.formats, name)
    items = u.data.get(mid, [])
    pad = b"\x00" * dt.itemsize
    rows = np.frombuffer(b"".join((buf[o : o + ln] + pad)[: dt.itemsize] for o, ln in items), dtype=dt)
    return {col: _get(rows, path) for col, path, _, _ in _leaves(u.formats, name)}


def read(path: Path, mapping: Mapping | None, opts: Any = None) -> Source:
    buf = file_bytes(path, empty_ok=True)
    if not buf.startswith(MAGIC) or len(buf) < 16:
        raise IngestError(f"{path}: not a ULog file (bad magic bytes)")
    u = walk(buf)
    if not u.formats:
        raise IngestError(f"{path}: no format definitions: not a readable ULog")
    src = Source(path, NAME, clock="autopilot boot time")
    src.damage = u.damage
    cands: list[Candidate] = []
    decoded: dict[tuple[str, int], tuple[str, dict[str, np.ndarray]]] = {}
    for mid, (name, multi) in sorted(u.subs.items(), key=lambda x: (x[1][0], x[1][1])):
        if name not in u.formats:
            src.not_written.append(
                {"source": name, "type": "", "reason": "subscribed, but its format is not in the file"}
            )
            continue
        topic_name = name if multi == 0 else f"{name}_{multi}"
        if not u.data.get(mid):
            src.not_written.append(
                {"source": topic_name, "type": "", "reason": "subscribed, no data messages in the file"}
            )
            continue
        try:
            cols = decode(buf, u, mid)
        except (IngestError, ValueError, KeyError) as err:
            src.not_written.append({"source": topic_name, "type": "", "reason": f"does not decode ({err})"})
            continue
        t = np.asarray(cols.get("timestamp", np.zeros(len(u.data[mid]))), dtype=np.int64) * 1000
        leaves = _leaves(u.formats, name)
        msgtype = f"ulog_msgs/msg/{_camel(name)}"
        cdr.define(msgtype, [(f"{ros}[{c}]" if c else ros, col) for col, _, ros, c in leaves])
        out: dict[str, Any] = {"log_time": t, **cols}
        src.add(
            src.source_topic(topic_name),
            out,
            read=len(u.data[mid]),
            msgtype=msgtype,
            source=topic_name,
            kind="source",
            time_base="timestamp (autopilot boot time)",
        )
        decoded[(name, multi)] = (topic_name, out)
    if u.logging:
        cdr.define("ulog_msgs/msg/LogMessage", [("uint8", "level"), ("string", "message")])
        t = np.array([x[0] for x in u.logging], dtype=np.int64) * 1000
        msgs = np.empty(len(u.logging), dtype=object)
        msgs[:] = [x[2] for x in u.logging]
        src.add(
            "/ulog/logging",
            {"log_time": t, "level": np.array([x[1] for x in u.logging], dtype=np.uint8), "message": msgs},
            read=len(u.logging),
            msgtype="ulog_msgs/msg/LogMessage",
            source="logged messages ('L')",
            kind="source",
            time_base="timestamp (autopilot boot time)",
        )
    _logging_span(src, struct.unpack_from("<Q", buf, 8)[0] * 1000)
    src.notes.append(f"{len(u.dropouts)} logger dropouts in all ({sum(u.dropouts)} ms)")
    if u.params:
        src.notes.append(f"{u.params} parameters in the log (not a stream: kept in the source file)")
    src.vehicle.update(vehicle_of(u))
    att = decoded.get(("vehicle_attitude", 0))
    for (name, _), (topic_name, cols) in decoded.items():
        if name == "sensor_combined":
            cands.append(_imu(cols, att[1] if att else None, topic_name))
    if not cands:
        src.notes.append("no sensor_combined topic: no /imu (every logged topic is kept under its own name)")
    derive(src, cands, opts)
    return src


def vehicle_of(u: ULogFile) -> dict[str, str]:
    """What the log says of its vehicle: the MAVLink system id, the flight controller's uuid and board."""
    out: dict[str, str] = {}
    sysid = u.param_values.get("MAV_SYS_ID")
    if isinstance(sysid, float):
        out[MAVLINK_ID] = str(int(sysid))
    for key, name in ((FC_UUID, "sys_uuid"), (FC_BOARD, "ver_hw")):
        v = u.info.get(name)
        if isinstance(v, str) and v.strip():
            out[key] = v.strip()
    return out


def _logging_span(src: Source, start_ns: int) -> None:
    """Report the logging span (from the header's start time to the last message) and the messages
    stamped before logging started (kept as logged: their own timestamps)."""
    last = max((int(np.max(st.columns["log_time"])) for st in src.streams.values() if st.n), default=start_ns)
    before = {
        st.source: int((np.asarray(st.columns["log_time"]) < start_ns).sum())
        for st in src.streams.values()
        if st.n and (np.asarray(st.columns["log_time"]) < start_ns).any()
    }
    src.notes.append(
        f"logging span {start_ns / 1e9:.3f}..{last / 1e9:.3f} s ({(last - start_ns) / 1e9:.1f} s, from the header's start time)"
    )
    if before:
        shown = ", ".join(f"{k} ({v})" for k, v in sorted(before.items(), key=lambda kv: -kv[1])[:8])
        src.notes.append(
            f"{sum(before.values())} messages stamped before logging started, kept with their own timestamps: {shown}"
        )


def _imu(cols: dict[str, np.ndarray], att: dict[str, np.ndarray] | None, name: str) -> Candidate:
    t = cols["log_time"]
    gyro = np.asarray(cols["gyro_rad"], dtype=np.float64)
    acc = np.asarray(cols["accelerometer_m_s2"], dtype=np.float64)
    r = None
    if att is not None and "q" in att:
        q = np.asarray(att["q"], dtype=np.float64)[nearest_before(att["log_time"], t)][:, [1, 2, 3, 0]]
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        r = quat_to_matrix(q / np.where(norm > 0, norm, 1.0))
    imu_cols = imu_from_frd(t, gyro, acc, r)
    if r is None:
        imu_cols.pop("orientation.w", None)
    return Candidate(name, "/imu", "sensor_msgs/msg/Imu", imu_cols, int(t.size), "timestamp (autopilot boot time)")
