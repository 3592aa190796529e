"""ArduPilot DataFlash logs (.BIN): every message type kept, /imu from the best IMU, damage counted.

The log is read by its own framing (0xA3 0x95, a type byte, then a body of the length its FMT
record declares): every type defined by an FMT record is decoded with numpy and written under its
own name (``/IMU``, ``/ATT``, ``/GPS``, ...) with a message type generated from its FMT (field
names snake_cased, scaled formats c/C/e/E/L as the scaled value in float64, as pymavlink gives
them). Every record is put on the autopilot's boot clock: TimeUS, TimeMS, or, in an old GPS record
whose TimeMS is GPS time of week, its T (the field inside the span the other types agree on; FMTU
units are read where the log has them); a record without a time field takes the time of the last
timed record before it. /imu comes from the best of IMU,
IMU2, IMU3 (or of the instances of IMU's ``I`` field), in base_link FLU with ATT's attitude;
/gps from GPS.

Bytes that do not frame are skipped to the next record of a known type that is followed by
another one, and reported with the records they probably held; a log that ends mid-record is
reported as truncated.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import MAVLINK_ID, Damage, IngestError, Source, file_bytes
from ingest.mapping import Mapping, imu_from_frd, nearest_before
from ingest.select import Candidate, derive
from workbench.core import cdr
from workbench.core.rotations import matrices_from_rpy

NAME = "dataflash"
HEAD = b"\xa3\x95"
FMT_TYPE = 0x80
FMT_LEN = 89
# format char -> (numpy dtype, scale or None, ROS 2 field type)
FORMATS: dict[str, tuple[str, float | None, str]] = {
    "a": ("(32,)<i2", None, "int16[32]"),
    "b": ("i1", None, "int8"),
    "B": ("u1", None, "uint8"),
    "g": ("<f2", None, "float32"),
    "h": ("<i2", None, "int16"),
    "H": ("<u2", None, "uint16"),
    "i": ("<i4", None, "int32"),
    "I": ("<u4", None, "uint32"),
    "f": ("<f4", None, "float32"),
    "d": ("<f8", None, "float64"),
    "n": ("S4", None, "string"),
    "N": ("S16", None, "string"),
    "Z": ("S64", None, "string"),
    "c": ("<i2", 0.01, "float64"),
    "C": ("<u2", 0.01, "float64"),
    "e": ("<i4", 0.01, "float64"),
    "E": ("<u4", 0.01, "float64"),
    "L": ("<i4", 1e-7, "float64"),
    "M": ("u1", None, "uint8"),
    "q": ("<i8", None, "int64"),
    "Q": ("<u8", None, "uint64"),
}


def sniff(head: bytes) -> bool:
    return head[:2] == HEAD and len(head) > 3 and head[2] == FMT_TYPE  # the first record is a FMT


@dataclass
class Format:
    type: int
    length: int
    name: str
    format: str
    columns: list[str]

    def dtype(self) -> np.dtype | None:
        try:
            return np.dtype([(f"f{i}", FORMATS[c][0]) for i, c in enumerate(self.format)])
        except (KeyError, TypeError):
            return None


def _fmt(body: bytes) -> Format | None:
    typ, length, name, fmt, cols = struct.unpack("<BB4s16s64s", body)
    try:
        f = Format(
            typ,
            length,
            name.rstrip(b"\x00").decode("ascii"),
            fmt.rstrip(b"\x00").decode("ascii"),
            [c for c in cols.rstrip(b"\x00").decode("ascii").split(",") if c],
        )
    except UnicodeDecodeError:
        return None
    dt = f.dtype()
    if not f.name or dt is None or dt.itemsize != length - 3 or len(f.columns) > len(f.format):
        return None
    # Some old logs name fewer columns than their format has (the FMT of FMT: "Type,Length,Name,Format").
    f.columns += [f"col{i}" for i in range(len(f.columns), len(f.format))]
    return f


def walk(buf: bytes) -> tuple[dict[int, Format], dict[int, list[int]], Damage]:
    """Every record of the log by its framing: the formats, the body offsets per type, the damage."""
    formats: dict[int, Format] = {}
    bodies: dict[int, list[int]] = {}
    d = Damage(bytes_total=len(buf))
    pos, n = 0, len(buf)
    while pos < n:
        ok = pos + 3 <= n and buf[pos : pos + 2] == HEAD
        typ = buf[pos + 2] if ok else -1
        length = FMT_LEN if typ == FMT_TYPE else (formats[typ].length if typ in formats else 0)
        ok = ok and length > 0
        if ok and pos + length > n:
            d.truncated = f"the log ends inside a {formats[typ].name if typ in formats else 'FMT'} record at byte {pos}"
            break
        if ok and typ == FMT_TYPE:
            f = _fmt(buf[pos + 3 : pos + FMT_LEN])
            if f is None:
                ok = False
            else:
                formats.setdefault(f.type, f)
        if not ok:
            nxt = _resync(buf, pos, formats)
            d.skip(pos, nxt if nxt is not None else n, "bytes that do not frame as DataFlash records")
            if nxt is None:
                break
            pos = nxt
            continue
        if typ != FMT_TYPE:
            bodies.setdefault(typ, []).append(pos + 3)
        d.records_scanned += 1
        pos += length
    d.bytes_scanned = min(pos, n)
    sizes = [formats[t].length for t, b in bodies.items() for _ in b]
    mean = float(np.mean(sizes)) if sizes else None
    for rng in d.skipped:
        rng["estimated_records"] = round(rng["bytes"] / mean) if mean else None
    d.records_lost_estimated = sum(r["estimated_records"] or 0 for r in d.skipped) if mean else None
    d.estimate_basis = "skipped bytes / mean record size" if mean else None
    return formats, bodies, d


def _resync(buf: bytes, pos: int, formats: dict[int, Format]) -> int | None:
    """The next record of a known type that is followed by another record header (or the end)."""
    k = pos
    while True:
        k = buf.find(HEAD, k + 1)
        if k < 0 or k + 3 > len(buf):
            return None
        typ = buf[k + 2]
        length = FMT_LEN if typ == FMT_TYPE else (formats[typ].length if typ in formats else 0)
        if not length:
            continue
        nxt = k + length
        if nxt == len(buf) or (
            nxt + 3 <= len(buf) and buf[nxt : nxt + 2] == HEAD and (buf[nxt + 2] in formats or buf[nxt + 2] == FMT_TYPE)
        ):
            return k


def _snake(name: str) -> str:
    s = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name)
    s = re.sub(r"[^A-Za-z0-9_]", "_", s).lower().strip("_") or "field"
    return s if s[0].isalpha() else f"f_{s}"


def _decode(buf: bytes, f: Format, offsets: list[int]) -> dict[str, np.ndarray]:
    """The records of one type as columns (scaled as pymavlink scales them; strings decoded)."""
    dt = f.dtype()
    assert dt is not None
    size = f.length - 3
    rows = np.frombuffer(b"".join(buf[o : o + size] for o in offsets), dtype=dt)
    out: dict[str, np.ndarray] = {}
    for i, (c, name) in enumerate(zip(f.format, f.columns, strict=True)):
        col = rows[f"f{i}"]
        kind, scale, _ = FORMATS[c]
        if kind.startswith("S"):
            out[name] = np.array([x.rstrip(b"\x00").decode("ascii", "replace") for x in col.tolist()], dtype=object)
        elif scale is not None:
            out[name] = col.astype(np.float64) * scale
        elif c == "g":
            out[name] = col.astype(np.float32)
        else:
            out[name] = col.copy()
    return out


# Fields that may carry a record's time, with their unit in ns: TimeUS is boot time in every log;
# TimeMS is boot time except in old GPS records, where it is GPS time of week and ``T`` is boot
# time. A log's FMTU records (newer logs) name the fields whose unit is seconds ('s').
TIME_FIELDS = {"TimeUS": 1000, "TimeMS": 1_000_000, "T": 1_000_000, "TimeMs": 1_000_000}
MULTIPLIERS = {"F": 1e-6, "C": 1e-3, "B": 1e-2, "A": 1e-1, "0": 1.0, "1": 1.0}  # FMTU MultIds -> s


def _fmtu_time_fields(
    formats: dict[int, Format], decoded: dict[int, dict[str, np.ndarray]]
) -> dict[int, dict[str, int]]:
    """Per message type, its fields that the log's FMTU records give in seconds (unit 's'), with
    their scale to ns."""
    fmtu = next((decoded[t] for t, f in formats.items() if f.name == "FMTU" and t in decoded), None)
    out: dict[int, dict[str, int]] = {}
    if fmtu is None or not {"FmtType", "UnitIds", "MultIds"} <= set(fmtu):
        return out
    for typ, units, mults in zip(fmtu["FmtType"].tolist(), fmtu["UnitIds"], fmtu["MultIds"], strict=True):
        f = formats.get(int(typ))
        if f is None:
            continue
        for col, u, m in zip(f.columns, str(units), str(mults), strict=False):
            if u == "s" and m in MULTIPLIERS:
                out.setdefault(int(typ), {})[col] = round(MULTIPLIERS[m] * 1e9)
    return out


def _clock_fields(
    formats: dict[int, Format], decoded: dict[int, dict[str, np.ndarray]]
) -> tuple[dict[int, tuple[str, np.ndarray]], list[str]]:
    """The boot-clock time field of every timed message type, and notes on the choices made.

    A type with one time field uses it. A type with several (an old GPS record: TimeMS is GPS time
    of week, T is boot time) takes the one whose values lie inside the span the other types agree
    on (the median first and last time of the single-field types)."""
    units = _fmtu_time_fields(formats, decoded)
    cands: dict[int, dict[str, np.ndarray]] = {}
    for typ, cols in decoded.items():
        fields = {**{k: v for k, v in TIME_FIELDS.items() if k in cols}, **units.get(typ, {})}
        if fields:
            cands[typ] = {k: cols[k].astype(np.int64) * scale for k, scale in fields.items() if k in cols}
    single = [next(iter(c.values())) for c in cands.values() if len(c) == 1 and next(iter(c.values())).size]
    lo = float(np.median([v.min() for v in single])) if single else None
    hi = float(np.median([v.max() for v in single])) if single else None
    chosen: dict[int, tuple[str, np.ndarray]] = {}
    notes: list[str] = []
    for typ, c in cands.items():
        if len(c) == 1 or lo is None or hi is None:
            name = "TimeUS" if "TimeUS" in c else next(iter(c))
        else:
            tol = max(10e9, 0.05 * (hi - lo))
            inside = {k: float(((v >= lo - tol) & (v <= hi + tol)).mean()) if v.size else 0.0 for k, v in c.items()}
            name = max(c, key=lambda k: (inside[k], k == "TimeUS"))
            others = [k for k in c if k != name]
            notes.append(
                f"{formats[typ].name}: times from {name} (boot clock: {inside[name]:.0%} inside the log's span); "
                f"{', '.join(others)} kept as fields (not on the boot clock)"
            )
        chosen[typ] = (name, c[name])
    return chosen, notes


def _param(streams: dict[str, tuple[np.ndarray, dict[str, np.ndarray], str]], name: str) -> float | None:
    """A parameter's first logged value (PARM records), None where the log has none."""
    cols = streams.get("PARM", (None, {}, ""))[1]
    names, values = cols.get("Name"), cols.get("Value")
    if names is None or values is None:
        return None
    hit = np.flatnonzero(np.asarray(names).astype(str) == name)
    return float(values[hit[0]]) if hit.size and np.isfinite(values[hit[0]]) else None


def read(path: Path, mapping: Mapping | None, opts: Any = None) -> Source:
    buf = file_bytes(path)
    formats, bodies, damage = walk(buf)
    if not formats:
        raise IngestError(f"{path}: no FMT record: not a DataFlash log")
    src = Source(path, NAME, clock="autopilot boot time")
    src.damage = damage
    # Times of every record in file order, so that untimed records can take the last one before.
    decoded = {typ: _decode(buf, formats[typ], offs) for typ, offs in bodies.items()}
    clocks, clock_notes = _clock_fields(formats, decoded)
    src.notes.extend(clock_notes)
    timed = [(np.asarray(bodies[typ]), t) for typ, (_, t) in clocks.items()]  # (body offsets, times)
    all_off = np.concatenate([o for o, _ in timed]) if timed else np.zeros(0, dtype=np.int64)
    all_t = np.concatenate([t for _, t in timed]) if timed else np.zeros(0, dtype=np.int64)
    order = np.argsort(all_off)
    all_off, all_t = all_off[order], all_t[order]
    if all_t.size:
        all_t = np.maximum.accumulate(all_t)  # "the last timed record before"
    streams: dict[str, tuple[np.ndarray, dict[str, np.ndarray], str]] = {}
    for typ, offs in sorted(bodies.items(), key=lambda x: formats[x[0]].name):
        f = formats[typ]
        cols = decoded[typ]
        field_name, t = clocks.get(typ, ("", None))
        base = f"{field_name} (autopilot boot time)"
        if t is None:
            idx = np.searchsorted(all_off, np.asarray(offs), side="right") - 1
            # before the first timed record: that record's time (a log's header, not boot time 0)
            t = (all_t[np.clip(idx, 0, all_t.size - 1)] if all_t.size else np.zeros(len(offs))).astype(np.int64)
            base = (
                "the time of the last timed record before it (the record has no time field; the first one's before it)"
            )
        names: dict[str, str] = {}
        items = []
        for c, col in zip(f.format, f.columns, strict=True):
            fname = _snake(col)
            while fname in names.values():
                fname += "_"
            names[col] = fname
            items.append((FORMATS[c][2], fname))
        msgtype = f"dataflash_msgs/msg/{re.sub(r'[^A-Za-z0-9]', '', f.name.title()) or 'Record'}"
        cdr.define(msgtype, items)
        topic = src.source_topic(f.name)
        out = {"log_time": t, **{names[k]: v for k, v in cols.items()}}
        src.add(topic, out, read=len(offs), msgtype=msgtype, source=f.name, kind="source", time_base=base)
        streams[f.name] = (t, cols, base)
    for typ, f in formats.items():
        if typ not in bodies and f.name != "FMT":
            src.not_written.append(
                {"source": f.name, "type": "", "reason": "defined by an FMT record, no records in the log"}
            )
    sysid = _param(streams, "SYSID_THISMAV")
    if sysid is not None:
        src.vehicle[MAVLINK_ID] = str(int(sysid))
    cands = _imu_candidates(streams)
    if "GPS" in streams:
        cands.append(_gps(streams["GPS"]))
    if not any(c.contract == "/imu" for c in cands):
        src.notes.append("no IMU records: no /imu (every message type is kept under its own name)")
    derive(src, cands, opts)
    return src


def _imu_candidates(streams: dict[str, tuple[np.ndarray, dict[str, np.ndarray], str]]) -> list[Candidate]:
    att = streams.get("ATT")
    out = []
    sets: list[tuple[str, np.ndarray, dict[str, np.ndarray]]] = []
    for name in ("IMU", "IMU2", "IMU3"):
        if name not in streams:
            continue
        t, cols, base = streams[name]
        if not all(k in cols for k in ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")):
            continue
        if "I" in cols and np.unique(cols["I"]).size > 1:
            for inst in np.unique(cols["I"]).tolist():
                sel = cols["I"] == inst
                sets.append((f"{name}[I={inst}]", t[sel], {k: v[sel] for k, v in cols.items()}))
        else:
            sets.append((name, t, cols))
    for name, t, cols in sets:
        gyro = np.column_stack([cols[k] for k in ("GyrX", "GyrY", "GyrZ")]).astype(np.float64)
        acc = np.column_stack([cols[k] for k in ("AccX", "AccY", "AccZ")]).astype(np.float64)
        r = None
        if att is not None and all(k in att[1] for k in ("Roll", "Pitch", "Yaw")):
            ta, ac, _ = att
            idx = nearest_before(ta, t)
            r = matrices_from_rpy(*(np.radians(ac[k].astype(np.float64)[idx]) for k in ("Roll", "Pitch", "Yaw")))
        imu_cols = imu_from_frd(t, gyro, acc, r)
        if r is None:
            imu_cols.pop("orientation.w", None)
        out.append(Candidate(name, "/imu", "sensor_msgs/msg/Imu", imu_cols, int(t.size), base))
    return out


def _gps(stream: tuple[np.ndarray, dict[str, np.ndarray], str]) -> Candidate:
    t, cols, base = stream
    lat = cols.get("Lat", np.zeros(t.size))
    lon = cols.get("Lng", cols.get("Lon", np.zeros(t.size)))
    alt = cols.get("Alt", np.zeros(t.size)).astype(np.float64)
    fix = cols.get("Status", np.full(t.size, 3))
    out = {
        "log_time": t,
        "header.stamp": t,
        "header.frame_id": "gps",
        "status.status": np.where(np.asarray(fix) >= 3, 0, -1).astype(np.int8),
        "status.service": 1,
        "latitude": np.asarray(lat, dtype=np.float64),
        "longitude": np.asarray(lon, dtype=np.float64),
        "altitude": alt,
        "position_covariance_type": 0,
    }
    return Candidate(
        "GPS",
        "/gps",
        "sensor_msgs/msg/NavSatFix",
        out,
        int(t.size),
        base,
    )
