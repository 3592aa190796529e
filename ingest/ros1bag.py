"""ROS 1 bags (format 2.0) read record by record, re-indexed as ``rosbag reindex`` does.

The bag's own index (at its end) is not needed: every chunk is walked from the start, so a bag
that was cut or torn keeps every complete chunk and the complete messages of a torn last chunk.
Bytes that do not frame as records are skipped to the next chunk that parses and decompresses,
and the report gets the skipped byte ranges, an estimate of the messages they held (from the
bag's index where it survives, else from the size of the messages around them) and whether the
bag ends mid-record. Times are int64 nanoseconds.
"""

from __future__ import annotations

import bz2
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np

from ingest.base import Damage, IngestError, file_bytes
from workbench.core.payloads import Builder, Payloads

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_BAG_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
MAX_HEADER = 1 << 20  # a record header longer than this is damage, not a record
MAX_CHUNK = 1 << 30  # bound on a chunk's declared uncompressed size


@dataclass
class Connection:
    id: int
    topic: str
    msgtype: str  # ROS 2 style name: pkg/msg/Name
    msgdef: str
    md5: str
    header: dict[str, bytes] = field(default_factory=dict)


class Messages:
    """One connection's messages in the order of the file (not necessarily of time): their times
    (int64 ns) and their bytes packed (``payloads.Builder``: in memory, past 64 MiB in a
    temporary file), taken a chunk at a time."""

    def __init__(self) -> None:
        self.times: list[np.ndarray] = []
        self.sizes: list[np.ndarray] = []
        self.data = Builder()
        self.n = 0

    def extend(self, times: list[int], datas: list[bytes]) -> None:
        if not times:
            return
        self.times.append(np.array(times, dtype=np.int64))
        self.sizes.append(np.fromiter(map(len, datas), dtype=np.int64, count=len(datas)))
        self.data.add(b"".join(datas))
        self.n += len(times)

    def __len__(self) -> int:
        return self.n

    def finish(self) -> tuple[np.ndarray, Payloads]:
        """The times and payloads (once: the bytes are handed over)."""
        t = np.concatenate([np.zeros(0, np.int64), *self.times])
        ends = np.cumsum(np.concatenate([np.zeros(0, np.int64), *self.sizes]))
        self.times, self.sizes = [], []
        return t, self.data.finish(ends)


@dataclass
class Bag:
    connections: dict[int, Connection] = field(default_factory=dict)
    messages: dict[int, Messages] = field(default_factory=dict)  # conn -> its messages, in file order
    damage: Damage = field(default_factory=Damage)
    indexed_counts: dict[int, int] = field(default_factory=dict)  # from the bag's own index, where it survives

    def add(self, found: dict[int, tuple[list[int], list[bytes]]]) -> None:
        """Messages found (conn -> times, bytes), after those found before."""
        for cid, (times, datas) in found.items():
            self.messages.setdefault(cid, Messages()).extend(times, datas)


def _fields(header: bytes) -> dict[str, bytes] | None:
    """The name=value fields of a record header, or None when they do not frame exactly."""
    out: dict[str, bytes] = {}
    pos, n = 0, len(header)
    while pos < n:
        if pos + 4 > n:
            return None
        (flen,) = struct.unpack_from("<I", header, pos)
        if flen == 0 or pos + 4 + flen > n:
            return None
        item = header[pos + 4 : pos + 4 + flen]
        eq = item.find(b"=")
        if eq <= 0:
            return None
        out[item[:eq].decode("ascii", "replace")] = item[eq + 1 :]
        pos += 4 + flen
    return out


def _record(buf: bytes, pos: int, end: int) -> tuple[dict[str, bytes], int, int, int] | None:
    """(header fields, data start, data length, next position) of the record at ``pos``."""
    if pos + 4 > end:
        return None
    (hlen,) = struct.unpack_from("<I", buf, pos)
    if hlen < 6 or hlen > MAX_HEADER or pos + 8 + hlen > end:
        return None
    fields = _fields(buf[pos + 4 : pos + 4 + hlen])
    if fields is None or "op" not in fields or len(fields["op"]) != 1:
        return None
    (dlen,) = struct.unpack_from("<I", buf, pos + 4 + hlen)
    start = pos + 8 + hlen
    if start + dlen > end:
        return None
    return fields, start, dlen, start + dlen


def _time(value: bytes) -> int:
    sec, nsec = struct.unpack("<II", value)
    return sec * 1_000_000_000 + nsec


def _decompress(kind: str, data: bytes, size: int, partial: bool) -> bytes:
    if size > MAX_CHUNK:
        raise IngestError(f"chunk declares {size} bytes uncompressed, above the 1 GiB bound")
    if kind == "none":
        return data[:size]
    if kind == "bz2":
        dec = bz2.BZ2Decompressor()
        try:
            return dec.decompress(data, max_length=size)
        except OSError as err:
            if partial:
                return b""
            raise IngestError(f"bz2 chunk does not decompress ({err})") from err
    if kind == "lz4":
        ldec = lz4.frame.LZ4FrameDecompressor()
        try:
            return bytes(ldec.decompress(data, max_length=size))
        except RuntimeError as err:
            if partial:
                return b""
            raise IngestError(f"lz4 chunk does not decompress ({err})") from err
    raise IngestError(f"unknown chunk compression {kind!r}")


def _connection(fields: dict[str, bytes], data: bytes) -> Connection | None:
    conn = _fields(data)
    if conn is None or "conn" not in fields or len(fields["conn"]) != 4:
        return None
    (cid,) = struct.unpack("<I", fields["conn"])
    msgtype = conn.get("type", b"").decode("utf-8", "replace")
    pkg, _, name = msgtype.partition("/")
    return Connection(
        cid,
        fields.get("topic", conn.get("topic", b"")).decode("utf-8", "replace"),
        f"{pkg}/msg/{name}" if name else msgtype,
        conn.get("message_definition", b"").decode("utf-8", "replace"),
        conn.get("md5sum", b"").decode("ascii", "replace"),
        conn,
    )


def _template(header: bytes) -> tuple[int, int, int] | None:
    """Where a message record's header holds its op, conn and time values; None if it is not a
    message header."""
    at: dict[bytes, int] = {}
    pos = 0
    while pos + 4 <= len(header):
        (flen,) = struct.unpack_from("<I", header, pos)
        item = header[pos + 4 : pos + 4 + flen]
        eq = item.find(b"=")
        at[item[:eq]] = pos + 4 + eq + 1
        pos += 4 + flen
    if {b"op", b"conn", b"time"} <= set(at):
        return at[b"op"], at[b"conn"], at[b"time"]
    return None


def _inner(bag: Bag, records: bytes, partial: bool, where: str) -> int:
    """Connections and messages of a chunk's records; returns the messages found. Message
    records whose header has the layout of one seen before are read without parsing it again:
    one unpack gives the conn, time and data length and the bytes that must be there (the op
    value, ``conn=`` and ``time=``), which are checked."""
    pos, n, found = 0, len(records), 0
    layouts: dict[int, _Layout] = {}
    unpack = struct.unpack_from
    messages: dict[int, tuple[list[int], list[bytes]]] = {}  # this chunk's, kept in the bag at its end
    while pos < n:
        if pos + 4 <= n:
            (hlen,) = unpack("<I", records, pos)
            lay = layouts.get(hlen)
            if lay is not None and pos + 8 + hlen <= n:
                v = lay.struct.unpack_from(records, pos)
                start = pos + 8 + hlen
                dlen = v[lay.dlen]
                if (
                    v[lay.op] == b"\x02"
                    and v[lay.conn_name] == b"conn="
                    and v[lay.time_name] == b"time="
                    and start + dlen <= n
                ):
                    cid = v[lay.conn]
                    items = messages.get(cid)
                    if items is None:
                        items = messages[cid] = ([], [])
                    items[0].append(v[lay.sec] * 1_000_000_000 + v[lay.sec + 1])
                    items[1].append(records[start : start + dlen])
                    found += 1
                    pos = start + dlen
                    continue
        rec = _record(records, pos, n)
        if rec is None:
            if not partial:
                bag.damage.notes.append(f"{where}: a record inside the chunk does not frame; the rest of it is lost")
            break
        fields, start, dlen, nxt = rec
        op = fields["op"][0]
        if op == OP_CONNECTION:
            conn = _connection(fields, records[start : start + dlen])
            if conn is not None:
                bag.connections.setdefault(conn.id, conn)
        elif op == OP_MSG and len(fields.get("conn", b"")) == 4 and len(fields.get("time", b"")) == 8:
            (cid,) = struct.unpack("<I", fields["conn"])
            items = messages.setdefault(cid, ([], []))
            items[0].append(_time(fields["time"]))
            items[1].append(records[start : start + dlen])
            found += 1
            hlen = struct.unpack_from("<I", records, pos)[0]
            spots = _template(records[pos + 4 : pos + 4 + hlen])
            known = _Layout.of(hlen, *spots) if spots is not None else None
            if known is not None:
                layouts[hlen] = known
        pos = nxt
    bag.add(messages)
    return found


@dataclass(frozen=True)
class _Layout:
    """One struct that reads a message record (from its start) whose header has a known layout,
    and where its values lie: conn, sec (nsec follows), data length, and the op value and
    ``conn=`` and ``time=`` names to check."""

    struct: struct.Struct
    conn: int
    sec: int
    dlen: int
    op: int
    conn_name: int
    time_name: int

    @staticmethod
    def of(hlen: int, op_at: int, conn_at: int, time_at: int) -> _Layout | None:
        # offsets from the record's start (the header follows its 4-byte length)
        spots = sorted(
            [
                (4 + conn_at, "I", "conn"),
                (4 + time_at, "II", "sec"),
                (4 + hlen, "I", "dlen"),
                (4 + op_at, "c", "op"),
                (4 + conn_at - 5, "5s", "conn_name"),
                (4 + time_at - 5, "5s", "time_name"),
            ]
        )
        fmt, at, k, where = "<", 0, 0, {}
        for off, code, key in spots:
            if off < at:
                return None  # fields that overlap: parsed record by record
            fmt += f"{off - at}x{code}" if off > at else code
            at = off + struct.calcsize("<" + code)
            where[key] = k
            k += len(code) if code == "II" else 1
        return _Layout(struct.Struct(fmt), **where)


def _resync(buf: bytes, pos: int) -> int | None:
    """The next offset after ``pos`` where a chunk record starts (its header parses)."""
    probe = pos
    while True:
        k = buf.find(b"op=\x05", probe + 1)
        if k < 0:
            return None
        for start in range(max(pos + 1, k - 4 - 64), k - 4 + 1):
            rec = _record(buf, start, len(buf))
            if rec is None:
                # a torn last chunk still has a header that parses
                if start + 4 <= len(buf):
                    (hlen,) = struct.unpack_from("<I", buf, start)
                    if 6 <= hlen <= 4096 and start + 4 + hlen <= len(buf):
                        f = _fields(buf[start + 4 : start + 4 + hlen])
                        if f is not None and f.get("op") == b"\x05" and start < k < start + 4 + hlen:
                            return start
                continue
            if rec[0].get("op") == b"\x05" and start < k < rec[1]:
                return start
        probe = k


def read_bag(path: Path) -> Bag:
    """Every connection and complete message of a ROS 1 bag, with what damage cost (the file is
    mapped, not read whole: an hour's bag is read a chunk at a time)."""
    head = file_bytes(path, len(MAGIC), empty_ok=True)  # a file that cannot be read: one line
    if head != MAGIC:
        raise IngestError(f"{path}: not a ROS 1 bag (no '#ROSBAG V2.0' line)")
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        return _read(buf)


def _read(buf: Any) -> Bag:
    """``read_bag`` of the bag's bytes (a memory map)."""
    bag = Bag()
    d = bag.damage
    d.bytes_total = len(buf)
    pos, end = len(MAGIC), len(buf)
    index_pos = None
    chunk_sizes: list[tuple[int, int]] = []  # (record bytes, messages) of sound chunks
    chunk_infos: list[tuple[int, int]] = []  # (chunk position, messages) from the bag's index
    sound_chunks: set[int] = set()
    while pos < end:
        rec = _record(buf, pos, end)
        if rec is None:
            torn = _torn_chunk(buf, pos)
            if torn is not None:
                kind, size, start = torn
                got = _inner(bag, _decompress(kind, buf[start:], size, partial=True), True, f"chunk at byte {pos}")
                d.truncated = f"the bag ends inside the chunk at byte {pos} ({end - pos} bytes of it); {got} complete messages kept"
                d.records_scanned += got
                sound_chunks.add(pos)
                break
            nxt = _resync(buf, pos)
            stop = nxt if nxt is not None else end
            d.skip(pos, stop, "bytes that do not frame as records")
            if nxt is None:
                if index_pos is None or not index_pos or pos < index_pos:
                    d.truncated = d.truncated or f"the bag ends at byte {end} inside a record (no index section)"
                else:
                    d.truncated = (
                        f"the bag ends inside its index section (at byte {pos}, after every chunk): no message lost"
                    )
                break
            pos = nxt
            continue
        fields, start, dlen, nxt = rec
        op = fields["op"][0]
        if op == OP_BAG_HEADER and "index_pos" in fields and len(fields["index_pos"]) == 8:
            (index_pos,) = struct.unpack("<Q", fields["index_pos"])
        elif op == OP_CHUNK:
            where = f"chunk at byte {pos}"
            kind = fields.get("compression", b"none").decode("ascii", "replace")
            size = struct.unpack("<I", fields["size"])[0] if len(fields.get("size", b"")) == 4 else -1
            try:
                records = _decompress(kind, buf[start : start + dlen], size, partial=False)
            except IngestError as err:
                d.skip(pos, nxt, f"{where}: {err}")
                pos = nxt
                continue
            got = _inner(bag, records, False, where)
            d.records_scanned += got
            chunk_sizes.append((nxt - pos, got))
            sound_chunks.add(pos)
        elif op == OP_CONNECTION:
            conn = _connection(fields, buf[start : start + dlen])
            if conn is not None:
                bag.connections.setdefault(conn.id, conn)
        elif op == OP_MSG and len(fields.get("conn", b"")) == 4 and len(fields.get("time", b"")) == 8:
            (cid,) = struct.unpack("<I", fields["conn"])
            bag.add({cid: ([_time(fields["time"])], [buf[start:nxt]])})
            d.records_scanned += 1
        elif op == OP_CHUNK_INFO and len(fields.get("chunk_pos", b"")) == 8:
            (cpos,) = struct.unpack("<Q", fields["chunk_pos"])
            counts = buf[start : start + dlen]
            total = sum(struct.unpack_from("<II", counts, i)[1] for i in range(0, len(counts) - 7, 8))
            chunk_infos.append((cpos, total))
            for i in range(0, len(counts) - 7, 8):
                cid, cnt = struct.unpack_from("<II", counts, i)
                bag.indexed_counts[cid] = bag.indexed_counts.get(cid, 0) + cnt
        pos = nxt
    d.bytes_scanned = pos if d.truncated is None else end
    if index_pos is not None and index_pos > 0 and not chunk_infos:
        d.notes.append("the bag's index section is missing: re-indexed from its chunks")
    _estimate_lost(d, chunk_infos, chunk_sizes, sound_chunks)
    return bag


def _estimate_lost(
    d: Damage, chunk_infos: list[tuple[int, int]], chunk_sizes: list[tuple[int, int]], sound_chunks: set[int]
) -> None:
    """The messages the skipped ranges held: the bag's own index where it survives, else by size."""
    lost_exact = sum(n for cpos, n in chunk_infos if cpos not in sound_chunks)
    mean = (sum(b for b, _ in chunk_sizes) / max(1, sum(n for _, n in chunk_sizes))) if chunk_sizes else None
    for rng in d.skipped:
        rng["estimated_records"] = round(rng["bytes"] / mean) if mean else None
    if chunk_infos:
        d.records_lost_estimated = lost_exact
        d.estimate_basis = "the bag's own index (chunk info records)"
    else:
        d.records_lost_estimated = sum(r["estimated_records"] or 0 for r in d.skipped) if mean else None
        d.estimate_basis = "skipped bytes / mean bytes per message of the sound chunks" if mean else None


def _torn_chunk(buf: bytes, pos: int) -> tuple[str, int, int] | None:
    """(compression, declared size, data start) of a chunk cut by the end of the file at ``pos``."""
    if pos + 4 > len(buf):
        return None
    (hlen,) = struct.unpack_from("<I", buf, pos)
    if not 6 <= hlen <= 4096 or pos + 8 + hlen > len(buf):
        return None
    fields = _fields(buf[pos + 4 : pos + 4 + hlen])
    if fields is None or fields.get("op") != b"\x05" or len(fields.get("size", b"")) != 4:
        return None
    (dlen,) = struct.unpack_from("<I", buf, pos + 4 + hlen)
    start = pos + 8 + hlen
    if start + dlen <= len(buf):
        return None  # complete: not torn
    return fields.get("compression", b"none").decode("ascii", "replace"), struct.unpack("<I", fields["size"])[0], start


def message_counts(bag: Bag) -> dict[str, int]:
    """Messages found per topic (what the walk counted, not what a decoder returned)."""
    out: dict[str, int] = {}
    for cid, items in bag.messages.items():
        topic = bag.connections[cid].topic if cid in bag.connections else f"<connection {cid}>"
        out[topic] = out.get(topic, 0) + len(items)
    return out


__all__ = ["Bag", "Connection", "Messages", "message_counts", "read_bag"]
