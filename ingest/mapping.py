"""Mappings: how the columns of a table (CSV, MATLAB export) become contract topics and fields.

A mapping is a TOML file (shipped ones live in ``ingest/mappings/``):

    format = "csv"
    [csv]                        # header = true|false, delimiter = "," (default: sniffed)
    [time]                       # column = "t", unit = "ns|us|ms|s|iso8601"  -- or --  period_s = 0.3
    [stamp]                      # optional second clock: sec = "secs", nsec = "nsecs"
    [frame]                      # convention = "flu|rfu|frd|enu|ned", rotation_deg = [roll, pitch, yaw]
    [static_tf.imu_link]         # optional: sensor frames, written as /tf_static
    parent = "base_link"         # xyz in m, rpy_deg = [roll, pitch, yaw] in degrees
    xyz = [0.0, 0.0, 0.3]
    [[topic]]
    name = "/imu"                # a contract topic (or give type = "pkg/msg/Type")
    [topic.fields]
    "linear_acceleration.x" = { column = "x#3", unit = "m/s^2" }   # "#3": third column named x
    "angular_velocity.z" = "z#2"                                     # a bare string: the column
    "velocity" = { columns = ["left", "right"], unit = "rad/s" }    # an array field
    "orientation_covariance" = { column = "cov", list = 9 }          # a quoted list cell
    "attitude.yaw" = { column = "2", unit = "deg" }                  # roll/pitch/yaw -> orientation
    "range" = { column = "3", unit = "cm", no_echo = [523, 528] }    # readings in [a, b] -> +inf
    "velocity" = { columns = ["0", "1"], derivative = true, scale = 0.01 }  # counts -> rate
    [topic.constants]
    "name" = ["left", "right"]

For bags (format = "rosbag") a ``[topics]`` table maps source topics to contract topics over the
defaults by type, e.g. ``"/vehicle/imu/data" = "/imu"``.

Units: SI inside. Angles deg|rad, rates deg/s|rad/s, accelerations g|m/s^2, lengths mm|cm|m,
speeds m/s|cm/s|mm/s|km/h. Unknown keys, units and columns are errors naming the place.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import IngestError, Source, time_base
from workbench.core.config import G
from workbench.core.contract import MSGDEFS, TOPIC_BY_NAME
from workbench.core.errors import ContractError
from workbench.core.files import read_toml
from workbench.core.frames import Transform, parse_static
from workbench.core.rotations import matrix_from_rpy, quat_from_euler, quat_from_matrices, quat_to_matrix

UNITS: dict[str, float] = {
    "": 1.0,
    "1": 1.0,
    "m/s^2": 1.0,
    "g": G,
    "mg": G / 1000.0,
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "rad/s": 1.0,
    "deg/s": math.pi / 180.0,
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "m/s": 1.0,
    "cm/s": 0.01,
    "mm/s": 0.001,
    "km/h": 1000.0 / 3600.0,
    "us": 1e-6,
    "ms": 1e-3,
    "s": 1.0,
}
TIME_UNITS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}
CONVENTIONS = ("flu", "rfu", "frd", "enu", "ned")
# base_link (x forward, y left, z up) from each body convention.
BODY_TO_FLU = {
    "flu": np.eye(3),
    "rfu": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # x right, y forward, z up
    "frd": np.diag([1.0, -1.0, -1.0]),  # x forward, y right, z down (PX4, ArduPilot)
}
TOP_KEYS = {"format", "csv", "time", "stamp", "frame", "topic", "topics", "description", "source", "static_tf"}


@dataclass(frozen=True)
class FieldMap:
    target: str
    columns: tuple[str, ...]
    unit: float = 1.0
    list_len: int | None = None
    no_echo: tuple[float, float] | None = None
    derivative: bool = False
    scale: float = 1.0


@dataclass(frozen=True)
class TopicMap:
    name: str
    msgtype: str
    fields: tuple[FieldMap, ...]
    constants: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Mapping:
    path: str
    format: str
    header: bool = True
    delimiter: str | None = None
    time_column: str | None = None
    time_unit: str = "s"
    period_s: float | None = None
    start_ns: int = 0
    stamp_sec: str | None = None
    stamp_nsec: str | None = None
    convention: str = "flu"
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    topics: tuple[TopicMap, ...] = ()
    topic_map: tuple[tuple[str, str], ...] = ()  # bags: (source topic, contract topic), over the defaults
    static_tf: tuple[Transform, ...] = ()  # sensor frames of the rig: written as /tf_static

    def columns_needed(self) -> set[str]:
        need = {c for t in self.topics for f in t.fields for c in f.columns}
        for c in (self.time_column, self.stamp_sec, self.stamp_nsec):
            if c:
                need.add(c)
        return need


def _err(path: str, where: str, what: str) -> IngestError:
    return IngestError(f"{path}: mapping key '{where}': {what}")


FORMAT_NAMES = ("csv", "mat", "rosbag", "ulog", "dataflash", "witmotion")
SECTION_KEYS = {
    "csv": {"header", "delimiter"},
    "time": {"column", "unit", "period_s", "start_ns"},
    "stamp": {"sec", "nsec"},
    "frame": {"convention", "rotation_deg"},
}
FIELD_KEYS = {"column", "columns", "unit", "list", "no_echo", "derivative", "scale"}
MAX_PERIOD_S = 3600.0


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _table(path: str, where: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _err(path, where, f"must be a table, got {type(value).__name__}")
    known = SECTION_KEYS.get(where)
    if known is not None:
        extra = sorted(set(value) - known)
        if extra:
            raise _err(path, f"{where}.{extra[0]}", f"unknown key (known: {', '.join(sorted(known))})")
    return value


def _column(path: str, where: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int) or (isinstance(value, str) and not value):
        raise _err(
            path, where, f"must name a column (a string, or an integer for files without a header), got {value!r}"
        )
    return str(value)


def _constant(path: str, where: str, value: Any) -> Any:
    if isinstance(value, bool | str) or _finite(value):
        return value
    if isinstance(value, list) and len(value) <= 4096 and all(isinstance(v, str) or _finite(v) for v in value):
        return value
    raise _err(path, where, f"must be a number, a string, true/false or a list of numbers or strings, got {value!r}")


def _field(path: str, fw: str, target: str, spec: Any) -> FieldMap:
    if isinstance(spec, str | int) and not isinstance(spec, bool):
        spec = {"column": spec}
    if not isinstance(spec, dict):
        raise _err(path, fw, "must be a column name or a table")
    extra = sorted(set(spec) - FIELD_KEYS)
    if extra:
        raise _err(path, f"{fw}.{extra[0]}", f"unknown key (known: {', '.join(sorted(FIELD_KEYS))})")
    if "columns" in spec:
        if not isinstance(spec["columns"], list) or not 1 <= len(spec["columns"]) <= 64:
            raise _err(path, f"{fw}.columns", "must be a list of 1 to 64 column names")
        cols = [_column(path, f"{fw}.columns", c) for c in spec["columns"]]
    elif "column" in spec:
        cols = [_column(path, f"{fw}.column", spec["column"])]
    else:
        raise _err(path, fw, 'needs column = "..." or columns = [...]')
    u = spec.get("unit", "")
    if not isinstance(u, str) or u not in UNITS:
        raise _err(path, f"{fw}.unit", f"unknown unit {u!r} (known: {', '.join(k for k in UNITS if k)})")
    lst = spec.get("list")
    if lst is not None and (isinstance(lst, bool) or not isinstance(lst, int) or not 1 <= lst <= 1024):
        raise _err(path, f"{fw}.list", f"must be the number of values in the cell, 1..1024, got {lst!r}")
    ne = spec.get("no_echo")
    if ne is not None and not (
        isinstance(ne, list) and len(ne) == 2 and all(_finite(x) for x in ne) and ne[0] <= ne[1]
    ):
        raise _err(path, f"{fw}.no_echo", f"must be [low, high], two numbers with low <= high, got {ne!r}")
    der = spec.get("derivative", False)
    if not isinstance(der, bool):
        raise _err(path, f"{fw}.derivative", f"must be true or false, got {der!r}")
    scale = spec.get("scale", 1.0)
    if not _finite(scale) or scale == 0:
        raise _err(path, f"{fw}.scale", f"must be a finite non-zero number, got {scale!r}")
    return FieldMap(
        target,
        tuple(cols),
        UNITS[u],
        lst,
        (float(ne[0]), float(ne[1])) if ne else None,
        der,
        float(scale),
    )


def _parse_time(path: str, time: dict[str, Any]) -> tuple[Any, str | None, str, int]:
    """[time]: period_s, column, unit and start_ns, checked."""
    period = time.get("period_s")
    if period is not None and (not _finite(period) or not 0 < period <= MAX_PERIOD_S):
        raise _err(path, "time.period_s", f"must be a number of seconds in (0, {MAX_PERIOD_S:g}], got {period!r}")
    column = time.get("column")
    if column is not None:
        column = _column(path, "time.column", column)
    unit = time.get("unit", "s")
    if not isinstance(unit, str) or unit not in (*TIME_UNITS, "iso8601"):
        raise _err(path, "time.unit", f"unknown time unit {unit!r} (use ns, us, ms, s or iso8601)")
    start_ns = time.get("start_ns", 0)
    if isinstance(start_ns, bool) or not isinstance(start_ns, int) or not 0 <= start_ns < 2**62:
        raise _err(path, "time.start_ns", f"must be a non-negative integer of nanoseconds, got {start_ns!r}")
    return period, column, unit, start_ns


def _parse_topic(path: str, where: str, t: Any) -> TopicMap:
    """One [[topic]] table: its name, type, fields and constants, checked."""
    if not isinstance(t, dict):
        raise _err(path, where, "must be a table")
    extra = sorted(set(t) - {"name", "type", "fields", "constants"})
    if extra:
        raise _err(path, f"{where}.{extra[0]}", "unknown key (known: constants, fields, name, type)")
    name = t.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"(/[A-Za-z0-9_]+)+", name):
        raise _err(path, f"{where}.name", f"each topic needs a name like /imu or /sonar/rear, got {name!r}")
    msgtype = t.get("type") or (TOPIC_BY_NAME[name].msgtype if name in TOPIC_BY_NAME else None)
    if msgtype is None:
        raise _err(path, f"{where}.type", f"{name} is not a contract topic: give its message type")
    if not isinstance(msgtype, str) or msgtype not in MSGDEFS:
        raise _err(path, f"{where}.type", f"unknown message type {msgtype!r} (known: {', '.join(sorted(MSGDEFS))})")
    fdefs = t.get("fields", {})
    if not isinstance(fdefs, dict):
        raise _err(path, f"{where}.fields", "must be a table")
    fields = [_field(path, f"{where}.fields.{target}", target, spec) for target, spec in fdefs.items()]
    consts = t.get("constants", {})
    if not isinstance(consts, dict):
        raise _err(path, f"{where}.constants", "must be a table")
    constants = {k: _constant(path, f"{where}.constants.{k}", v) for k, v in consts.items()}
    return TopicMap(name, msgtype, tuple(fields), constants)


def parse_mapping(table: dict[str, Any], path: str = "<mapping>") -> Mapping:
    """Check every key and value of a mapping (one line naming the key for anything wrong)."""
    unknown = set(table) - TOP_KEYS
    if unknown:
        raise _err(path, sorted(unknown)[0], f"unknown key (known: {', '.join(sorted(TOP_KEYS))})")
    fmt = table.get("format")
    if not isinstance(fmt, str) or fmt not in FORMAT_NAMES:
        raise _err(path, "format", f"must name the ingester ({', '.join(FORMAT_NAMES)}), got {fmt!r}")
    for key in ("description",):
        if key in table and not isinstance(table[key], str):
            raise _err(path, key, "must be a string")
    pats = table.get("source", [])
    if not (isinstance(pats, str) or (isinstance(pats, list) and all(isinstance(x, str) for x in pats))):
        raise _err(path, "source", "must be a file-name pattern or a list of them")
    csv = _table(path, "csv", table.get("csv", {}))
    time = _table(path, "time", table.get("time", {}))
    stamp = _table(path, "stamp", table.get("stamp", {}))
    frame = _table(path, "frame", table.get("frame", {}))
    header = csv.get("header", True)
    if not isinstance(header, bool):
        raise _err(path, "csv.header", f"must be true or false, got {header!r}")
    delim = csv.get("delimiter")
    if delim is not None and not (isinstance(delim, str) and len(delim) == 1 and delim not in '"\r\n'):
        raise _err(path, "csv.delimiter", f'must be one character (e.g. "," or "\\t"), got {delim!r}')
    period, column, unit, start_ns = _parse_time(path, time)
    if period is None and column is None and fmt in ("csv", "mat"):
        raise _err(path, "time", 'give column = "..." or period_s = ...')
    for key in ("sec", "nsec"):
        if key in stamp:
            _column(path, f"stamp.{key}", stamp[key])
    conv = frame.get("convention", "flu")
    if conv not in CONVENTIONS:
        raise _err(path, "frame.convention", f"unknown convention {conv!r} (use {', '.join(CONVENTIONS)})")
    rot = frame.get("rotation_deg", [0.0, 0.0, 0.0])
    if not (isinstance(rot, list) and len(rot) == 3 and all(_finite(x) and abs(x) <= 360 for x in rot)):
        raise _err(path, "frame.rotation_deg", "must be [roll, pitch, yaw] in degrees, each within +-360")
    raw_topics = table.get("topic", [])
    if not isinstance(raw_topics, list):
        raise _err(path, "topic", "must be an array of tables ([[topic]])")
    topics = [_parse_topic(path, f"topic[{i}]", t) for i, t in enumerate(raw_topics)]
    if not topics and fmt in ("csv", "mat"):
        raise _err(path, "topic", f"a {fmt} mapping needs at least one [[topic]]")
    tmap = table.get("topics", {})
    if not isinstance(tmap, dict) or not all(
        isinstance(k, str) and isinstance(v, str) and v in TOPIC_BY_NAME for k, v in tmap.items()
    ):
        raise _err(path, "topics", 'must map source topics to contract topics, e.g. "/vehicle/imu/data" = "/imu"')
    try:
        static = parse_static(_table(path, "static_tf", table.get("static_tf", {})), "static_tf")
    except ContractError as err:
        raise _err(path, "static_tf", str(err)) from err
    return Mapping(
        static_tf=tuple(static),
        path=path,
        format=fmt,
        header=header,
        delimiter=delim,
        time_column=column,
        time_unit=unit,
        period_s=float(period) if period is not None else None,
        start_ns=start_ns,
        stamp_sec=str(stamp["sec"]) if "sec" in stamp else None,
        stamp_nsec=str(stamp["nsec"]) if "nsec" in stamp else None,
        convention=conv,
        rotation_deg=(float(rot[0]), float(rot[1]), float(rot[2])),
        topics=tuple(topics),
        topic_map=tuple((k, v) for k, v in tmap.items()),
    )


def load_mapping(path: str | Path) -> Mapping:
    p = Path(path)
    return parse_mapping(read_toml(p, "mapping", IngestError), str(p))


# ------------------------------------------------------------------------ applying a mapping


def parse_times(values: list[str] | np.ndarray, unit: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (int64 ns) and a validity mask from text or numbers in ``unit``."""
    n = len(values)
    out = np.zeros(n, dtype=np.int64)
    ok = np.ones(n, dtype=bool)
    for i, v in enumerate(values):
        try:
            if unit == "iso8601":
                out[i] = int(datetime.fromisoformat(str(v).strip().replace("Z", "+00:00")).timestamp() * 1e6) * 1000
            elif unit == "ns":
                out[i] = int(str(v).strip())
            else:
                text = str(v).strip()
                if "." in text or "e" in text.lower():
                    whole, _, frac = text.partition(".")
                    if "e" in text.lower():
                        out[i] = round(float(text) * TIME_UNITS[unit])
                    else:
                        digits = (frac + "000000000")[:9]
                        out[i] = int(whole or "0") * TIME_UNITS[unit] + int(digits) * TIME_UNITS[unit] // 1_000_000_000
                else:
                    out[i] = int(text) * TIME_UNITS[unit]
        except (ValueError, OverflowError):
            ok[i] = False
    return out, ok


def to_base_link(cols: dict[str, Any], convention: str, rotation_deg: tuple[float, float, float], where: str) -> None:
    """Rotate an Imu's vectors (and orientation) into base_link, in place.

    Body conventions (flu, rfu, frd) are a fixed axis permutation. World conventions (enu, ned)
    mean the vectors are given in the world frame: they are rotated into the body with the
    record's own orientation, which must then be mapped too. ``rotation_deg`` corrects an IMU
    mounted rotated (roll, pitch, yaw of the sensor in base_link).
    """
    vec_keys = [k for k in ("angular_velocity", "linear_acceleration") if any(f"{k}.{a}" in cols for a in "xyz")]
    n = int(np.asarray(cols["log_time"]).size)
    for k in vec_keys:  # a component the source lacks is zero
        for a in "xyz":
            cols.setdefault(f"{k}.{a}", np.zeros(n))
    mount = matrix_from_rpy(*(math.radians(a) for a in rotation_deg))
    if convention in BODY_TO_FLU:
        rot = BODY_TO_FLU[convention] @ mount
        for k in vec_keys:
            with np.errstate(invalid="ignore"):  # inf values stay non-finite and are quarantined later
                v = np.column_stack([np.asarray(cols[f"{k}.{a}"], dtype=np.float64) for a in "xyz"]) @ rot.T
            for i, a in enumerate("xyz"):
                cols[f"{k}.{a}"] = v[:, i]
        return
    if "orientation.w" not in cols:
        raise IngestError(
            f"{where}: {convention} vectors need the attitude (orientation or attitude.*) to reach base_link"
        )
    q = np.column_stack([np.asarray(cols[f"orientation.{a}"], dtype=np.float64) for a in "xyzw"])
    r_wb = quat_to_matrix(q)  # world (ENU or NED) from sensor body
    for k in vec_keys:
        v = np.column_stack([np.asarray(cols[f"{k}.{a}"], dtype=np.float64) for a in "xyz"])
        body = np.einsum("nji,nj->ni", r_wb, v)  # R^T v: into the sensor body frame
        body = body @ mount.T
        if convention == "ned":
            body = body @ BODY_TO_FLU["frd"].T
        for i, a in enumerate("xyz"):
            cols[f"{k}.{a}"] = body[:, i]


def _field_values(
    fm: FieldMap, table: dict[str, Any], n_rows: int, t: np.ndarray, ok: np.ndarray, why: np.ndarray
) -> np.ndarray:
    """One field's values in SI units from its columns (numbers, or list cells of a fixed
    length; a no-echo band becomes inf; a derivative where the mapping asks for one). A cell
    that is not a number marks its row not ``ok``, with the reason in ``why``."""
    parts = []
    for c in fm.columns:
        vals = np.full(n_rows, np.nan)
        if fm.list_len:
            arr = np.full((n_rows, fm.list_len), np.nan)
            for i, cell in enumerate(table[c]):
                items = str(cell).strip().strip("[]()").replace(";", ",").split(",")
                try:
                    v = [float(x) for x in items if x.strip()]
                except ValueError:
                    v = []
                if len(v) == fm.list_len:
                    arr[i] = v
                elif ok[i]:
                    ok[i] = False
                    why[i] = f"list cell {c} does not hold {fm.list_len} numbers"
            parts.append(arr * fm.unit * fm.scale)
            continue
        for i, cell in enumerate(table[c]):
            try:
                vals[i] = float(cell)
            except (TypeError, ValueError):
                if ok[i]:
                    ok[i] = False
                    why[i] = f"column {c} is not a number"
        if fm.no_echo is not None:
            lo, hi = fm.no_echo
            vals = np.where((vals >= lo) & (vals <= hi), np.inf, vals)
        parts.append(vals * fm.unit * fm.scale)
    value = parts[0] if len(parts) == 1 and not fm.list_len else np.column_stack(parts) if not fm.list_len else parts[0]
    if fm.derivative:
        dt = np.diff(t).astype(np.float64) / 1e9
        d = np.diff(value, axis=0) / np.where(dt > 0, dt, np.nan).reshape(-1, *([1] * (value.ndim - 1)))
        value = np.concatenate([d[:1] * 0.0, d]) if d.size else value * 0.0
    return value


def _clocks(
    mapping: Mapping, table: dict[str, list[str]] | dict[str, Any], n_rows: int, row_ok: np.ndarray, src: Source
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, str, int | None]:
    """Each row's time (t, readable), header stamp, log and publish times, the time base and the
    stamps' offset from the log clock."""
    # Time base: the mapping's clock, or the header stamps where they are sane (ingest.base.time_base).
    if mapping.period_s is not None:
        t = mapping.start_ns + np.arange(n_rows, dtype=np.int64) * round(mapping.period_s * 1e9)
        t_ok = np.ones(n_rows, dtype=bool)
        src.clock = f"fixed period of {mapping.period_s:g} s"
    else:
        assert mapping.time_column is not None
        t, t_ok = parse_times(table[mapping.time_column], mapping.time_unit)
        src.clock = mapping.time_column
    stamp = None
    log_t, pub_t, base, offset = t, t, src.clock, None
    if mapping.stamp_sec:
        sec, ok1 = parse_times(table[mapping.stamp_sec], "s")
        nsec, ok2 = (
            parse_times(table[mapping.stamp_nsec], "ns")
            if mapping.stamp_nsec
            else (np.zeros(n_rows, np.int64), np.ones(n_rows, bool))
        )
        stamp = sec + nsec
        good = ok1 & ok2 & t_ok & row_ok
        if good.any():
            lt, pt, base, offset = time_base(t[good], stamp[good])
            log_t, pub_t = t.copy(), t.copy()
            log_t[good], pub_t[good] = lt, pt
            src.clock_offset_ns = offset
            src.notes.append(
                f"header stamps run {(offset or 0) / 1e9:+.3f} s from the log clock {src.clock}; time base: {base}"
            )
    return t, t_ok, stamp, log_t, pub_t, base, offset


def apply(
    mapping: Mapping,
    table: dict[str, list[str]] | dict[str, Any],
    src: Source,
    n_rows: int,
    row_ok: np.ndarray,
    *,
    reasons: list[str] | None = None,
    lines: list[int] | None = None,
) -> None:
    """Turn the named columns of a parsed table into the mapping's topics on ``src``. ``reasons``
    says why a row that is not ``row_ok`` is unusable, ``lines`` where each row is in the file."""
    where = [f"line {n}" for n in lines] if lines is not None else [f"row {i + 1}" for i in range(n_rows)]
    t, t_ok, stamp, log_t, pub_t, base, offset = _clocks(mapping, table, n_rows, row_ok, src)
    for tm in mapping.topics:
        cols: dict[str, Any] = {}
        ok = row_ok & t_ok
        why = np.full(n_rows, "", dtype=object)
        why[~row_ok] = [(reasons[i] if reasons and reasons[i] else "malformed line") for i in np.nonzero(~row_ok)[0]]
        why[row_ok & ~t_ok] = "unreadable timestamp"
        reasons_t = why
        attitude: dict[str, np.ndarray] = {}
        for fm in tm.fields:
            value = _field_values(fm, table, n_rows, t, ok, reasons_t)
            if fm.target.startswith("attitude."):
                attitude[fm.target.split(".", 1)[1]] = value
            else:
                cols[fm.target] = value
        if attitude:
            z = np.zeros(n_rows)
            q = quat_from_euler(attitude.get("roll", z), attitude.get("pitch", z), attitude.get("yaw", z))
            for i, a in enumerate("xyzw"):
                cols[f"orientation.{a}"] = q[:, i]
        for k, v in tm.constants.items():
            cols[k] = v
        if stamp is not None and tm.msgtype != "tf2_msgs/msg/TFMessage":
            cols["header.stamp"] = stamp
        elif "header.stamp" not in cols:
            cols["header.stamp"] = t
        bad_idx = np.nonzero(~ok)[0]
        for i in bad_idx[:2000].tolist():
            src.reject(tm.name, where[i], str(reasons_t[i]) or "unusable record")
        for i in bad_idx[2000:].tolist():
            src.reject(tm.name, "", str(reasons_t[i]) or "unusable record")
        keep = ok
        out = {"log_time": log_t[keep]}
        if mapping.stamp_sec:
            out["publish_time"] = pub_t[keep]
        for k, v in cols.items():
            if isinstance(v, np.ndarray) and v.shape[:1] == (n_rows,):
                out[k] = v[keep]
            else:
                out[k] = v
        if tm.msgtype == "sensor_msgs/msg/Imu":
            to_base_link(out, mapping.convention, mapping.rotation_deg, f"{src.path} topic {tm.name}")
        st = src.add(
            tm.name,
            out,
            read=n_rows,
            msgtype=tm.msgtype,
            source=f"columns {', '.join(sorted({c for f in tm.fields for c in f.columns}))}",
            time_base=base,
        )
        st.stamp_offset_ns = offset


def imu_from_frd(
    t: np.ndarray, gyro_frd: np.ndarray, acc_frd: np.ndarray, r_ned_frd: np.ndarray | None
) -> dict[str, Any]:
    """Imu columns in base_link (FLU) from autopilot data: body FRD vectors, attitude NED-from-FRD.

    The orientation is re-expressed as ENU-from-FLU (REP-103); without attitude it is left unit.
    """
    flip = BODY_TO_FLU["frd"]
    g = gyro_frd @ flip.T
    a = acc_frd @ flip.T
    cols: dict[str, Any] = {"log_time": t, "header.stamp": t}
    for i, ax in enumerate("xyz"):
        cols[f"angular_velocity.{ax}"] = g[:, i]
        cols[f"linear_acceleration.{ax}"] = a[:, i]
    if r_ned_frd is not None:
        ned_to_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        r = ned_to_enu @ r_ned_frd @ flip  # ENU from FLU
        q = quat_from_matrices(r)
        for i, ax in enumerate("xyzw"):
            cols[f"orientation.{ax}"] = q[:, i]
    else:
        cols["orientation.w"] = 1.0
    return cols


def nearest_before(t_src: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Index of the last source sample at or before each query time (0 before the first)."""
    return np.clip(np.searchsorted(t_src, t_query, side="right") - 1, 0, max(0, t_src.size - 1))
