"""CDR (XCDR1, little endian) encoding of the contract's ROS 2 messages, per message and in columns.

Messages are addressed by *flat field names*: ``header.stamp`` (an int64 nanosecond time: a
``builtin_interfaces/Time`` is always exposed as one integer), ``orientation.x``,
``orientation_covariance`` (a fixed array), ``transforms.0.transform.translation.x`` (element 0
of a sequence of messages). Sequences and arrays of primitives are one field holding an array.

The column path relies on one observation: on a channel, the messages a robot logs nearly always
share one byte layout (same frame_id, same joint names, same array lengths). A layout is computed
from the first message of a batch, checked against every other one (the bytes of strings and
sequence lengths must match), and then the whole batch is encoded or decoded as one numpy
structured array. Messages that do not share the layout take the per-message path.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from workbench.core.contract import MSGDEFS, PRIMITIVES, resolve_type
from workbench.core.errors import ContractError

CDR_HEADER = b"\x00\x01\x00\x00"  # CDR_LE encapsulation
TIME_TYPE = "builtin_interfaces/msg/Time"

_NUMPY = {
    "bool": "?",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}
_STRUCT = {
    "bool": "?",
    "byte": "B",
    "char": "B",
    "int8": "b",
    "uint8": "B",
    "int16": "h",
    "uint16": "H",
    "int32": "i",
    "uint32": "I",
    "int64": "q",
    "uint64": "Q",
    "float32": "f",
    "float64": "d",
}


class CdrError(ContractError):
    """A payload does not decode as its declared type, or values do not fit it."""


@dataclass(frozen=True)
class FieldDef:
    name: str
    type: str  # a primitive name or a full message type
    array: int | None  # None = scalar, k >= 0 = fixed array of k, -1 = unbounded sequence

    @property
    def primitive(self) -> bool:
        return self.type in PRIMITIVES


# Definitions of types outside the contract, registered from the schemas of files being read.
_FOREIGN: dict[str, str] = {}
_SEPARATOR = "=" * 80


def _definition(msgtype: str) -> str | None:
    return MSGDEFS.get(msgtype) or _FOREIGN.get(msgtype)


def known(msgtype: str) -> bool:
    """Whether ``msgtype`` can be encoded and decoded (a contract type, or one registered)."""
    if _definition(msgtype) is None:
        return False
    try:
        fields = fields_of(msgtype)
    except ContractError:
        return False
    return all(f.primitive or f.type == TIME_TYPE or known(f.type) for f in fields)


def _full_name(name: str) -> str:
    parts = name.strip().split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) >= 2 else name.strip()


def register_schema(msgtype: str, text: str) -> None:
    """Register the types of a ros2msg schema bundle (a definition followed by its dependencies,
    each after a line of '=' and 'MSG: pkg/Name'). Contract types keep their definitions; a type
    registered before with another definition takes this one (the file being read wins)."""
    blocks = text.split(_SEPARATOR)
    defs = {_full_name(msgtype): blocks[0]}
    for block in blocks[1:]:
        lines = block.strip("\n").splitlines()
        if lines and lines[0].startswith("MSG:"):
            defs[_full_name(lines[0][4:])] = "\n".join(lines[1:]) + "\n"
    changed = False
    for name, body in defs.items():
        if name in MSGDEFS:
            continue
        if _FOREIGN.get(name) is not None and _norm(_FOREIGN[name]) != _norm(body):
            changed = True  # another file defines the type otherwise: the file being read wins
        _FOREIGN[name] = body
    if changed:
        fields_of.cache_clear()


def _norm(text: str) -> list[str]:
    return [ln.split("#", 1)[0].strip() for ln in text.splitlines() if ln.split("#", 1)[0].strip()]


def define(msgtype: str, fields: list[tuple[str, str]]) -> str:
    """Register a generated message type from (type, name) pairs (types as in a .msg file, e.g.
    ``float32[4]``); returns its definition text."""
    text = "".join(f"{typ} {name}\n" for typ, name in fields)
    register_schema(msgtype, text)
    return text


@cache
def fields_of(msgtype: str) -> tuple[FieldDef, ...]:
    """Parse the definition of ``msgtype`` (constants, default values and comments are skipped)."""
    definition = _definition(msgtype)
    if definition is None:
        raise ContractError(f"unknown message type {msgtype!r}")
    pkg = msgtype.split("/", maxsplit=1)[0]
    out: list[FieldDef] = []
    for raw in definition.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        typ, rest = line.split(None, 1)
        name = rest.split()[0]
        if re.match(r"^\w+\s*=", rest):
            continue  # a constant
        array: int | None = None
        if "[" in typ:
            typ, bracket = typ.split("[", 1)
            size = bracket.rstrip("]")
            array = -1 if size == "" or size.startswith("<=") else int(size)
        if "<=" in typ:
            typ = typ.split("<=")[0]  # bounded string
        full = typ if typ in PRIMITIVES else resolve_type(typ, pkg)
        out.append(FieldDef(name, full, array))
    return tuple(out)


def _align(pos: int, size: int) -> int:
    """Align ``pos`` (an offset in the payload, header included) to ``size`` past the header."""
    rel = pos - 4
    return pos + (-rel % size)


# ---------------------------------------------------------------- per-message encode and decode


class _Enc:
    def __init__(self) -> None:
        self.buf = bytearray(CDR_HEADER)

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf.extend(b"\x00" * pad)

    def prim(self, typ: str, value: Any) -> None:
        size = struct.calcsize(_STRUCT[typ])
        self.align(size)
        try:
            self.buf.extend(struct.pack("<" + _STRUCT[typ], value))
        except struct.error as err:
            raise CdrError(f"value {value!r} does not fit {typ}: {err}") from err

    def prims(self, typ: str, values: Any) -> None:
        arr = np.asarray(values, dtype=_NUMPY[typ])
        if arr.size:
            self.align(arr.dtype.itemsize)
            self.buf.extend(arr.tobytes())

    def string(self, value: str) -> None:
        data = value.encode("utf-8")
        self.prim("uint32", len(data) + 1)
        self.buf.extend(data + b"\x00")


def _seq_count(flat: dict[str, Any], name: str) -> int:
    prefix = name + "."
    idx = [int(k[len(prefix) :].split(".")[0]) for k in flat if k.startswith(prefix)]
    return max(idx) + 1 if idx else 0


def _encode_fields(enc: _Enc, msgtype: str, flat: dict[str, Any], prefix: str) -> None:
    for f in fields_of(msgtype):
        name = prefix + f.name
        if f.type == TIME_TYPE and f.array is None:
            ns = int(flat.get(name, 0))
            enc.prim("int32", ns // 1_000_000_000)
            enc.prim("uint32", ns % 1_000_000_000)
        elif f.primitive:
            value = flat.get(name)
            if f.type == "string":
                if f.array is None:
                    enc.string("" if value is None else str(value))
                else:
                    items = list(value) if value is not None else [""] * max(f.array, 0)
                    if f.array == -1:
                        enc.prim("uint32", len(items))
                    elif len(items) != f.array:
                        raise CdrError(f"{name} must hold {f.array} strings, got {len(items)}")
                    for item in items:
                        enc.string(str(item))
            elif f.array is None:
                enc.prim(f.type, 0 if value is None else value.item() if hasattr(value, "item") else value)
            else:
                arr = np.asarray([] if value is None else value).reshape(-1)
                if value is None and f.array > 0:
                    arr = np.zeros(f.array)
                if f.array == -1:
                    enc.prim("uint32", arr.size)
                elif arr.size != f.array:
                    raise CdrError(f"{name} must hold {f.array} values, got {arr.size}")
                enc.prims(f.type, arr)
        elif f.array is None:
            _encode_fields(enc, f.type, flat, name + ".")
        else:
            count = _seq_count(flat, name) if f.array == -1 else f.array
            if f.array == -1:
                enc.prim("uint32", count)
            for i in range(count):
                _encode_fields(enc, f.type, flat, f"{name}.{i}.")


def encode(msgtype: str, flat: dict[str, Any]) -> bytes:
    """Encode one message given by flat field names; missing fields take zero / empty values."""
    enc = _Enc()
    _encode_fields(enc, msgtype, flat, "")
    return bytes(enc.buf)


class _Dec:
    def __init__(self, data: bytes | memoryview, ros1: bool = False) -> None:
        self.data = bytes(data)
        self.ros1 = ros1  # ROS 1 serialisation: packed, no header, strings without a NUL
        if ros1:
            self.pos = 0
            return
        if len(self.data) < 4 or self.data[1] != 1:
            raise CdrError("payload is not little-endian CDR (bad encapsulation header)")
        self.pos = 4

    def align(self, size: int) -> None:
        if not self.ros1:
            self.pos = _align(self.pos, size)

    def prim(self, typ: str) -> Any:
        fmt = "<" + _STRUCT[typ]
        size = struct.calcsize(fmt)
        self.align(size)
        if self.pos + size > len(self.data):
            raise CdrError(f"payload ends inside a {typ} at byte {self.pos}")
        (value,) = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return value

    def prims(self, typ: str, count: int) -> np.ndarray:
        dtype = np.dtype(_NUMPY[typ])
        if count:
            self.align(dtype.itemsize)
        end = self.pos + count * dtype.itemsize
        if count < 0 or end > len(self.data):
            raise CdrError(f"payload ends inside a {typ}[{count}] at byte {self.pos}")
        arr = np.frombuffer(self.data, dtype=dtype, count=count, offset=self.pos).copy()
        self.pos = end
        return arr

    def string(self) -> str:
        n = self.prim("uint32")
        if (n == 0 and not self.ros1) or self.pos + n > len(self.data):
            raise CdrError(f"bad string length {n} at byte {self.pos - 4}")
        raw = self.data[self.pos : self.pos + n - (0 if self.ros1 else 1)]
        self.pos += n
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise CdrError(f"string at byte {self.pos - n} is not UTF-8") from err

    def count(self) -> int:
        n = int(self.prim("uint32"))
        if n > len(self.data):
            raise CdrError(f"sequence length {n} exceeds the payload")
        return n


def _decode_fields(dec: _Dec, msgtype: str, out: dict[str, Any], prefix: str) -> None:
    if dec.ros1 and msgtype == "std_msgs/msg/Header":
        dec.prim("uint32")  # a ROS 1 header's sequence number: ROS 2 has none
    for f in fields_of(msgtype):
        name = prefix + f.name
        if f.type == TIME_TYPE and f.array is None:
            sec = dec.prim("int32")
            nsec = dec.prim("uint32")
            out[name] = sec * 1_000_000_000 + nsec
        elif f.primitive:
            if f.type == "string":
                if f.array is None:
                    out[name] = dec.string()
                else:
                    n = dec.count() if f.array == -1 else f.array
                    out[name] = [dec.string() for _ in range(n)]
            elif f.array is None:
                out[name] = dec.prim(f.type)
            else:
                n = dec.count() if f.array == -1 else f.array
                out[name] = dec.prims(f.type, n)
        elif f.array is None:
            _decode_fields(dec, f.type, out, name + ".")
        else:
            n = dec.count() if f.array == -1 else f.array
            for i in range(n):
                _decode_fields(dec, f.type, out, f"{name}.{i}.")


def decode(msgtype: str, data: bytes | memoryview, ros1: bool = False) -> dict[str, Any]:
    """Decode one CDR payload (or, with ``ros1``, one ROS 1 serialised message) into a dict of
    flat field names."""
    dec = _Dec(data, ros1)
    out: dict[str, Any] = {}
    _decode_fields(dec, msgtype, out, "")
    if ros1 and dec.pos != len(dec.data):
        raise CdrError(f"{len(dec.data) - dec.pos} bytes left over after a ROS 1 {msgtype}")
    return out


def ros1_to_cdr(msgtype: str, raw: bytes) -> bytes:
    """One ROS 1 serialised message as ROS 2 CDR (a header's sequence number is dropped)."""
    return encode(msgtype, decode(msgtype, raw, ros1=True))


def ros1_rows_to_cdr(msgtype: str, rows: np.ndarray) -> np.ndarray | list[bytes]:
    """ROS 1 messages of one size ((n, size) uint8) as CDR: in one numpy pass when they share a
    layout, else message by message."""
    try:
        cols = decode_blocks(msgtype, [rows], ros1=True)
    except CdrError:
        return [ros1_to_cdr(msgtype, r.tobytes()) for r in rows]
    cols.pop("header.seq", None)
    return encode_columns(msgtype, rows.shape[0], cols)


def schema_bundle(msgtype: str) -> str:
    """The ros2msg schema of any known type (contract or registered): its definition, then each
    dependency after a separator line, as rosbag2 and Foxglove expect."""
    deps: list[str] = []

    def collect(t: str) -> None:
        for f in fields_of(t):
            if not f.primitive and f.type not in deps:
                deps.append(f.type)
                collect(f.type)

    collect(msgtype)
    parts = [(_definition(msgtype) or "").rstrip("\n")]
    for dep in deps:
        parts.append(_SEPARATOR + f"\nMSG: {dep.replace('/msg/', '/')}\n" + (_definition(dep) or "").rstrip("\n"))
    return "\n".join(parts) + "\n"


_ROS1_TYPES = {
    "time": "builtin_interfaces/Time",
    "duration": "builtin_interfaces/Duration",
    "char": "uint8",
    "byte": "int8",
}


def register_ros1(msgtype: str, text: str) -> None:
    """Register the types of a ROS 1 message definition bundle (as a bag's connection header
    holds it), translated to ROS 2 syntax: time and duration become builtin_interfaces types."""
    out = []
    for line in text.splitlines():
        stripped = line.split("#", 1)[0].strip()
        if stripped and not stripped.startswith(("MSG:", "=")):
            typ, _, rest = stripped.partition(" ")
            base, bracket, tail = typ.partition("[")
            if base in _ROS1_TYPES and not re.match(r"^\w+\s*=", rest.strip()):
                line = _ROS1_TYPES[base] + bracket + tail + " " + rest
        out.append(line)
    register_schema(msgtype, "\n".join(out))


# ---------------------------------------------------------------- layouts for the column path


@dataclass(frozen=True)
class Leaf:
    name: str
    offset: int
    kind: str  # "time", "string", "strings" or a primitive type name
    shape: tuple[int, ...]  # () for scalars, (k,) for arrays


@dataclass(frozen=True)
class Layout:
    """Byte layout of one message: where each leaf sits, and which bytes must not vary."""

    size: int
    leaves: tuple[Leaf, ...]
    invariant: tuple[tuple[int, int], ...]  # (offset, length) of string and length bytes
    strings: dict[str, Any]  # value of every string leaf in the sample

    def dtype(self, lead: int = 0) -> np.dtype:
        """The structured dtype of a row (``lead`` bytes before the message, as in a record)."""
        names: list[str] = []
        formats: list[Any] = []
        offsets: list[int] = []
        for leaf in self.leaves:
            if leaf.kind == "time":
                names += [leaf.name + "#sec", leaf.name + "#nsec"]
                formats += ["<i4", "<u4"]
                offsets += [leaf.offset, leaf.offset + 4]
            elif leaf.kind not in ("string", "strings"):
                names.append(leaf.name)
                formats.append((_NUMPY[leaf.kind], leaf.shape) if leaf.shape else _NUMPY[leaf.kind])
                offsets.append(leaf.offset)
        offsets = [o + lead for o in offsets]
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": lead + self.size})

    def matches(self, rows: np.ndarray, first: np.ndarray | None = None) -> bool:
        """True when every row of ``rows`` (n, size) uint8 shares the invariant bytes of ``first``
        (a row of this layout; default: row 0)."""
        ref = rows[0] if first is None else first
        return all(bool((rows[:, o : o + n] == ref[o : o + n]).all()) for o, n in self.invariant)


def layout_of(msgtype: str, data: bytes, ros1: bool = False) -> Layout:
    """Compute the layout of the sample payload ``data`` (CDR, or ROS 1 serialisation)."""
    dec = _Dec(data, ros1)
    leaves: list[Leaf] = []
    inv: list[tuple[int, int]] = []
    strings: dict[str, Any] = {}

    def walk(typ: str, prefix: str) -> None:
        if ros1 and typ == "std_msgs/msg/Header":  # ROS 1 headers carry a sequence number
            leaves.append(Leaf(prefix + "seq", dec.pos, "uint32", ()))
            dec.pos += 4
        for f in fields_of(typ):
            name = prefix + f.name
            if f.type == TIME_TYPE and f.array is None:
                dec.align(4)
                leaves.append(Leaf(name, dec.pos, "time", ()))
                dec.pos += 8
            elif f.primitive and f.type == "string":
                start = _align(dec.pos, 4)
                if f.array is None:
                    strings[name] = dec.string()
                    leaves.append(Leaf(name, start, "string", ()))
                else:
                    n = dec.count() if f.array == -1 else f.array
                    strings[name] = [dec.string() for _ in range(n)]
                    leaves.append(Leaf(name, start, "strings", (n,)))
                inv.append((start, dec.pos - start))
            elif f.primitive:
                if f.array is None:
                    dec.align(np.dtype(_NUMPY[f.type]).itemsize)
                    leaves.append(Leaf(name, dec.pos, f.type, ()))
                    dec.pos += np.dtype(_NUMPY[f.type]).itemsize
                else:
                    if f.array == -1:
                        start = _align(dec.pos, 4)
                        n = dec.count()
                        inv.append((start, 4))
                    else:
                        n = f.array
                    if n:
                        dec.align(np.dtype(_NUMPY[f.type]).itemsize)
                    leaves.append(Leaf(name, dec.pos, f.type, (n,)))
                    dec.pos += n * np.dtype(_NUMPY[f.type]).itemsize
            elif f.array is None:
                walk(f.type, name + ".")
            else:
                if f.array == -1:
                    start = _align(dec.pos, 4)
                    n = dec.count()
                    inv.append((start, 4))
                else:
                    n = f.array
                for i in range(n):
                    walk(f.type, f"{name}.{i}.")

    walk(msgtype, "")
    if dec.pos > len(data):
        raise CdrError("payload shorter than its layout")
    return Layout(len(data), tuple(leaves), tuple(inv), strings)


def _float_runs(layout: Layout) -> list[list[Leaf]]:
    """Runs of adjacent scalar float64 leaves (most of an Imu or an Odometry)."""
    leaves = sorted(
        (leaf for leaf in layout.leaves if leaf.kind == "float64" and not leaf.shape), key=lambda x: x.offset
    )
    runs: list[list[Leaf]] = []
    for leaf in leaves:
        if runs:
            last = runs[-1][-1]
            if last.offset + 8 * int(np.prod(last.shape, dtype=np.int64)) == leaf.offset:
                runs[-1].append(leaf)
                continue
        runs.append([leaf])
    return runs


_BLOCK_ROWS = 1024  # rows per transpose block: keeps source and target in cache


@dataclass(frozen=True)
class _Run:
    """A run of adjacent float64 leaves that a ``Target`` keeps (all or ``sel`` of them)."""

    names: tuple[str, ...]  # the leaves kept, in the run's order
    sel: np.ndarray | None  # their positions in the run; None: every leaf of it
    start: int  # the run's byte offset in a message
    width: int  # float64s of a message read for it
    out: np.ndarray  # (len(names), n)


@dataclass
class Target:
    """Columns of ``n`` messages of one layout, allocated once and filled a block of rows at a
    time (``fill``), so that a topic decoded in batches needs no join of the batches' columns.

    Copying field by field out of the rows touches every cache line once per field. Instead,
    each run of adjacent scalar float64 leaves is viewed as an (m, k) array and transposed in
    blocks into a (k, n) array, after which every leaf is a contiguous row of it. Array leaves
    (covariances) are copied into their (n, k) outputs. Only the leaves ``wanted`` accepts are
    allocated and decoded. With ``constant_arrays``, an array leaf whose bytes are the same in
    every row (a covariance a driver never changes) is kept as its first row, broadcast to n rows
    (read-only, no copy), and allocated only once a row differs (the same values either way).
    """

    layout: Layout
    n: int
    runs: list[_Run]
    others: dict[str, np.ndarray]
    leaves: tuple[Leaf, ...]  # the leaves kept, in the message's order
    constant: dict[str, np.ndarray] = field(default_factory=dict)  # array leaf -> its bytes in every row so far

    @staticmethod
    def of(layout: Layout, n: int, wanted: Any = None, constant_arrays: bool = False) -> Target:
        keep = tuple(leaf for leaf in layout.leaves if wanted is None or wanted(leaf.name))
        names = {leaf.name for leaf in keep}
        runs: list[_Run] = []
        in_runs: set[str] = set()
        for run in _float_runs(layout):
            in_runs.update(leaf.name for leaf in run)
            pos = [j for j, leaf in enumerate(run) if leaf.name in names]
            if pos:
                whole = len(pos) == len(run)
                sel = None if whole else np.array(pos, dtype=np.int64)
                out = np.empty((len(pos), n))
                runs.append(_Run(tuple(run[j].name for j in pos), sel, run[0].offset, pos[-1] + 1, out))
        others: dict[str, np.ndarray] = {}
        constant: dict[str, np.ndarray] = {}
        for leaf in keep:
            if leaf.kind not in ("string", "strings") and leaf.name not in in_runs:
                if constant_arrays and leaf.shape and leaf.kind != "time":
                    constant[leaf.name] = np.zeros(0, dtype=np.uint8)  # its bytes once the first row is seen
                    continue
                kind = np.int64 if leaf.kind == "time" else np.dtype(_NUMPY[leaf.kind])
                others[leaf.name] = np.empty((n, *leaf.shape), dtype=kind)
        return Target(layout, n, runs, others, keep, constant)

    def _still_constant(self, leaf: Leaf, rows: np.ndarray, at: int) -> bool:
        """Whether ``leaf`` keeps one value through ``rows`` too; when it stops, its column is
        allocated and the rows before ``at`` given that value."""
        item = np.dtype(_NUMPY[leaf.kind])
        width = item.itemsize * int(np.prod(leaf.shape, dtype=np.int64))
        part = rows[:, leaf.offset : leaf.offset + width]
        ref = self.constant[leaf.name]
        if not ref.size:
            ref = self.constant[leaf.name] = part[0].copy()
        if bool((part == ref).all()):
            return True
        del self.constant[leaf.name]
        out = self.others[leaf.name] = np.empty((self.n, *leaf.shape), dtype=item)
        out[:at] = ref.view(item).reshape(leaf.shape)
        return False

    def fill(self, rows: np.ndarray, at: int) -> None:
        """Decode ``rows`` ((m, size) uint8, of this layout) into rows ``at`` .. ``at + m``."""
        m = rows.shape[0]
        for run in self.runs:
            view = rows[:, run.start : run.start + 8 * run.width].view("<f8")
            for i in range(0, m, _BLOCK_ROWS):
                part = view[i : i + _BLOCK_ROWS]
                run.out[:, at + i : at + min(i + _BLOCK_ROWS, m)] = (part if run.sel is None else part[:, run.sel]).T
        for leaf in self.leaves:
            if leaf.name in self.constant and self._still_constant(leaf, rows, at):
                continue
            target = self.others.get(leaf.name)
            if target is None:
                continue
            if leaf.kind == "time":
                sec = rows[:, leaf.offset : leaf.offset + 4].view("<i4")[:, 0]
                nsec = rows[:, leaf.offset + 4 : leaf.offset + 8].view("<u4")[:, 0]
                target[at : at + m] = sec.astype(np.int64) * 1_000_000_000 + nsec
            else:
                item = np.dtype(_NUMPY[leaf.kind])
                width = item.itemsize * int(np.prod(leaf.shape, dtype=np.int64))
                target[at : at + m] = rows[:, leaf.offset : leaf.offset + width].view(item).reshape(m, *leaf.shape)

    def columns(self) -> dict[str, np.ndarray]:
        """The columns, in the message's order."""
        n = self.n
        floats = {name: run.out[j] for run in self.runs for j, name in enumerate(run.names)}
        cols: dict[str, np.ndarray] = {}
        for leaf in self.leaves:
            if leaf.name in floats:
                cols[leaf.name] = floats[leaf.name]
            elif leaf.kind == "string":
                # One value for every message: a read-only broadcast view, no copies.
                cols[leaf.name] = np.broadcast_to(np.array(self.layout.strings[leaf.name]), (n,))
            elif leaf.name in self.constant:
                one = self.constant[leaf.name].view(np.dtype(_NUMPY[leaf.kind])).reshape(leaf.shape)
                cols[leaf.name] = np.broadcast_to(one, (n, *leaf.shape))
            elif leaf.kind == "strings":
                arr = np.empty(n, dtype=object)
                arr[:] = [self.layout.strings[leaf.name]] * n
                cols[leaf.name] = arr
            else:
                cols[leaf.name] = self.others[leaf.name]
        return cols


def decode_one_layout(
    msgtype: str, blocks: Iterable[np.ndarray], n: int, ros1: bool = False, constant_arrays: bool = False
) -> dict[str, np.ndarray] | None:
    """Blocks of equal-size rows (each (m, size) uint8, ``n`` rows in all), taken one at a time,
    decoded straight into columns of ``n`` rows (``Target``: no join of the blocks' columns);
    None where a row does not share the first row's layout (its size, strings and array lengths).
    ``constant_arrays``: see ``Target``."""
    target: Target | None = None
    first = np.zeros(0, dtype=np.uint8)
    at = 0
    for rows in blocks:
        if not rows.shape[0]:
            continue
        if target is None:
            layout = layout_of(msgtype, rows[0].tobytes(), ros1)
            if layout.size != rows.shape[1]:
                return None
            target, first = Target.of(layout, n, constant_arrays=constant_arrays), rows[0].copy()
        if not target.layout.matches(rows, first):
            return None
        target.fill(rows, at)
        at += rows.shape[0]
    return target.columns() if target is not None and at == n else None


def _stack(values: list[Any]) -> np.ndarray:
    first = values[0]
    if isinstance(first, np.ndarray):
        if all(isinstance(v, np.ndarray) and v.shape == first.shape for v in values):
            return np.stack(values) if values else np.empty((0,))
        arr = np.empty(len(values), dtype=object)
        arr[:] = values
        return arr
    if isinstance(first, str | list):
        arr = np.empty(len(values), dtype=object)
        arr[:] = values
        return arr
    return np.asarray(values)


def decode_blocks(msgtype: str, blocks: list[np.ndarray], ros1: bool = False) -> dict[str, np.ndarray]:
    """Decode blocks of equal-size payload rows ((m, size) uint8 each) into columns, in order.

    With ``ros1`` the rows are ROS 1 serialised messages of the same type (header seq included);
    rows that do not share the first row's layout raise CdrError (no per-message ROS 1 path).
    """
    blocks = [b for b in blocks if b.shape[0]]
    if not blocks:
        return {}
    cols = decode_one_layout(msgtype, blocks, sum(b.shape[0] for b in blocks), ros1)
    if cols is not None:
        return cols
    if ros1:
        raise CdrError(f"{msgtype}: ROS 1 messages of one size but different layouts")
    return decode_many(msgtype, [r.tobytes() for b in blocks for r in b])


def concat_columns(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray] | None:
    """Columns decoded a slice of messages at a time, end to end, each slice's arrays freed as it
    is copied (memory holds the result and one column more). None where the slices differ in
    fields, shapes or types, or in the one string of a field (what one decode of every message
    gives then is another layout: the caller decodes them as one)."""
    first = parts[0]
    for c in parts[1:]:
        if list(c) != list(first) or any(
            c[k].shape[1:] != first[k].shape[1:]
            or c[k].dtype != first[k].dtype
            or ((c[k].strides == (0,)) != (first[k].strides == (0,)))
            or (c[k].strides == (0,) and c[k].size and first[k].size and c[k][0] != first[k][0])
            for k in c
        ):
            return None
    if len(parts) == 1:
        return first
    n = sum(next(iter(c.values())).shape[0] for c in parts) if first else 0
    out: dict[str, np.ndarray] = {}
    for k in list(first):
        if first[k].strides == (0,):  # one string on every row: still a view
            out[k] = np.broadcast_to(first[k][:1].copy(), (n,))
            continue
        col = np.empty((n, *first[k].shape[1:]), dtype=first[k].dtype)
        pos = 0
        for c in parts:
            v = c.pop(k)
            col[pos : pos + v.shape[0]] = v
            pos += v.shape[0]
        out[k] = col
    return out


def decode_many(msgtype: str, payloads: list[bytes]) -> dict[str, np.ndarray]:
    """Decode payloads of any layouts into columns (per message; slow path)."""
    flats = [decode(msgtype, p) for p in payloads]
    if not flats:
        return {}
    names: dict[str, None] = {}
    for flat in flats:
        for key in flat:
            names.setdefault(key, None)
    cols: dict[str, np.ndarray] = {}
    for key in names:
        values = [flat.get(key) for flat in flats]
        if any(v is None for v in values):
            arr = np.empty(len(values), dtype=object)
            arr[:] = values
            cols[key] = arr
        else:
            cols[key] = _stack(values)
    return cols


def _row(columns: dict[str, Any], i: int, n: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in columns.items():
        if (isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == n and value.dtype != object) or (
            isinstance(value, np.ndarray) and value.dtype == object and value.shape == (n,)
        ):
            out[key] = value[i]
        else:
            out[key] = value
    return out


def _one_value(values: list[Any]) -> bool:
    """Whether every value equals the first (hashed where the values hash)."""
    try:
        return len(set(values)) == 1
    except TypeError:
        return all(v == values[0] for v in values)


def per_row(value: Any, n: int) -> bool:
    """Whether a column of ``encode_columns`` holds one value per message (else one for all)."""
    return isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == n


def encode_columns(msgtype: str, n: int, columns: dict[str, Any], lead: int = 0) -> np.ndarray | list[bytes]:
    """Encode ``n`` messages from columns (arrays of length n, or constants broadcast to all).

    Returns an (n, lead + size) uint8 array when every message shares one layout (each message
    after ``lead`` bytes left for the caller: a record's head), else a list of bytes.
    """
    if n == 0:
        return np.zeros((0, 0), dtype=np.uint8)
    template = encode(msgtype, _row(columns, 0, n))
    layout = layout_of(msgtype, template)
    known = {leaf.name for leaf in layout.leaves}
    unknown = [k for k in columns if k not in known and not any(k.startswith(p + ".") for p in known)]
    if unknown:
        raise ContractError(f"{msgtype} has no field {unknown[0]!r} (fields: {', '.join(sorted(known))})")
    variable = [
        leaf.name for leaf in layout.leaves if leaf.kind in ("string", "strings") and per_row(columns.get(leaf.name), n)
    ]
    ragged = [
        leaf.name
        for leaf in layout.leaves
        if leaf.kind not in ("string", "strings")
        and isinstance(columns.get(leaf.name), np.ndarray)
        and columns[leaf.name].dtype == object
    ]
    if ragged:
        return [encode(msgtype, _row(columns, i, n)) for i in range(n)]
    # A per-row string column that holds one value everywhere is still one layout.
    for name in variable:
        col = columns[name]
        if _one_value(col.tolist() if isinstance(col, np.ndarray) else list(col)):
            continue
        return [encode(msgtype, _row(columns, i, n)) for i in range(n)]
    rows = np.empty((n, lead + len(template)), dtype=np.uint8)
    rows[:, lead:] = np.frombuffer(template, dtype=np.uint8)
    rec = rows.view(layout.dtype(lead)).reshape(n)
    for leaf in layout.leaves:
        value = columns.get(leaf.name)
        if value is None or leaf.kind in ("string", "strings") or not per_row(value, n):
            continue  # constants are already in the template
        if leaf.kind == "time":
            ns = np.asarray(value, dtype=np.int64)
            sec = ns // 1_000_000_000
            if sec.size and (sec.min() < -(2**31) or sec.max() >= 2**31):
                raise CdrError(f"{msgtype}.{leaf.name}: a time does not fit builtin_interfaces/Time (int32 seconds)")
            rec[leaf.name + "#sec"] = sec
            rec[leaf.name + "#nsec"] = ns % 1_000_000_000
        else:
            arr = np.asarray(value)
            if arr.shape[1:] != leaf.shape:
                raise ContractError(f"{msgtype}.{leaf.name} needs shape (n, {leaf.shape}), got {arr.shape}")
            rec[leaf.name] = arr
    return rows


def schema_text(msgtype: str) -> str:
    """The ros2msg schema of ``msgtype``: its definition, then each dependency after a separator."""
    if msgtype not in MSGDEFS:
        raise KeyError(msgtype)
    return schema_bundle(msgtype)
