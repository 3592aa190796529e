"""The MCAP tools users reach for, on any valid MCAP file: info, filter, merge, split, cat.

Every tool streams: chunks are read one at a time (memory-mapped input, a chunk decompressed when
the sweep reaches its start time), their messages handled as numpy arrays (``records.scan_chunk``)
and written into the output's chunks as they fill (``logfile.build_chunk``), so memory follows
the overlap of the inputs' chunks, not the files' sizes.

- ``merge`` joins files in log-time order, each with an optional time shift: schemas and channels
  that are the same (name, encoding, data; topic, encoding, schema, metadata) become one;
  attachments and metadata records are kept (an exact duplicate, as split pieces of one recording
  carry, once); every message is written exactly once and counted from what was written.
- ``filter`` is a merge of one file: topics by name or regular expression, a log-time range.
- ``split`` cuts a file into pieces by time or by size; the first piece carries the attachments
  and metadata, so merging the pieces gives the file back.
- ``cat`` writes messages as ndjson or CSV (flat field names, integer-nanosecond times), or one
  topic to Parquet, a time window at a time.
"""

from __future__ import annotations

import itertools
import json
import mmap
import os
import re
import struct
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from workbench.core.errors import WorkbenchError
from workbench.core.files import atomic_file, path_problem
from workbench.core.logfile import (
    DEFAULT_CHUNK_SIZE,
    LIBRARY,
    ZSTD_LEVEL,
    FileIndex,
    LogFileError,
    LogReader,
    _messages_of,
    build_chunk,
    index_file,
    write_tail,
)
from workbench.core.records import (
    MAGIC,
    Attachment,
    Channel,
    ChunkIndex,
    Header,
    Metadata,
    Op,
    RecordError,
    Schema,
    chunk_records,
    crc32,
    default_limits,
    parse,
    scan_chunk,
)


class McapToolError(WorkbenchError):
    """An input that cannot be read, a selection that matches nothing, an output that cannot be written."""


@dataclass(frozen=True)
class Selection:
    """Which messages: topics by exact name or regular expression (none: every topic), and a
    log-time range [start_ns, end_ns) in the output's time (after any shift)."""

    topics: tuple[str, ...] = ()
    pattern: str | None = None
    start_ns: int | None = None
    end_ns: int | None = None

    def wants(self, topic: str) -> bool:
        if not self.topics and self.pattern is None:
            return True
        return topic in self.topics or (self.pattern is not None and re.search(self.pattern, topic) is not None)


@dataclass(frozen=True)
class ToolReport:
    """What a tool wrote: its files, messages per topic (counted as written), attachments,
    metadata records and chunks; what it left out and why."""

    outputs: tuple[str, ...]
    messages: int
    per_topic: dict[str, int]
    attachments: int
    metadata: int
    chunks: int
    notes: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "outputs": list(self.outputs),
            "messages": self.messages,
            "per_topic": self.per_topic,
            "attachments": self.attachments,
            "metadata": self.metadata,
            "chunks": self.chunks,
            "notes": list(self.notes),
        }


@dataclass(frozen=True)
class TopicSummary:
    topic: str
    msgtype: str
    message_encoding: str
    count: int
    first_ns: int
    last_ns: int
    rate_hz: float | None
    bytes: int


@dataclass(frozen=True)
class FileInfo:
    path: str
    size: int
    start_ns: int
    end_ns: int
    messages: int
    chunks: int
    compression: tuple[str, ...]
    attachments: tuple[str, ...]
    metadata: tuple[str, ...]
    topics: tuple[TopicSummary, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "size": self.size,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": (self.end_ns - self.start_ns) / 1e9,
            "messages": self.messages,
            "chunks": self.chunks,
            "compression": list(self.compression),
            "attachments": list(self.attachments),
            "metadata": list(self.metadata),
            "topics": [t.__dict__ for t in self.topics],
        }


# ------------------------------------------------------------------------------ inputs


@dataclass
class _Input:
    path: Path
    shift_ns: int
    buf: Any
    index: FileIndex
    handle: IO[bytes]

    @property
    def channels(self) -> dict[int, Channel]:
        return self.index.summary.channels

    @property
    def schemas(self) -> dict[int, Schema]:
        return self.index.summary.schemas

    def close(self) -> None:
        self.buf.close()
        self.handle.close()


def _open(path: str | Path, shift_ns: int = 0) -> _Input:
    p = Path(path)
    problem = path_problem(p)
    if problem:
        raise McapToolError(f"{p}: {problem}")
    try:
        f = open(p, "rb")  # noqa: SIM115 - closed by _Input.close
    except OSError as err:
        raise McapToolError(f"{p}: cannot open ({err.strerror})") from None
    try:
        if os.fstat(f.fileno()).st_size < 8 or f.read(8) != MAGIC:
            raise McapToolError(
                f"{p}: not an MCAP file (bad magic bytes); is it a ROS bag? 'workbench ingest' reads those"
            )
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            index = index_file(buf, p, default_limits(), True)
        except LogFileError as err:
            buf.close()
            raise McapToolError(str(err)) from None
    except BaseException:
        f.close()
        raise
    return _Input(p, shift_ns, buf, index, f)


@dataclass
class _Batch:
    """Messages ready to write: their records back to back, and per message its output channel,
    log time, offset and length (of the whole record) in ``records``."""

    records: np.ndarray  # uint8
    chan: np.ndarray  # uint16, output channel ids
    log: np.ndarray  # int64
    start: np.ndarray  # int64
    length: np.ndarray  # int64

    @staticmethod
    def empty() -> _Batch:
        z = np.zeros(0, dtype=np.int64)
        return _Batch(np.zeros(0, dtype=np.uint8), np.zeros(0, dtype=np.uint16), z, z.copy(), z.copy())

    def take(self, sel: np.ndarray) -> _Batch:
        """The messages at ``sel`` (in that order), their records gathered into a new buffer."""
        starts, lengths = self.start[sel], self.length[sel]
        if not sel.size:
            return _Batch.empty()
        data = np.frombuffer(bytearray(_messages_of(self.records, starts, lengths)), dtype=np.uint8)
        return _Batch(data, self.chan[sel], self.log[sel], np.cumsum(lengths) - lengths, lengths)


def _concat(batches: list[_Batch]) -> _Batch:
    if len(batches) == 1:
        return batches[0]
    bases = np.cumsum([0] + [b.records.size for b in batches[:-1]])
    return _Batch(
        np.concatenate([b.records for b in batches]),
        np.concatenate([b.chan for b in batches]),
        np.concatenate([b.log for b in batches]),
        np.concatenate([b.start + base for b, base in zip(batches, bases.tolist(), strict=True)]),
        np.concatenate([b.length for b in batches]),
    )


def _rewrite(
    records: np.ndarray, offs: np.ndarray, chan: np.ndarray | None, log: np.ndarray | None, pub: np.ndarray | None
) -> None:
    """Write channel ids and (shifted) times into the message records at ``offs``, in place."""
    for value, at, dtype in ((chan, 9, "<u2"), (log, 15, "<u8"), (pub, 23, "<u8")):
        if value is not None:
            width = np.dtype(dtype).itemsize
            records[offs[:, None] + at + np.arange(width)] = value.astype(dtype).view(np.uint8).reshape(-1, width)


_LUTS: dict[tuple[tuple[int, int], ...], np.ndarray] = {}


def _lut(cmap: dict[int, int]) -> np.ndarray:
    """Input channel id -> output id (-1: not kept), as a lookup table (made once per map)."""
    key = tuple(sorted(cmap.items()))
    lut = _LUTS.get(key)
    if lut is None:
        lut = np.full(65536, -1, dtype=np.int64)
        for old, new in cmap.items():
            lut[old] = new
        if len(_LUTS) > 64:
            _LUTS.clear()
        _LUTS[key] = lut
    return lut


def _indexed_offsets(src: _Input, ci: ChunkIndex, records: bytes) -> np.ndarray | None:
    """The offsets of every message record of a chunk from its message indexes, or None where
    they are missing or do not account for every byte of the chunk (then the chunk is scanned).
    Every message record they point at is checked: its opcode, and that the records tile the
    chunk (any gap framed as schema or channel records)."""
    parts = []
    for cid, off in ci.message_index_offsets.items():
        if off + 15 > len(src.buf) or src.buf[off] != Op.MESSAGE_INDEX:
            return None
        (blen,) = struct.unpack_from("<I", src.buf, off + 11)
        if struct.unpack_from("<H", src.buf, off + 9)[0] != cid or blen % 16 or off + 15 + blen > len(src.buf):
            return None
        parts.append(np.frombuffer(src.buf, dtype="<u8", count=blen // 8, offset=off + 15).reshape(-1, 2)[:, 1])
    if not parts:
        return None
    o = np.sort(np.concatenate(parts).astype(np.int64))
    n = len(records)
    if not o.size or o[-1] + 31 > n or (o.size > 1 and (np.diff(o) < 31).any()):
        return None
    arr = np.frombuffer(records, dtype=np.uint8)
    heads = np.ascontiguousarray(arr[o[:, None] + np.arange(9)])
    if (heads[:, 0] != Op.MESSAGE).any():
        return None
    ends = o + 9 + np.ascontiguousarray(heads[:, 1:9]).view("<u8").reshape(-1).astype(np.int64)
    starts_next = np.concatenate([o[1:], [n]])
    gaps = np.flatnonzero(ends != starts_next)
    if (ends > starts_next).any() or (o[0] != 0 and not _framed_other(records, 0, int(o[0]))):
        return None
    for g in gaps.tolist():
        if not _framed_other(records, int(ends[g]), int(starts_next[g])):
            return None
    return o


def _framed_other(records: bytes, a: int, b: int) -> bool:
    """Whether bytes [a, b) of a chunk's records are whole schema or channel records."""
    pos = a
    while pos < b:
        if pos + 9 > b:
            return False
        op, length = struct.unpack_from("<BQ", records, pos)
        if op not in (Op.SCHEMA, Op.CHANNEL) or pos + 9 + length > b:
            return False
        pos += 9 + length
    return True


def _load(
    src: _Input,
    records: Any,
    where: str,
    cmap: dict[int, int],
    sel: Selection,
    offs: np.ndarray | None = None,
    ci: ChunkIndex | None = None,
) -> _Batch:
    """The selected messages of ``records`` (a chunk's, found through its message indexes ``ci``
    where they hold, else by a scan; or the data section with ``offs``: the offsets of its
    top-level messages), with output channel ids and shifted times."""
    if offs is None and ci is not None:
        offs = _indexed_offsets(src, ci, records)
    if offs is None:
        found = scan_chunk(records, where)
        if found.error:
            raise McapToolError(f"{found.error}; run 'workbench doctor' then 'workbench recover'")
        o, chan, lt, pt, ln = found.offset, found.channel, found.log_time, found.publish_time, found.length
    else:
        arr = np.frombuffer(records, dtype=np.uint8)
        heads = np.ascontiguousarray(arr[offs[:, None] + np.arange(31)])
        o = offs
        chan = np.ascontiguousarray(heads[:, 9:11]).view("<u2").reshape(-1)
        lt = np.ascontiguousarray(heads[:, 15:23]).view("<u8").reshape(-1).astype(np.int64)
        pt = np.ascontiguousarray(heads[:, 23:31]).view("<u8").reshape(-1).astype(np.int64)
        ln = np.ascontiguousarray(heads[:, 1:9]).view("<u8").reshape(-1).astype(np.int64) - 22
    out_chan = _lut(cmap)[chan.astype(np.int64)]
    lt = lt + src.shift_ns
    pt = pt + src.shift_ns
    keep = out_chan >= 0
    if sel.start_ns is not None:
        keep &= lt >= sel.start_ns
    if sel.end_ns is not None:
        keep &= lt < sel.end_ns
    if not keep.any():
        return _Batch.empty()
    if (lt < 0).any() and keep[lt < 0].any():
        raise McapToolError(f"{where}: a shift of {src.shift_ns / 1e9:+.9f} s makes log times negative")
    renamed = bool((out_chan[keep] != chan[keep]).any())
    o, out_chan, lt, pt, ln = o[keep], out_chan[keep], lt[keep], pt[keep], ln[keep] + 31
    base = np.frombuffer(records, dtype=np.uint8)
    batch = _Batch(base, out_chan.astype(np.uint16), lt, o, ln)
    shifted = src.shift_ns != 0
    # a copy of the kept records where they change (a chunk's bytes are read-only) or where they
    # lie in the mapped file itself (top-level messages: the map is closed when the tool ends)
    if renamed or shifted or isinstance(records, mmap.mmap):
        batch = batch.take(np.arange(o.size))
    if renamed or shifted:
        _rewrite(
            batch.records,
            batch.start,
            batch.chan if renamed else None,
            lt if shifted else None,
            pt if shifted else None,
        )
    return batch


# ------------------------------------------------------------------------------ the writer


class _Out:
    """An MCAP file written as it goes: header, schemas and channels first, chunks as they fill,
    then attachments, metadata and the summary; written to a temporary name, renamed on close."""

    def __init__(
        self, path: Path, schemas: list[Schema], channels: list[Channel], compression: str, chunk_size: int
    ) -> None:
        self.path = path
        self.tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.f = open(self.tmp, "wb")  # noqa: SIM115 - closed in close() / abort()
        self.crc = 0
        self.pos = 0
        self.schemas, self.channels = schemas, channels
        self.compression, self.chunk_size = compression, chunk_size
        self.counts: dict[int, int] = {c.id: 0 for c in channels}
        self.chunks: list[ChunkIndex] = []
        self.span: list[int] = []
        self.pending: list[_Batch] = []
        self.pending_bytes = 0
        self._emit(MAGIC)
        self._emit(Header(profile="ros2", library=LIBRARY).encode())
        self._emit(b"".join(s.encode() for s in schemas))
        self._emit(b"".join(c.encode() for c in channels))

    def _emit(self, data: bytes) -> None:
        self.crc = crc32(data, self.crc)
        self.f.write(data)
        self.pos += len(data)

    def add_whole(self, whole: _Whole) -> None:
        """Copy a chunk and its message indexes as they are."""
        self.flush()
        ci, buf = whole.chunk, whole.src.buf
        start = self.pos
        self._emit(bytes(buf[ci.chunk_start_offset : ci.chunk_start_offset + ci.chunk_length]))
        offsets = {}
        for cid, off in sorted(ci.message_index_offsets.items(), key=lambda kv: kv[1]):
            (blen,) = struct.unpack_from("<I", buf, off + 11)
            offsets[cid] = self.pos
            self._emit(bytes(buf[off : off + 15 + blen]))
        self.chunks.append(
            ChunkIndex(
                ci.message_start_time,
                ci.message_end_time,
                start,
                ci.chunk_length,
                offsets,
                self.pos - start - ci.chunk_length,
                ci.compression,
                ci.compressed_size,
                ci.uncompressed_size,
            )
        )
        for cid, n in whole.counts.items():
            self.counts[cid] = self.counts.get(cid, 0) + n
        self.span = [min([whole.start, *self.span[:1]]), max([whole.end, *self.span[1:]])]

    def add(self, batch: _Batch | _Whole) -> None:
        if isinstance(batch, _Whole):
            self.add_whole(batch)
            return
        if not batch.log.size:
            return
        self.pending.append(batch)
        self.pending_bytes += int(batch.length.sum())
        if self.pending_bytes >= self.chunk_size:
            self.flush()

    def flush(self) -> None:
        if not self.pending:
            return
        pending, self.pending, self.pending_bytes = self.pending, [], 0
        # the pending messages' records back to back, gathered once from each batch
        records = b"".join(_messages_of(p.records, p.start, p.length) for p in pending if p.log.size)
        length = np.concatenate([p.length for p in pending])
        log = np.concatenate([p.log for p in pending])
        chan = np.concatenate([p.chan for p in pending])
        start = np.cumsum(length) - length
        b = _Batch(np.frombuffer(records, dtype=np.uint8), chan, log, start, length)
        cum = np.cumsum(b.length)
        bounds = np.searchsorted(cum, np.arange(self.chunk_size, int(cum[-1]), self.chunk_size), side="left") + 1
        bounds = np.unique(np.concatenate([[0], bounds, [b.log.size]]))
        for a, z in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            s0, s1 = int(b.start[a]), int(b.start[z - 1] + b.length[z - 1])
            rel = b.start[a:z] - s0
            chunk, index_bytes, ci = build_chunk(
                records[s0:s1], b.log[a:z], rel, b.chan[a:z], self.compression, ZSTD_LEVEL, self.pos
            )
            self._emit(chunk)
            self._emit(index_bytes)
            self.chunks.append(ci)
        for cid, n in zip(*np.unique(b.chan, return_counts=True), strict=True):
            self.counts[int(cid)] = self.counts.get(int(cid), 0) + int(n)
        self.span = [min([int(b.log.min()), *self.span[:1]]), max([int(b.log.max()), *self.span[1:]])]

    def close(
        self, attachments: list[tuple[str, str, bytes, int, int]], metadata: list[tuple[str, dict[str, str]]]
    ) -> Path:
        try:
            self.flush()
            span = (self.span[0], self.span[1]) if self.span else (0, 0)
            write_tail(
                self.f,
                self.pos,
                self.crc,
                self.schemas,
                self.channels,
                self.counts,
                span,
                self.chunks,
                attachments,
                metadata,
            )
            self.f.flush()
            os.fsync(self.f.fileno())
            self.f.close()
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        if not self.f.closed:
            self.f.close()
        self.tmp.unlink(missing_ok=True)


# ------------------------------------------------------------------------------ merge


def _channel_maps(
    inputs: list[_Input], sel: Selection
) -> tuple[list[Schema], list[Channel], list[dict[int, int]], dict[int, str]]:
    """Output schemas and channels (the same ones merged) and, per input, old -> new channel ids."""
    schema_ids: dict[tuple[str, str, bytes], int] = {}
    channel_ids: dict[tuple[str, str, int, tuple[tuple[str, str], ...]], int] = {}
    schemas: list[Schema] = []
    channels: list[Channel] = []
    maps: list[dict[int, int]] = []
    for src in inputs:
        m: dict[int, int] = {}
        for cid, ch in sorted(src.channels.items()):
            if not sel.wants(ch.topic):
                continue
            sid = 0
            if ch.schema_id:
                sch = src.schemas.get(ch.schema_id)
                if sch is None:
                    raise McapToolError(
                        f"{src.path}: channel {cid} ({ch.topic}) names schema {ch.schema_id}, which the file lacks"
                    )
                skey = (sch.name, sch.encoding, bytes(sch.data))
                if skey not in schema_ids:
                    schema_ids[skey] = len(schemas) + 1
                    schemas.append(Schema(schema_ids[skey], sch.name, sch.encoding, bytes(sch.data)))
                sid = schema_ids[skey]
            ckey = (ch.topic, ch.message_encoding, sid, tuple(sorted(ch.metadata.items())))
            if ckey not in channel_ids:
                if len(channels) >= 65535:
                    raise McapToolError("more than 65,535 distinct channels: an MCAP file holds no more")
                channel_ids[ckey] = len(channels) + 1
                channels.append(Channel(channel_ids[ckey], sid, ch.topic, ch.message_encoding, dict(ch.metadata)))
            m[cid] = channel_ids[ckey]
        maps.append(m)
    return schemas, channels, maps, {c.id: c.topic for c in channels}


def _extras(
    inputs: list[_Input],
) -> tuple[list[tuple[str, str, bytes, int, int]], list[tuple[str, dict[str, str]]], list[str]]:
    """Every input's attachments and metadata records (shifted), an exact duplicate once."""
    atts: list[tuple[str, str, bytes, int, int]] = []
    metas: list[tuple[str, dict[str, str]]] = []
    notes: list[str] = []
    seen_a: set[tuple[str, str, bytes, int]] = set()
    seen_m: set[tuple[str, str]] = set()
    for src in inputs:
        s = src.index.summary
        for ai in s.attachment_indexes:
            try:
                att: Attachment = parse(Op.ATTACHMENT, src.buf[ai.offset + 9 : ai.offset + ai.length])
            except RecordError as err:
                raise McapToolError(f"{src.path}: attachment at byte {ai.offset}: {err}") from None
            key = (att.name, att.media_type, bytes(att.data), att.log_time + src.shift_ns)
            if key in seen_a:
                notes.append(f"attachment {att.name!r} of {src.path.name}: the same as one already kept, kept once")
                continue
            seen_a.add(key)
            atts.append((att.name, att.media_type, bytes(att.data), att.log_time + src.shift_ns, att.create_time))
        for mi in s.metadata_indexes:
            try:
                meta: Metadata = parse(Op.METADATA, src.buf[mi.offset + 9 : mi.offset + mi.length])
            except RecordError as err:
                raise McapToolError(f"{src.path}: metadata at byte {mi.offset}: {err}") from None
            key2 = (meta.name, json.dumps(meta.metadata, sort_keys=True))
            if key2 in seen_m:
                notes.append(f"metadata {meta.name!r} of {src.path.name}: the same as one already kept, kept once")
                continue
            seen_m.add(key2)
            metas.append((meta.name, dict(meta.metadata)))
    return atts, metas, notes


@dataclass(order=True)
class _Piece:
    start: int
    end: int
    order: int
    src: int = field(compare=False)
    chunk: ChunkIndex | None = field(compare=False, default=None)
    loose: np.ndarray | None = field(compare=False, default=None)


def _pieces(inputs: list[_Input], maps: list[dict[int, int]], sel: Selection) -> list[_Piece]:
    """Every chunk (and the top-level messages of a file) that may hold a selected message, in
    the order of their first (shifted) log time."""
    out: list[_Piece] = []
    k = 0
    for i, src in enumerate(inputs):
        for ci in src.index.summary.chunk_indexes:
            lo, hi = ci.message_start_time + src.shift_ns, ci.message_end_time + src.shift_ns
            if (sel.start_ns is not None and hi < sel.start_ns) or (sel.end_ns is not None and lo >= sel.end_ns):
                continue
            if ci.message_index_offsets and not set(ci.message_index_offsets) & set(maps[i]):
                continue
            out.append(_Piece(lo, hi, k, i, chunk=ci))
            k += 1
        offs = [o for cid, lst in src.index.loose.items() if cid in maps[i] for o in lst]
        if offs:
            arr = np.array(sorted(offs), dtype=np.int64)
            out.append(_Piece(src.index.start_ns + src.shift_ns, src.index.end_ns + src.shift_ns, k, i, loose=arr))
            k += 1
    return sorted(out)


@dataclass(frozen=True)
class _Whole:
    """A chunk that passes through unchanged: its compressed bytes and message indexes are
    copied (after its CRC and its message indexes were checked against its records)."""

    src: _Input
    chunk: ChunkIndex
    counts: dict[int, int]
    start: int
    end: int


def _passes_whole(src: _Input, ci: ChunkIndex, cmap: dict[int, int], sel: Selection) -> bool:
    """Whether every message of the chunk is kept as it is: no shift, every channel kept under
    its own id, the whole chunk inside the time range."""
    return (
        src.shift_ns == 0
        and bool(ci.message_index_offsets)
        and all(cmap.get(cid) == cid for cid in ci.message_index_offsets)
        and (sel.start_ns is None or ci.message_start_time >= sel.start_ns)
        and (sel.end_ns is None or ci.message_end_time < sel.end_ns)
    )


def _stream(inputs: list[_Input], maps: list[dict[int, int]], sel: Selection, whole: bool = False) -> Iterator[Any]:
    """Batches of selected messages in log-time order (ties: input order, then file order). A
    chunk is decompressed when the sweep reaches its first log time; messages are released once
    no chunk still to come can hold an earlier one. A chunk that overlaps nothing else and is
    kept whole is passed on as it is (``_Whole``) where ``whole`` allows it; else only ``_Batch``."""
    limits = default_limits()
    held = _Batch.empty()
    pieces = _pieces(inputs, maps, sel)
    for k, piece in enumerate(pieces):
        if held.log.size:
            ready = held.log < piece.start
            if ready.all() and bool((np.diff(held.log) >= 0).all()):
                yield held  # all of it, in order already: as it is
                held = _Batch.empty()
            elif ready.any():
                order = np.flatnonzero(ready)
                yield held.take(order[np.argsort(held.log[order], kind="stable")])
                held = held.take(np.flatnonzero(~ready))
        src = inputs[piece.src]
        if piece.chunk is not None:
            ci = piece.chunk
            where = f"{src.path}: chunk at byte {ci.chunk_start_offset}"
            try:
                records = chunk_records(src.buf, ci.chunk_start_offset, ci.chunk_length - 9, where, limits)
            except RecordError as err:
                raise McapToolError(f"{err}; run 'workbench doctor' then 'workbench recover'") from None
            alone = whole and not held.log.size and (k + 1 == len(pieces) or pieces[k + 1].start > piece.end)
            if alone and _passes_whole(src, ci, maps[piece.src], sel):
                offs = _indexed_offsets(src, ci, records)
                if offs is not None:
                    chan = np.frombuffer(records, dtype=np.uint8)[offs[:, None] + 9 + np.arange(2)]
                    ids, n = np.unique(np.ascontiguousarray(chan).view("<u2").reshape(-1), return_counts=True)
                    yield _Whole(src, ci, dict(zip(ids.tolist(), n.tolist(), strict=True)), piece.start, piece.end)
                    continue
            batch = _load(src, records, where, maps[piece.src], sel, ci=ci)
        else:
            batch = _load(src, src.buf, f"{src.path}: data section", maps[piece.src], sel, piece.loose)
        if batch.log.size:
            held = _concat([held, batch]) if held.log.size else batch
    if held.log.size:
        yield held if bool((np.diff(held.log) >= 0).all()) else held.take(np.argsort(held.log, kind="stable"))


def merge(
    paths: Sequence[str | Path],
    out: str | Path,
    *,
    shifts_ns: list[int] | None = None,
    selection: Selection | None = None,
    compression: str = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> ToolReport:
    """``paths`` into one file ``out`` in log-time order, file i shifted by ``shifts_ns[i]``."""
    sel = selection or Selection()
    shifts = shifts_ns or [0] * len(paths)
    if len(shifts) != len(paths):
        raise McapToolError(f"{len(shifts)} time shifts for {len(paths)} files: give one per file (or none)")
    dest = Path(out)
    if any(Path(p).resolve() == dest.resolve() for p in paths):
        raise McapToolError(f"{dest}: the output is one of the inputs; write to another name")
    inputs: list[_Input] = []
    try:
        for p, s in zip(paths, shifts, strict=True):
            inputs.append(_open(p, s))
        schemas, channels, maps, topic_of = _channel_maps(inputs, sel)
        if not channels:
            known = sorted({c.topic for src in inputs for c in src.channels.values()})
            raise McapToolError(f"no topic matches the selection (topics: {', '.join(known) or 'none'})")
        atts, metas, notes = _extras(inputs)
        w = _Out(dest, schemas, channels, compression, chunk_size)
        try:
            for batch in _stream(inputs, maps, sel, whole=True):
                w.add(batch)
            w.close(atts, metas)
        except BaseException:
            w.abort()
            raise
    finally:
        for src in inputs:
            src.close()
    per_topic: dict[str, int] = {}
    for cid, n in w.counts.items():
        per_topic[topic_of[cid]] = per_topic.get(topic_of[cid], 0) + n
    return ToolReport(
        (str(dest),), sum(w.counts.values()), per_topic, len(atts), len(metas), len(w.chunks), tuple(notes)
    )


def filter_file(path: str | Path, out: str | Path, selection: Selection, **kw: Any) -> ToolReport:
    """The messages of ``path`` that ``selection`` wants, with its attachments and metadata."""
    return merge([path], out, selection=selection, **kw)


def split(
    path: str | Path,
    out_dir: str | Path,
    *,
    every_s: float | None = None,
    max_bytes: int | None = None,
    compression: str = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> ToolReport:
    """``path`` cut into ``out_dir/<stem>_<k>.mcap`` every ``every_s`` seconds of log time (from
    its first message), or when a piece's message records reach ``max_bytes`` (at least one
    message a piece); the first piece keeps the attachments and metadata."""
    if (every_s is None) == (max_bytes is None):
        raise McapToolError("split by time or by size: give one of every_s and max_bytes")
    if every_s is not None and not every_s > 0:
        raise McapToolError(f"split every {every_s} s: give a positive number of seconds")
    if max_bytes is not None and max_bytes < 1024:
        raise McapToolError(f"split at {max_bytes} bytes: give at least 1 KiB")
    src = _open(path)
    try:
        schemas, channels, maps, topic_of = _channel_maps([src], Selection())
        atts, metas, notes = _extras([src])
        piece_chunk = min(chunk_size, max_bytes or chunk_size)
        pieces = _Pieces(Path(out_dir), src.path.stem, schemas, channels, compression, piece_chunk, atts, metas)
        try:
            t0, k_cur = src.index.start_ns, None
            for batch in _stream([src], maps, Selection()):
                if every_s is not None:
                    k = (batch.log - t0) // round(every_s * 1e9)
                    for kk in np.unique(k).tolist():
                        out = pieces.rotate() if kk != k_cur or pieces.cur is None else pieces.cur
                        k_cur = kk
                        out.add(batch.take(np.flatnonzero(k == kk)))
                else:
                    assert max_bytes is not None
                    pieces.add_by_size(batch, max_bytes)
            pieces.finish()
        except BaseException:
            pieces.abort()
            raise
    finally:
        src.close()
    per_topic: dict[str, int] = {}
    total = 0
    for o in pieces.done:
        for cid, n_ in o.counts.items():
            per_topic[topic_of[cid]] = per_topic.get(topic_of[cid], 0) + n_
            total += n_
    return ToolReport(
        tuple(str(o.path) for o in pieces.done),
        total,
        per_topic,
        len(atts),
        len(metas),
        sum(len(o.chunks) for o in pieces.done),
        tuple(notes),
    )


class _Pieces:
    """The pieces a split writes, ``<stem>_<k>.mcap``: the first keeps the attachments and metadata."""

    def __init__(
        self,
        folder: Path,
        stem: str,
        schemas: list[Schema],
        channels: list[Channel],
        compression: str,
        chunk_size: int,
        atts: list[tuple[str, str, bytes, int, int]],
        metas: list[tuple[str, dict[str, str]]],
    ) -> None:
        self.folder, self.stem = folder, stem
        self.schemas, self.channels, self.compression, self.chunk_size = schemas, channels, compression, chunk_size
        self.atts, self.metas = atts, metas
        self.done: list[_Out] = []
        self.cur: _Out | None = None
        self.size = 0  # message bytes in the current piece

    def _close_current(self) -> None:
        if self.cur is not None:
            first = not self.done
            self.cur.close(self.atts if first else [], self.metas if first else [])
            self.done.append(self.cur)
            self.cur = None

    def rotate(self) -> _Out:
        self._close_current()
        name = self.folder / f"{self.stem}_{len(self.done)}.mcap"
        self.cur = _Out(name, self.schemas, self.channels, self.compression, self.chunk_size)
        self.size = 0
        return self.cur

    def add_by_size(self, batch: _Batch, max_bytes: int) -> None:
        """``batch`` into pieces of at most ``max_bytes`` of messages (at least one message a piece)."""
        a, n = 0, batch.log.size
        while a < n:
            out = self.cur if self.cur is not None and self.size < max_bytes else self.rotate()
            fits = int(np.searchsorted(np.cumsum(batch.length[a:]), max_bytes - self.size, side="right"))
            z = a + max(fits, 1 if self.size == 0 else 0)
            if z == a:  # the next message does not fit: a new piece
                self.rotate()
                continue
            part = batch.take(np.arange(a, z))
            out.add(part)
            self.size += int(part.length.sum())
            a = z

    def finish(self) -> None:
        if self.cur is None:
            self.rotate()  # an empty file still gives one (empty) piece
        self._close_current()

    def abort(self) -> None:
        for o in [*self.done, *([self.cur] if self.cur is not None else [])]:
            o.abort()
            o.path.unlink(missing_ok=True)


# ------------------------------------------------------------------------------ info


def first_time(paths: Sequence[str | Path]) -> int:
    """The earliest log time of the files (from their indexes: no chunk is read)."""
    starts = []
    for p in paths:
        src = _open(p)
        try:
            starts.append(src.index.start_ns)
        finally:
            src.close()
    return min(starts) if starts else 0


def info(path: str | Path) -> FileInfo:
    """Topics (type, count, rate, first and last time, bytes of their messages), the time range,
    size, chunks and compression, attachments and metadata of one file. Message bytes come from a
    pass over the chunks (their message headers only)."""
    src = _open(path)
    try:
        s = src.index.summary
        maps = {cid: cid for cid in src.channels}
        nbytes: dict[int, int] = {}
        first: dict[int, int] = {}
        last: dict[int, int] = {}
        counts: dict[int, int] = {}
        for batch in _stream([src], [maps], Selection()):
            for cid in np.unique(batch.chan).tolist():
                m = batch.chan == cid
                nbytes[cid] = nbytes.get(cid, 0) + int(batch.length[m].sum() - 31 * m.sum())
                counts[cid] = counts.get(cid, 0) + int(m.sum())
                lo, hi = int(batch.log[m].min()), int(batch.log[m].max())
                first[cid] = min(first.get(cid, lo), lo)
                last[cid] = max(last.get(cid, hi), hi)
        topics = []
        for cid, ch in sorted(src.channels.items(), key=lambda kv: kv[1].topic):
            n = counts.get(cid, 0)
            span = (last.get(cid, 0) - first.get(cid, 0)) / 1e9
            sch = s.schemas.get(ch.schema_id)
            topics.append(
                TopicSummary(
                    ch.topic,
                    sch.name if sch else "",
                    ch.message_encoding,
                    n,
                    first.get(cid, 0),
                    last.get(cid, 0),
                    (n - 1) / span if n > 1 and span > 0 else None,
                    nbytes.get(cid, 0),
                )
            )
        return FileInfo(
            str(src.path),
            os.path.getsize(src.path),
            src.index.start_ns,
            src.index.end_ns,
            sum(counts.values()),
            len(s.chunk_indexes),
            tuple(sorted({ci.compression or "none" for ci in s.chunk_indexes})),
            tuple(a.name for a in s.attachment_indexes),
            tuple(m.name for m in s.metadata_indexes),
            tuple(topics),
        )
    finally:
        src.close()


# ------------------------------------------------------------------------------ cat


WINDOW_BYTES = 32 << 20  # decompressed records a window of cat holds (memory stays near this)


def _windows(path: Path, sel: Selection) -> list[tuple[int, int]]:
    """Log-time windows [a, b) of about ``WINDOW_BYTES`` of chunk records each, covering the selection."""
    with LogReader(path) as r:
        chunks = sorted(r.index.summary.chunk_indexes, key=lambda c: c.message_start_time)
        lo, hi = r.index.start_ns, r.index.end_ns + 1
    if sel.start_ns is not None:
        lo = max(lo, sel.start_ns)
    if sel.end_ns is not None:
        hi = min(hi, sel.end_ns)
    cuts, held = [], 0
    for ci in chunks:
        if held >= WINDOW_BYTES and lo < ci.message_start_time < hi:
            cuts.append(ci.message_start_time)
            held = 0
        held += ci.uncompressed_size
    edges = [lo, *cuts, hi]
    return [(a, b) for a, b in itertools.pairwise(edges) if b > a]


def _flat(frame: Any) -> Any:
    """Array and list columns as one column per element (``name[i]``), for CSV."""
    import polars as pl  # noqa: PLC0415

    cols = []
    for name in frame.columns:
        s = frame[name]
        if isinstance(s.dtype, pl.Array):
            block = s.to_numpy().reshape(s.len(), -1)
            cols += [pl.Series(f"{name}[{i}]", block[:, i]) for i in range(block.shape[1])]
        elif isinstance(s.dtype, pl.List):
            cols.append(s.cast(pl.List(pl.String)).list.join(" ").alias(name))
        else:
            cols.append(s)
    return pl.DataFrame(cols)


def cat(
    path: str | Path,
    out: IO[str],
    selection: Selection | None = None,
    fmt: str = "ndjson",
    progress: Callable[[int], None] | None = None,
) -> int:
    """Messages of the selected (CDR) topics as ndjson lines (``topic``, ``log_time`` in integer
    ns, then the fields by flat name, times as integer ns), in log-time order; or, for one topic,
    CSV with a header (arrays as one column per element, ``name[i]``). Returns the messages
    written."""
    import polars as pl  # noqa: PLC0415

    sel = selection or Selection()
    p = Path(path)
    with LogReader(p) as r:
        topics = [t for t, info_ in sorted(r.topics().items()) if sel.wants(t)]
        if not topics:
            raise McapToolError(f"{p}: no topic matches the selection (topics: {', '.join(sorted(r.topics()))})")
        if fmt == "csv" and len(topics) != 1:
            raise McapToolError(
                f"CSV holds one topic's columns: choose one with --topic (matched: {', '.join(topics)})"
            )
        not_cdr = [t for t in topics if r.topics()[t].message_encoding != "cdr"]
        if not_cdr:
            raise McapToolError(f"{p}: {', '.join(not_cdr)} are not CDR; 'mcap filter' copies any encoding as it is")
        written = 0
        header = True
        for a, b in _windows(p, sel):
            parts: list[tuple[np.ndarray, list[str]]] = []
            for t in topics:
                frame = r.read_frame(t, a, b)
                if not frame.height:
                    continue
                if fmt == "csv":
                    frame = _flat(frame.with_columns(pl.col("log_time").cast(pl.Int64)))
                    out.write(frame.write_csv(include_header=header))
                    header = False
                    written += frame.height
                    continue
                frame = frame.select(pl.lit(t).alias("topic"), pl.all())
                lines = frame.write_ndjson().splitlines()
                parts.append((frame["log_time"].to_numpy(), lines))
            if parts:
                times = np.concatenate([p_[0] for p_ in parts])
                lines_all = [line for p_ in parts for line in p_[1]]
                for i in np.argsort(times, kind="stable").tolist():
                    out.write(lines_all[i] + "\n")
                written += len(lines_all)
            if progress is not None:
                progress(written)
    return written


def to_parquet(path: str | Path, topic: str, out: str | Path, selection: Selection | None = None) -> int:
    """One topic's messages as a Parquet file (columns as ``read_frame`` gives them), written a
    window at a time through a temporary name. Returns the rows written."""
    import pyarrow.parquet as pq  # noqa: PLC0415

    sel = selection or Selection()
    p, dest = Path(path), Path(out)
    writer = None
    rows = 0
    with atomic_file(dest) as tmp:
        try:
            with LogReader(p) as r:
                if topic not in r.topics():
                    raise McapToolError(f"{p}: no topic {topic!r} (topics: {', '.join(sorted(r.topics()))})")
                for a, b in _windows(p, sel):
                    table = r.read_frame(topic, a, b).to_arrow()
                    if not table.num_rows:
                        continue
                    if writer is None:
                        writer = pq.ParquetWriter(tmp, table.schema, compression="zstd")
                    writer.write_table(table)
                    rows += table.num_rows
            if writer is None:
                raise McapToolError(f"{p}: topic {topic} has no message in the selection")
        finally:
            if writer is not None:
                writer.close()  # before the rename
    return rows


__all__ = [
    "FileInfo",
    "McapToolError",
    "Selection",
    "ToolReport",
    "cat",
    "filter_file",
    "first_time",
    "info",
    "merge",
    "split",
    "to_parquet",
]
