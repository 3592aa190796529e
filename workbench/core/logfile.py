"""MCAP files of the log contract: a columnar writer and a columnar reader (ros2msg schemas, CDR).

The writer takes whole columns per topic (``write_columns``) or single messages (``write``),
merges all topics in log-time order into chunks (zstd by default, lz4 or none), and writes
message indexes, a full summary (schemas, channels, statistics, chunk/attachment/metadata
indexes, summary offsets) and CRCs. Output goes to a temporary name and is renamed only when
``close()`` succeeds.

The reader reads any valid MCAP: channels and schemas from wherever the file has them (summary,
data section, chunks), counts from the statistics, the message indexes or a scan, in that order;
a file without a summary is indexed by one streaming pass. It gathers one channel's payloads with
numpy and decodes them in one structured-array view (see ``workbench.core.cdr``). Every record
goes through ``workbench.core.records``. Times are integer nanoseconds throughout.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import mmap
import os
import struct
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
from numpy.lib.stride_tricks import as_strided

from workbench import __version__
from workbench.core import cdr
from workbench.core.cdr import schema_text
from workbench.core.contract import TOPIC_BY_NAME
from workbench.core.errors import ContractError, LogFileError
from workbench.core.files import settled
from workbench.core.frames import qos_profile
from workbench.core.payloads import Builder, Payloads
from workbench.core.records import (
    COMPRESSIONS,
    FOOTER_SIZE,
    MAGIC,
    MESSAGE_PREFIX,
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkHeader,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Limits,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Op,
    RecordError,
    Schema,
    Statistics,
    Summary,
    SummaryOffset,
    chunk_records,
    compress,
    crc32,
    default_limits,
    distinct,
    iter_inner,
    parse,
    read_footer,
    read_summary,
    scan_chunk,
    summary_crc_ok,
    walk,
)

# 1 MiB of uncompressed records per chunk (docs/decisions.md item 38): per-chunk work dominates
# small chunks; against 128 KiB, a whole read takes half the time, a write 0.8 and a 1 s range
# query 0.5, at the same compression ratio.
DEFAULT_CHUNK_SIZE = 1024 * 1024
ZSTD_BLOCK = 16 * 1024  # zstd blocks are flushed every 16 KiB of records inside a large chunk
ZSTD_BLOCKS_ABOVE = 2 * DEFAULT_CHUNK_SIZE  # chunks larger than this are flushed in blocks
CHUNKS_PER_TASK = 4  # chunks one thread's task takes (a task per small chunk costs more than it saves)
ZSTD_LEVEL = 1  # measured (docs/decisions.md item 38): the ratio of level 3 within 5%, 1.5-2x faster
IO_THREADS = min(4, os.cpu_count() or 1)  # chunks compressed (and read) at once
READ_BATCH_BYTES = 64 * 1024 * 1024  # decompressed records a column read decodes at a time
WRITE_BUFFER_BYTES = 256 * 1024 * 1024  # records a writer holds before it writes them as chunks
WRITE_SLICE_BYTES = 64 * 1024 * 1024  # payloads write_raw turns into records at a time
WRITE_SLICE_ROWS = 100_000  # messages write_columns encodes at a time
LIBRARY = f"tracked-workbench/{__version__}"


def _head_dtype(width: int) -> np.dtype:
    """A message record's head, in a row of ``width`` bytes (the message's data after it)."""
    return np.dtype(
        {
            "names": ["op", "len", "ch", "seq", "lt", "pt"],
            "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"],
            "offsets": [0, 1, 9, 11, 15, 23],
            "itemsize": width,
        }
    )


@dataclass
class _Batch:
    log_time: np.ndarray  # int64 ns
    records: np.ndarray  # message records, concatenated (uint8)
    lengths: np.ndarray  # record length of each message (bytes)


@dataclass
class _Channel:
    id: int
    topic: str
    msgtype: str
    schema_id: int
    message_encoding: str = "cdr"
    metadata: dict[str, str] = field(default_factory=dict)
    batches: list[_Batch] = field(default_factory=list)
    count: int = 0
    pending: list[tuple[int, dict[str, Any]]] = field(default_factory=list)


class LogWriter:
    """Writes one MCAP file of the log contract; use as a context manager or call ``close()``."""

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        zstd_level: int = ZSTD_LEVEL,
        max_buffer_bytes: int = WRITE_BUFFER_BYTES,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise LogFileError(f"unsupported compression {compression!r} (use 'zstd', 'lz4' or '')")
        self.path = Path(path)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._chunk_size = chunk_size
        self._compression = compression
        self._level = zstd_level
        self._schemas: dict[tuple[str, str, bytes], int] = {}  # (name, encoding, data) -> id
        self._channels: dict[str, _Channel] = {}
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._attachments: list[tuple[str, str, bytes, int, int]] = []
        self._closed = False
        self._max_buffer = max_buffer_bytes
        self._buffered = 0  # bytes of records in the channels' batches
        self._out: _Output | None = None  # the temporary file, from the first flush

    # -- declaration -----------------------------------------------------------------------
    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        if not name and not data:
            return 0  # schemaless channel
        key = (name, encoding, data)
        if key not in self._schemas:
            self._schemas[key] = len(self._schemas) + 1
        return self._schemas[key]

    def add_topic(self, topic: str, msgtype: str | None = None, metadata: dict[str, str] | None = None) -> None:
        """Declare a topic; contract topics know their type, others must name one."""
        if topic in self._channels:
            return
        if msgtype is None:
            if topic not in TOPIC_BY_NAME:
                raise ContractError(f"topic {topic!r} is not in the log contract: give its message type")
            msgtype = TOPIC_BY_NAME[topic].msgtype
        cdr.fields_of(msgtype)  # raises for unknown types
        sid = self._schema_id(msgtype, "ros2msg", schema_text(msgtype).encode())
        meta = {"offered_qos_profiles": qos_profile(topic), **(metadata or {})}
        self._channels[topic] = _Channel(len(self._channels) + 1, topic, msgtype, sid, metadata=meta)

    def add_raw_topic(
        self,
        topic: str,
        msgtype: str,
        schema_data: bytes,
        *,
        schema_encoding: str = "ros2msg",
        message_encoding: str = "cdr",
        metadata: dict[str, str] | None = None,
        key: str | None = None,
    ) -> None:
        """Declare a channel whose schema is given as is (recovered or foreign files). An empty
        ``msgtype`` and ``schema_data`` make a schemaless channel. ``key`` (default: the topic)
        names the channel for ``write_raw`` where two channels share a topic."""
        key = key or topic
        if key in self._channels:
            return
        sid = self._schema_id(msgtype, schema_encoding, bytes(schema_data))
        meta = dict(metadata or {})
        if message_encoding == "cdr":
            meta.setdefault("offered_qos_profiles", qos_profile(topic))
        self._channels[key] = _Channel(len(self._channels) + 1, topic, msgtype, sid, message_encoding, meta)

    def write_raw(
        self,
        topic: str,
        log_time: np.ndarray,
        payloads: Sequence[bytes],
        *,
        publish_time: np.ndarray | None = None,
        sequence: np.ndarray | None = None,
    ) -> None:
        """Write already encoded payloads of a channel declared with ``add_raw_topic`` (by key),
        ``WRITE_SLICE_BYTES`` of them at a time (a long log's topic is not copied whole)."""
        if topic not in self._channels:
            raise ContractError(f"{topic!r} must be declared with add_raw_topic first")
        lt = np.asarray(log_time, dtype=np.int64)
        if not lt.size:
            return
        packed = payloads if isinstance(payloads, Payloads) else None
        ends = packed.ends if packed is not None else np.cumsum([len(p) for p in payloads], dtype=np.int64)
        cuts = np.searchsorted(ends, np.arange(WRITE_SLICE_BYTES, int(ends[-1]), WRITE_SLICE_BYTES), side="right")
        bounds = [0, *np.unique(cuts[(cuts > 0) & (cuts < lt.size)]).tolist(), lt.size]
        # one size throughout: each slice's rows (from a file, the next read while this is written)
        slices = packed.row_slices(bounds) if packed is not None and packed.size() is not None else None
        for a, b in itertools.pairwise(bounds):
            data: np.ndarray | list[bytes]
            if slices is not None:
                rows = next(slices)
                if b - a > 1:  # the records built in one numpy operation
                    data = np.empty((b - a, MESSAGE_PREFIX + rows.shape[1]), dtype=np.uint8)
                    data[:, MESSAGE_PREFIX:] = rows
                else:
                    data = [rows[0].tobytes()]
            else:
                part = packed[a:b] if packed is not None else Payloads.of(list(payloads[a:b]))
                size = part.size()
                if size is not None and len(part) > 1:  # one size: the records are built in one numpy operation
                    data = np.empty((len(part), MESSAGE_PREFIX + size), dtype=np.uint8)
                    data[:, MESSAGE_PREFIX:] = part.rows()
                else:
                    data = list(part)
            self._add_batch(
                self._channels[topic],
                lt[a:b],
                data,
                None if publish_time is None else np.asarray(publish_time)[a:b],
                None if sequence is None else np.asarray(sequence)[a:b],
            )

    # -- data ------------------------------------------------------------------------------
    def write_columns(self, topic: str, log_time: np.ndarray, columns: dict[str, Any]) -> None:
        """Write len(log_time) messages; each column is an array of that length or a constant."""
        self.add_topic(topic)
        ch = self._channels[topic]
        lt = np.asarray(log_time, dtype=np.int64)
        if lt.ndim != 1:
            raise ContractError(f"{topic}: log_time must be a 1-D array of int64 nanoseconds")
        if lt.size and lt.min() < 0:
            raise ContractError(f"{topic}: log times must be non-negative nanoseconds")
        n = lt.size
        if n == 0:
            return
        publish = None
        if "publish_time" in columns:
            columns = dict(columns)
            publish = np.asarray(columns.pop("publish_time"), dtype=np.int64)
        columns = self._with_frame(topic, columns)

        def encoded(a: int) -> np.ndarray | list[bytes]:
            b = min(n, a + WRITE_SLICE_ROWS)
            part = columns if (a, b) == (0, n) else {k: v[a:b] if cdr.per_row(v, n) else v for k, v in columns.items()}
            return cdr.encode_columns(ch.msgtype, b - a, part, lead=MESSAGE_PREFIX)

        # A long log's topic is encoded a slice at a time, the slices on a few threads (numpy's
        # copies release the GIL), at most a few slices ahead of the one being buffered.
        starts = list(range(0, n, WRITE_SLICE_ROWS))
        with contextlib.ExitStack() as stack:
            if len(starts) > 1:
                pool = stack.enter_context(ThreadPoolExecutor(max_workers=IO_THREADS))
                slices: Iterator[np.ndarray | list[bytes]] = ahead(pool, encoded, starts, IO_THREADS)
            else:
                slices = map(encoded, starts)
            for a, payload in zip(starts, slices, strict=True):
                b = min(n, a + WRITE_SLICE_ROWS)
                self._add_batch(ch, lt[a:b], payload, None if publish is None else publish[a:b])

    @staticmethod
    def _with_frame(topic: str, columns: dict[str, Any]) -> dict[str, Any]:
        """Contract topics get their contract frame_id unless the caller gives one."""
        spec = TOPIC_BY_NAME.get(topic)
        if spec is None or "header.frame_id" in columns or cdr.fields_of(spec.msgtype)[0].name != "header":
            return columns
        return {**columns, "header.frame_id": spec.frame_id}

    def write(self, topic: str, log_time: int, message: dict[str, Any]) -> None:
        """Write one message given by flat field names (buffered, encoded at close)."""
        self.add_topic(topic)
        if log_time < 0:
            raise ContractError(f"{topic}: log times must be non-negative nanoseconds")
        self._channels[topic].pending.append((int(log_time), self._with_frame(topic, message)))

    def _add_batch(
        self,
        ch: _Channel,
        lt: np.ndarray,
        payload: np.ndarray | list[bytes],
        publish: np.ndarray | None = None,
        sequence: np.ndarray | None = None,
    ) -> None:
        n = lt.size
        seq = (
            np.asarray(sequence, dtype=np.uint64)
            if sequence is not None
            else np.arange(ch.count, ch.count + n, dtype=np.uint64)
        ) & 0xFFFFFFFF
        pt = lt if publish is None else np.asarray(publish, dtype=np.int64)
        if isinstance(payload, np.ndarray):  # (n, MESSAGE_PREFIX + size): each message after room for its head
            width = payload.shape[1]
            head = payload.view(_head_dtype(width)).reshape(n)
            head["op"] = Op.MESSAGE
            head["len"] = width - 9
            head["ch"] = ch.id
            head["seq"] = seq
            head["lt"] = lt
            head["pt"] = pt
            lengths = np.full(n, width, dtype=np.int64)
            records = payload.reshape(-1)  # the rows are the records: no copy
        else:
            parts = []
            for i, data in enumerate(payload):
                parts.append(
                    struct.pack("<BQHIQQ", Op.MESSAGE, 22 + len(data), ch.id, int(seq[i]), int(lt[i]), int(pt[i]))
                )
                parts.append(data)
            lengths = np.array([MESSAGE_PREFIX + len(d) for d in payload], dtype=np.int64)
            records = np.frombuffer(b"".join(parts), dtype=np.uint8)
        ch.batches.append(_Batch(lt, records, lengths))
        ch.count += n
        self._buffered += records.size
        if self._buffered > self._max_buffer:
            self._flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise ContractError(f"metadata {name!r}: keys and values must be strings ({bad[0]!r})")
        self._metadata.append((name, dict(data)))

    def add_attachment(
        self,
        name: str,
        data: bytes,
        media_type: str = "application/json",
        log_time: int = 0,
        create_time: int | None = None,
    ) -> None:
        self._attachments.append(
            (name, media_type, bytes(data), int(log_time), int(log_time if create_time is None else create_time))
        )

    # -- output ----------------------------------------------------------------------------
    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def abort(self) -> None:
        """Drop everything; nothing is left at the destination."""
        self._closed = True
        self._drop()

    def close(self) -> Path:
        if self._closed:
            return self.path
        self._closed = True
        for ch in self._channels.values():
            if ch.pending:
                ch.pending.sort(key=lambda p: p[0])
                lt = np.array([p[0] for p in ch.pending], dtype=np.int64)
                payload = [cdr.encode(ch.msgtype, m) for _, m in ch.pending]
                ch.pending = []
                self._add_batch(ch, lt, payload)
        try:
            self._flush()
            assert self._out is not None
            o = self._out
            write_tail(
                o.f,
                o.pos,
                o.crc,
                self._schema_records(),
                self._channel_records(),
                {ch.id: ch.count for ch in self._channels.values()},
                o.span,
                o.chunk_indexes,
                self._attachments,
                self._metadata,
            )
            o.f.flush()
            os.fsync(o.f.fileno())
            o.f.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self._drop()
            raise
        return self.path

    def _drop(self) -> None:
        if self._out is not None:
            self._out.f.close()
        self._tmp.unlink(missing_ok=True)

    def _schema_records(self) -> list[Schema]:
        return [Schema(sid, n, e, d) for (n, e, d), sid in sorted(self._schemas.items(), key=lambda x: x[1])]

    def _channel_records(self) -> list[Channel]:
        return [Channel(c.id, c.schema_id, c.topic, c.message_encoding, c.metadata) for c in self._channels.values()]

    def _flush(self) -> None:
        """Write the buffered messages of every topic as chunks, merged in log-time order (the
        file's header and the schemas and channels not written yet first), and forget them.

        At ``close``, and whenever more than ``max_buffer_bytes`` of records are buffered: a log
        written in several flushes has chunks whose times overlap (each flush's are in order),
        which every MCAP reader takes (they order messages by the chunk and message indexes).
        """
        if self._out is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            f = open(self._tmp, "wb")  # noqa: SIM115 - closed by close() or _drop()
            self._out = _Output(f)
            self._out.emit(MAGIC, first=True)
            self._out.emit(Header(profile="ros2", library=LIBRARY).encode())
        o = self._out
        schemas = [r for r in self._schema_records() if r.id not in o.declared_schemas]
        channels = [r for r in self._channel_records() if r.id not in o.declared_channels]
        if schemas or not o.declared_schemas:
            o.emit(b"".join(r.encode() for r in schemas))
        if channels or not o.declared_channels:
            o.emit(b"".join(r.encode() for r in channels))
        o.declared_schemas.update(r.id for r in schemas)
        o.declared_channels.update(r.id for r in channels)
        batches = [(ch, b) for ch in self._channels.values() for b in ch.batches]
        for ch in self._channels.values():
            ch.batches = []
        self._buffered = 0
        if batches:
            self._write_chunks(o, batches)

    def _write_chunks(self, o: _Output, batches: list[tuple[_Channel, _Batch]]) -> None:
        lt = np.concatenate([b.log_time for _, b in batches])
        lengths = np.concatenate([b.lengths for _, b in batches])
        chan = np.concatenate([np.full(b.log_time.size, ch.id, dtype=np.uint16) for ch, b in batches])
        # a message is (its batch's buffer, start, length): the buffers are not joined (a copy of
        # every record buffered)
        bufs = [b.records for _, b in batches]
        which = np.concatenate([np.full(b.log_time.size, i, dtype=np.int64) for i, (_, b) in enumerate(batches)])
        starts = np.concatenate([np.cumsum(b.lengths) - b.lengths for _, b in batches])
        del batches
        order = np.argsort(lt, kind="stable")
        lt, lengths, chan, starts, which = lt[order], lengths[order], chan[order], starts[order], which[order]
        total = int(lt.size)
        o.span = (
            (int(lt[0]), int(lt[-1]))
            if not o.chunk_indexes
            else (min(o.span[0], int(lt[0])), max(o.span[1], int(lt[-1])))
        )
        cum = np.cumsum(lengths)
        # Cut chunks at chunk_size bytes of records.
        bounds = np.searchsorted(cum, np.arange(self._chunk_size, int(cum[-1]), self._chunk_size), side="left") + 1
        bounds = np.unique(np.concatenate([[0], bounds, [total]]))
        spans = list(itertools.pairwise(bounds.tolist()))
        groups = [spans[i : i + CHUNKS_PER_TASK] for i in range(0, len(spans), CHUNKS_PER_TASK)]

        def squashed(group: list[tuple[int, int]]) -> list[tuple[Any, tuple[bytes, int]]]:
            out = []
            for a, b in group:
                data = _messages_across(bufs, which[a:b], starts[a:b], lengths[a:b])
                out.append((data, squash(self._compression, data, self._level)))
            return out

        # Chunks are compressed on a few threads (zstd and CRC-32 release the GIL), a few
        # groups ahead of the one written, so memory holds only those.
        with ThreadPoolExecutor(max_workers=IO_THREADS) as pool:
            done = itertools.chain.from_iterable(ahead(pool, squashed, groups, IO_THREADS))
            for (a, b), (data, sq) in zip(spans, done, strict=True):
                rel = (cum[a:b] - lengths[a:b]) - (cum[a] - lengths[a])
                chunk, index_bytes, ci = build_chunk(
                    data, lt[a:b], rel, chan[a:b], self._compression, self._level, o.pos, sq
                )
                o.emit(chunk)
                o.emit(index_bytes)
                o.chunk_indexes.append(ci)


@dataclass
class _Output:
    """The file a ``LogWriter`` writes, as far as it got: where it is, the data section's CRC so
    far, what it declared and the chunks it wrote."""

    f: IO[bytes]
    pos: int = 0
    crc: int = 0
    span: tuple[int, int] = (0, 0)
    declared_schemas: set[int] = field(default_factory=set)
    declared_channels: set[int] = field(default_factory=set)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)

    def emit(self, data: bytes, first: bool = False) -> None:
        self.crc = crc32(data) if first else crc32(data, self.crc)
        self.f.write(data)
        self.pos += len(data)


def ahead(pool: ThreadPoolExecutor, fn: Any, items: list[Any], ahead: int) -> Iterator[Any]:
    """``fn`` of each item, in order, computed on ``pool`` at most ``ahead`` items in advance."""
    pending: collections.deque[Any] = collections.deque()
    for item in items:
        pending.append(pool.submit(fn, item))
        if len(pending) > ahead:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


def squash(compression: str, data: Any, level: int) -> tuple[bytes, int]:
    """A chunk's records compressed (``records.compress``) and their CRC-32. A chunk larger than
    ``ZSTD_BLOCKS_ABOVE`` is flushed every ``ZSTD_BLOCK`` bytes, so that a cut leaves its first
    blocks readable; a smaller one is compressed in one call (a cut loses at most that chunk)."""
    block = ZSTD_BLOCK if len(data) > ZSTD_BLOCKS_ABOVE else None
    return compress(compression, data, level, block), crc32(data)


def _messages_of(records: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> Any:
    """The messages at ``starts`` (with ``lengths``) of ``records``, back to back: a view where
    they lie in order already (one topic, or topics written in time order), else one gather."""
    return _messages_across([records], np.zeros(starts.size, dtype=np.int64), starts, lengths)


def _messages_across(bufs: list[np.ndarray], which: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> Any:
    """``_messages_of`` where message i lies in ``bufs[which[i]]``: a view where they lie in order
    in one buffer, else each run of messages back to back in one buffer is one slice (one topic
    between two of another's, a batch after another) and the slices are joined."""
    ends = starts + lengths
    cut = np.flatnonzero((starts[1:] != ends[:-1]) | (which[1:] != which[:-1])) + 1
    if not cut.size:
        s0 = int(starts[0])
        return bufs[int(which[0])][s0 : s0 + int(lengths.sum())].data
    first = np.concatenate(([0], cut))
    last = np.concatenate((cut - 1, [starts.size - 1]))
    views = [memoryview(b.data) for b in bufs]
    return b"".join(
        [
            views[w][a:e]
            for w, a, e in zip(which[first].tolist(), starts[first].tolist(), ends[last].tolist(), strict=True)
        ]
    )


def build_chunk(
    data: Any,
    log_time: np.ndarray,
    rel: np.ndarray,
    chan: np.ndarray,
    compression: str,
    level: int,
    pos: int,
    squashed: tuple[bytes, int] | None = None,
) -> tuple[bytes, bytes, ChunkIndex]:
    """A chunk record of the message records ``data`` (their log times, offsets in ``data`` and
    channels given), written at file offset ``pos``, its message indexes and its chunk index;
    ``squashed`` is ``squash(compression, data, level)`` where it is computed already."""
    t_lo, t_hi = int(log_time.min()), int(log_time.max())
    body, data_crc = squashed if squashed is not None else squash(compression, data, level)
    comp = compression.encode()
    head = struct.pack("<QQQI", t_lo, t_hi, len(data), data_crc) + struct.pack("<I", len(comp))
    chunk = struct.pack("<BQ", Op.CHUNK, len(head) + len(comp) + 8 + len(body)) + head + comp
    chunk += struct.pack("<Q", len(body)) + body
    index_offsets: dict[int, int] = {}
    index_parts: list[bytes] = []
    index_start = pos + len(chunk)
    for cid in distinct(chan):
        sel = chan == cid
        pairs = np.empty((int(sel.sum()), 2), dtype="<u8")
        pairs[:, 0] = log_time[sel]
        pairs[:, 1] = rel[sel]
        index_offsets[cid] = index_start + sum(len(p) for p in index_parts)
        index_parts.append(MessageIndex(cid, pairs).encode())
    index_bytes = b"".join(index_parts)
    ci = ChunkIndex(
        message_start_time=t_lo,
        message_end_time=t_hi,
        chunk_start_offset=pos,
        chunk_length=len(chunk),
        message_index_offsets=index_offsets,
        message_index_length=len(index_bytes),
        compression=compression,
        compressed_size=len(body),
        uncompressed_size=len(data),
    )
    return chunk, index_bytes, ci


def write_tail(
    f: IO[bytes],
    pos: int,
    crc: int,
    schema_records: list[Schema],
    channel_records: list[Channel],
    counts: dict[int, int],
    span: tuple[int, int],
    chunk_indexes: list[ChunkIndex],
    attachments: list[tuple[str, str, bytes, int, int]],
    metadata: list[tuple[str, dict[str, str]]],
) -> None:
    """Everything after the last chunk: attachments, metadata, DataEnd with the data section's
    CRC (``crc`` so far, ``pos`` the offset reached), the full summary and the footer."""
    attachment_indexes: list[AttachmentIndex] = []
    metadata_indexes: list[MetadataIndex] = []
    for name, media, data, at, ct in attachments:
        rec = Attachment(at, ct, name, media, data, 0).encode()
        attachment_indexes.append(AttachmentIndex(pos, len(rec), at, ct, len(data), name, media))
        crc = crc32(rec, crc)
        f.write(rec)
        pos += len(rec)
    for name, meta in metadata:
        rec = Metadata(name, meta).encode()
        metadata_indexes.append(MetadataIndex(pos, len(rec), name))
        crc = crc32(rec, crc)
        f.write(rec)
        pos += len(rec)
    f.write(DataEnd(crc).encode())
    pos += 13

    summary_start = pos
    parts: list[bytes] = []
    offsets: list[SummaryOffset] = []
    size = 0

    def group(opcode: int, records: list[Any]) -> None:
        nonlocal size
        data = b"".join(r.encode() for r in records)
        if data:
            offsets.append(SummaryOffset(opcode, summary_start + size, len(data)))
            parts.append(data)
            size += len(data)

    group(Op.SCHEMA, schema_records)
    group(Op.CHANNEL, channel_records)
    stats = Statistics(
        message_count=sum(counts.values()),
        schema_count=len(schema_records),
        channel_count=len(channel_records),
        attachment_count=len(attachments),
        metadata_count=len(metadata),
        chunk_count=len(chunk_indexes),
        message_start_time=span[0],
        message_end_time=span[1],
        channel_message_counts=counts,
    )
    group(Op.STATISTICS, [stats])
    group(Op.CHUNK_INDEX, chunk_indexes)
    group(Op.ATTACHMENT_INDEX, attachment_indexes)
    group(Op.METADATA_INDEX, metadata_indexes)
    summary_offset_start = summary_start + size
    parts.append(b"".join(o.encode() for o in offsets))
    summary = b"".join(parts)
    footer_head = struct.pack("<BQQQ", Op.FOOTER, 20, summary_start, summary_offset_start)
    scrc = crc32(footer_head, crc32(summary))
    f.write(summary)
    f.write(Footer(summary_start, summary_offset_start, scrc).encode())
    f.write(MAGIC)


# ====================================================================================== reading


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str  # the schema's name ("" for a schemaless channel)
    count: int
    channel_id: int
    message_encoding: str = "cdr"
    schema_encoding: str = "ros2msg"


@dataclass
class FileIndex:
    """Where everything in one MCAP file is: the summary's view, completed by scans where the
    file's summary is absent or leaves something out."""

    summary: Summary
    counts: dict[int, int]
    start_ns: int
    end_ns: int
    loose: dict[int, list[int]] = field(default_factory=dict)  # channel -> offsets of top-level messages
    indexed: bool = True  # the file has a summary section
    sources: dict[str, str] = field(default_factory=dict)  # what each part came from


def _walk_data(buf: Any, end: int, path: Path) -> tuple[Summary, dict[int, list[int]], list[int]]:
    """One pass over the top-level records of the data section (chunks are not decompressed):
    schemas, channels, chunks (with the message indexes that follow them), top-level messages,
    attachment and metadata records."""
    w = walk(buf, len(MAGIC), end)
    if w.error:
        raise LogFileError(f"{path}: damaged data section ({w.error}); run 'workbench doctor' then 'workbench recover'")
    s = Summary()
    loose: dict[int, list[int]] = {}
    loose_times: list[int] = []
    last_chunk: dict[str, Any] | None = None
    chunks: list[dict[str, Any]] = []
    try:
        for op, off, length in w.records:
            if op == Op.CHUNK:
                head = ChunkHeader.parse(buf, off + 9, length, f"{path}: chunk at byte {off}")
                last_chunk = {"head": head, "offset": off, "length": 9 + length, "mx": {}, "mx_len": 0}
                chunks.append(last_chunk)
                continue
            if op == Op.MESSAGE_INDEX and last_chunk is not None:
                (cid,) = struct.unpack_from("<H", buf, off + 9)
                last_chunk["mx"][cid] = off
                last_chunk["mx_len"] += 9 + length
                continue
            last_chunk = None
            if op == Op.MESSAGE:
                if length < 22:
                    raise RecordError(f"message record at byte {off} is shorter than its header")
                cid, _, lt = struct.unpack_from("<HIQ", buf, off + 9)
                loose.setdefault(cid, []).append(off)
                loose_times.append(lt)
            elif op in (Op.SCHEMA, Op.CHANNEL):
                rec = parse(op, buf[off + 9 : off + 9 + length])
                (s.schemas if op == Op.SCHEMA else s.channels).setdefault(rec.id, rec)
            elif op == Op.ATTACHMENT:
                att = parse(op, buf[off + 9 : off + 9 + length])
                s.attachment_indexes.append(
                    AttachmentIndex(
                        off, 9 + length, att.log_time, att.create_time, len(att.data), att.name, att.media_type
                    )
                )
            elif op == Op.METADATA:
                meta = parse(op, buf[off + 9 : off + 9 + length])
                s.metadata_indexes.append(MetadataIndex(off, 9 + length, meta.name))
    except RecordError as err:
        raise LogFileError(f"{path}: {err}; run 'workbench doctor' then 'workbench recover'") from err
    for c in chunks:
        h: ChunkHeader = c["head"]
        s.chunk_indexes.append(
            ChunkIndex(
                h.message_start_time,
                h.message_end_time,
                c["offset"],
                c["length"],
                c["mx"],
                c["mx_len"],
                h.compression,
                h.records_length,
                h.uncompressed_size,
            )
        )
    return s, loose, loose_times


def _trusted_summary(
    buf: Any, footer: Footer, data_end: int, path: Path, validate_crcs: bool
) -> tuple[Summary, tuple[Summary, dict[int, list[int]], list[int]] | None]:
    """The summary section (empty where there is none), refused when its CRC fails or, without
    a CRC, when its schemas or channels disagree with the data section's; and that walk, if made."""
    s = Summary()
    if footer.summary_start:
        if validate_crcs and summary_crc_ok(buf, footer) is False:
            raise LogFileError(f"{path}: summary CRC mismatch, the summary is corrupt; run 'workbench recover'")
        try:
            s = read_summary(buf, footer)
        except RecordError as err:
            raise LogFileError(
                f"{path}: damaged summary section ({err}); run 'workbench doctor' then 'workbench recover'"
            ) from err
    walked: tuple[Summary, dict[int, list[int]], list[int]] | None = None
    if footer.summary_start and validate_crcs and not footer.summary_crc:
        # No CRC vouches for the summary: what it says of schemas and channels must agree with
        # the records of the data section (a walk over the top level, chunks skipped).
        walked = _walk_data(buf, data_end, path)
        for what, theirs, ours in (
            ("channel", s.channels, walked[0].channels),
            ("schema", s.schemas, walked[0].schemas),
        ):
            for key, rec in theirs.items():
                if key in ours and ours[key] != rec:
                    raise LogFileError(
                        f"{path}: the summary's {what} {key} disagrees with the data section's "
                        "(and no summary CRC was written); run 'workbench doctor' then 'workbench recover'"
                    )
    return s, walked


def _index_counts(buf: Any, s: Summary, loose: dict[int, list[int]], path: Path) -> dict[int, int]:
    """Messages per channel from the chunks' message indexes (16 bytes an entry) and the
    messages outside chunks."""
    counts = {cid: len(offs) for cid, offs in loose.items()}
    for ci in s.chunk_indexes:
        for cid, off in ci.message_index_offsets.items():
            if off + 15 > len(buf):
                raise LogFileError(f"{path}: a message index points past the end of the file (offset {off})")
            (blen,) = struct.unpack_from("<I", buf, off + 11)
            counts[cid] = counts.get(cid, 0) + blen // 16
    return counts


def _scan_counts(
    buf: Any, s: Summary, loose: dict[int, list[int]], path: Path, limits: Limits, validate_crcs: bool
) -> dict[int, int]:
    """Messages per channel by decompressing every chunk (its schemas and channels join ``s``)."""
    scanned: dict[int, int] = {cid: len(offs) for cid, offs in loose.items()}
    for ci in s.chunk_indexes:
        where = f"{path}: chunk at byte {ci.chunk_start_offset}"
        try:
            data = chunk_records(buf, ci.chunk_start_offset, ci.chunk_length - 9, where, limits, validate_crcs)
        except RecordError as err:
            raise LogFileError(f"{err}; run 'workbench recover'") from err
        found = scan_chunk(data, where)
        if found.error:
            raise LogFileError(f"{found.error}; run 'workbench recover'")
        for sch in found.schemas:
            s.schemas.setdefault(sch.id, sch)
        for chan in found.channels:
            s.channels.setdefault(chan.id, chan)
        for cid, n in zip(*np.unique(found.channel, return_counts=True), strict=True):
            scanned[int(cid)] = scanned.get(int(cid), 0) + int(n)
    return scanned


def index_file(buf: Any, path: Path, limits: Limits, validate_crcs: bool) -> FileIndex:
    """The index of a valid MCAP file held in ``buf`` (bytes or an mmap)."""
    size = len(buf)
    footer = read_footer(buf)
    if footer is None:
        raise LogFileError(
            f"{path}: truncated MCAP file (no footer and closing magic); run 'workbench recover {path} OUT.mcap'"
        )
    data_end = footer.summary_start if footer.summary_start else size - 8 - FOOTER_SIZE
    sources: dict[str, str] = {}
    s, walked = _trusted_summary(buf, footer, data_end, path, validate_crcs)
    stats = s.statistics
    referenced = set(stats.channel_message_counts) if stats else set()
    for ci in s.chunk_indexes:
        referenced |= set(ci.message_index_offsets)
    # A walk over the top-level records is cheap (chunks are skipped, not decompressed).
    unknown = stats is None
    need_walk = (
        not footer.summary_start
        or (not s.chunk_indexes and (unknown or stats.message_count > 0))  # type: ignore[union-attr]
        or (not s.attachment_indexes and (unknown or stats.attachment_count > 0))  # type: ignore[union-attr]
        or (not s.metadata_indexes and (unknown or stats.metadata_count > 0))  # type: ignore[union-attr]
        or bool(referenced - set(s.channels))
        or (not s.channels and (unknown or stats.channel_count > 0))  # type: ignore[union-attr]
    )
    loose: dict[int, list[int]] = {}
    loose_times: list[int] = []
    if need_walk:
        top, loose, loose_times = walked or _walk_data(buf, data_end, path)
        for sid, sch in top.schemas.items():
            s.schemas.setdefault(sid, sch)
        for cid, chan in top.channels.items():
            s.channels.setdefault(cid, chan)
        if not s.chunk_indexes:
            s.chunk_indexes = top.chunk_indexes
            sources["chunks"] = "data section"
        if not s.attachment_indexes:
            s.attachment_indexes = top.attachment_indexes
        if not s.metadata_indexes:
            s.metadata_indexes = top.metadata_indexes
        referenced |= set(loose)
        for ci in s.chunk_indexes:
            referenced |= set(ci.message_index_offsets)
    # Counts: statistics, else message indexes, else a scan of every chunk.
    counts: dict[int, int] | None = None
    if stats is not None and (stats.channel_message_counts or stats.message_count == 0):
        counts = dict(stats.channel_message_counts)
        sources["counts"] = "statistics"
    elif s.chunk_indexes and all(ci.message_index_offsets for ci in s.chunk_indexes):
        counts = _index_counts(buf, s, loose, path)
        sources["counts"] = "message indexes"
    missing_channels = bool(referenced - set(s.channels)) or (not s.channels and bool(s.chunk_indexes))
    if counts is None or missing_channels:
        scanned = _scan_counts(buf, s, loose, path, limits, validate_crcs)
        if counts is None:
            counts = scanned
            sources["counts"] = "scan"
    if stats is not None and stats.message_count:
        start_ns, end_ns = int(stats.message_start_time), int(stats.message_end_time)
    else:
        times = [t for ci in s.chunk_indexes for t in (ci.message_start_time, ci.message_end_time)] + loose_times
        start_ns, end_ns = (min(times), max(times)) if times else (0, 0)
    return FileIndex(s, counts, start_ns, end_ns, loose, bool(footer.summary_start), sources)


# Indexes of recently opened files, keyed by path, size, mtime and inode: reading a run topic by
# topic reopens it, and a long run's summary holds thousands of chunk indexes.
_INDEXES: dict[tuple[str, int, int, int, bool], FileIndex] = {}


class LogReader:
    """Reads an MCAP file by topic, as numpy columns or polars frames (CDR channels), or as raw
    payloads (any channel)."""

    def __init__(self, path: str | Path, *, validate_crcs: bool = True, limits: Limits | None = None) -> None:
        self.path = Path(path)
        self.validate_crcs = validate_crcs
        self.limits = limits or default_limits()
        self._kept: dict[int, bytes] | None = None
        self._kept_room = 0
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except IsADirectoryError as err:
            raise LogFileError(f"{self.path}: is a folder, not an MCAP file") from err
        except OSError as err:
            raise LogFileError(f"{self.path}: cannot open ({err.strerror})") from err
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise

    def _open(self) -> None:
        f = self._file
        st = os.fstat(f.fileno())
        size = st.st_size
        if size == 0:
            raise LogFileError(f"{self.path}: empty file, not an MCAP log")
        if f.read(8) != MAGIC:
            raise LogFileError(f"{self.path}: not an MCAP file (bad magic bytes at offset 0)")
        key = (str(self.path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino, self.validate_crcs)
        index = _INDEXES.get(key)
        if index is None:
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                index = index_file(buf, self.path, self.limits, self.validate_crcs)
            if settled(st):
                _INDEXES[key] = index
                while len(_INDEXES) > 16:
                    _INDEXES.pop(next(iter(_INDEXES)))
        self._index = index
        self._size = size

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- catalogue -------------------------------------------------------------------------
    @property
    def index(self) -> FileIndex:
        return self._index

    def topics(self) -> dict[str, TopicInfo]:
        s = self._index.summary
        out: dict[str, TopicInfo] = {}
        for cid, ch in sorted(s.channels.items()):
            if ch.topic in out:
                continue  # a second channel of one topic: read through channels()
            schema = s.schemas.get(ch.schema_id)
            out[ch.topic] = TopicInfo(
                ch.topic,
                schema.name if schema else "",
                int(self._index.counts.get(cid, 0)),
                cid,
                ch.message_encoding,
                schema.encoding if schema else "",
            )
        return out

    def channels(self) -> dict[int, Channel]:
        return dict(self._index.summary.channels)

    def schema(self, topic: str) -> Schema | None:
        info = self.topics().get(topic)
        if info is None:
            return None
        ch = self._index.summary.channels[info.channel_id]
        return self._index.summary.schemas.get(ch.schema_id)

    def time_range(self) -> tuple[int, int]:
        return self._index.start_ns, self._index.end_ns

    def metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        for idx in self._index.summary.metadata_indexes:
            rec = self._read_record(idx.offset, idx.length, Op.METADATA, "metadata")
            meta = parse(Op.METADATA, rec)
            out[meta.name] = meta.metadata
        return out

    def attachments(self) -> dict[str, bytes]:
        out: dict[str, bytes] = {}
        for idx in self._index.summary.attachment_indexes:
            rec = self._read_record(idx.offset, idx.length, Op.ATTACHMENT, "attachment")
            att = parse(Op.ATTACHMENT, rec)
            if self.validate_crcs and not att.crc_ok():
                raise LogFileError(f"{self.path}: attachment {att.name!r} at byte {idx.offset} fails its CRC")
            out[att.name] = att.data
        return out

    def _read_record(self, offset: int, length: int, opcode: int, what: str) -> bytes:
        if offset + length > self._size or length < 9:
            raise LogFileError(f"{self.path}: {what} index points past the end of the file (offset {offset})")
        data = os.pread(self._file.fileno(), length, offset)
        if data[0] != opcode:
            raise LogFileError(f"{self.path}: {what} index at offset {offset} does not point at a {what} record")
        try:
            return data[9:]
        except RecordError as err:  # pragma: no cover - slicing cannot fail
            raise LogFileError(str(err)) from err

    # -- messages --------------------------------------------------------------------------
    @contextlib.contextmanager
    def keep_chunks(self, max_bytes: int | None = None) -> Iterator[None]:
        """Within the block, each chunk is decompressed once for every topic read (up to
        ``max_bytes`` of them kept, by default the memory budget of ``[logfile] max_memory_mib``):
        topics are interleaved in chunks, so reading several topics one by one would otherwise
        decompress every chunk once per topic."""
        self._kept = {}
        self._kept_room = self.limits.max_memory_bytes if max_bytes is None else max_bytes
        try:
            yield
        finally:
            self._kept = None

    def _chunk_records(self, ci: ChunkIndex) -> bytes:
        kept = self._kept
        if kept is not None and ci.chunk_start_offset in kept:
            return kept[ci.chunk_start_offset]
        data = self._decompress_chunk(ci)
        if kept is not None and len(data) <= self._kept_room:
            kept[ci.chunk_start_offset] = data
            self._kept_room -= len(data)
        return data

    def _decompress_chunk(self, ci: ChunkIndex) -> bytes:
        where = f"{self.path}: chunk at offset {ci.chunk_start_offset}"
        if ci.chunk_start_offset + ci.chunk_length > self._size or ci.chunk_length < 9:
            raise LogFileError(f"{where} runs past the end of the file")
        raw = os.pread(self._file.fileno(), ci.chunk_length, ci.chunk_start_offset)  # thread-safe
        if raw[0] != Op.CHUNK:
            raise LogFileError(f"{where}: the chunk index does not point at a chunk")
        try:
            return chunk_records(raw, 0, len(raw) - 9, where, self.limits, self.validate_crcs)
        except RecordError as err:
            raise LogFileError(f"{err}; run 'workbench recover'") from err

    def _index_bytes(self, ci: ChunkIndex, channel_id: int) -> int | None:
        """The length of the entries of the chunk's message index for ``channel_id`` (16 bytes a
        message; None: no usable index)."""
        off = ci.message_index_offsets.get(channel_id)
        if off is None:
            return None
        head = os.pread(self._file.fileno(), 15, off)
        if len(head) != 15 or head[0] != Op.MESSAGE_INDEX:
            return None
        _, _, cid, blen = struct.unpack("<BQHI", head)
        return blen if cid == channel_id and blen % 16 == 0 and off + 15 + blen <= self._size else None

    def _offsets(self, ci: ChunkIndex, channel_id: int, records: bytes) -> np.ndarray:
        blen = self._index_bytes(ci, channel_id)
        if blen is not None:
            off = ci.message_index_offsets[channel_id]
            pairs = np.frombuffer(os.pread(self._file.fileno(), blen, off + 15), dtype="<u8").reshape(-1, 2)
            return pairs[:, 1].astype(np.int64)
        # No usable message index: walk the chunk's records.
        where = f"{self.path}: chunk at offset {ci.chunk_start_offset}"
        try:
            found = [
                pos - 9
                for op, pos, length in iter_inner(records, where)
                if op == Op.MESSAGE and length >= 22 and struct.unpack_from("<H", records, pos)[0] == channel_id
            ]
        except RecordError as err:
            raise LogFileError(f"{err}; run 'workbench recover'") from err
        return np.asarray(found, dtype=np.int64)

    def _loose(self, channel_id: int) -> tuple[bytes, np.ndarray] | None:
        """Top-level messages of a channel (files written without chunks): one read of the span
        that holds them, and their offsets in it."""
        offs = self._index.loose.get(channel_id)
        if not offs:
            return None
        first, last = min(offs), max(offs)
        (last_len,) = struct.unpack("<Q", os.pread(self._file.fileno(), 8, last + 1))
        span = os.pread(self._file.fileno(), last + 9 + last_len - first, first)
        return span, np.asarray(offs, dtype=np.int64) - first

    def _batches(
        self, topic: str, start: int | None, end: int | None, batch_bytes: int | None
    ) -> Iterator[tuple[np.ndarray, dict[int, list[tuple[int, np.ndarray]]]]]:
        """The messages of ``topic`` in [start, end), a batch of chunks at a time (about
        ``batch_bytes`` of decompressed records each; None: one batch), in the order the chunks are
        read (by start time; the data section's loose messages last): each batch's log times and its
        payload groups {size: [(position of the block's first message in the batch, rows (m, size))]}.
        """
        info = self.topics().get(topic)
        if info is None:
            raise ContractError(f"{self.path}: no topic {topic!r} (topics: {', '.join(sorted(self.topics()))})")
        selected = [
            ci
            for ci in sorted(
                self._index.summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)
            )
            if not (ci.message_index_offsets and info.channel_id not in ci.message_index_offsets)
            and not (start is not None and ci.message_end_time < start)
            and not (end is not None and ci.message_start_time >= end)
        ]
        batches: list[list[ChunkIndex]] = [[]]
        room = batch_bytes
        for ci in selected:
            if room is not None and batches[-1] and room < ci.uncompressed_size:
                batches.append([])
                room = batch_bytes
            batches[-1].append(ci)
            if room is not None:
                room -= ci.uncompressed_size

        def load(group: list[ChunkIndex]) -> list[tuple[bytes, np.ndarray]]:
            out = []
            for ci in group:
                records = self._chunk_records(ci)
                out.append((records, self._offsets(ci, info.channel_id, records)))
            return out

        loose = self._loose(info.channel_id)
        for k, batch in enumerate(batches):
            # zstd and CRC-32 release the GIL: chunks are read and decompressed on a few threads,
            # in groups (a task per small chunk costs more than it saves).
            tasks = [batch[i : i + CHUNKS_PER_TASK] for i in range(0, len(batch), CHUNKS_PER_TASK)]
            if len(tasks) > 1:
                with ThreadPoolExecutor(max_workers=IO_THREADS) as pool:
                    loaded = [x for part in pool.map(load, tasks) for x in part]
            else:
                loaded = load(batch)
            sources = [
                (f"{self.path}: chunk at offset {ci.chunk_start_offset}", records, offs)
                for ci, (records, offs) in zip(batch, loaded, strict=True)
                if offs.size
            ]
            del loaded
            if loose is not None and k == len(batches) - 1:
                sources.append((f"{self.path}: data section", loose[0], loose[1]))
            times: list[np.ndarray] = []
            groups: dict[int, list[tuple[int, np.ndarray]]] = {}
            n = 0
            for where, records, offs in sources:
                for size, sel, lt, rows in _gather(records, offs, info.channel_id, where):
                    keep = np.ones(lt.size, dtype=bool)
                    if start is not None:
                        keep &= lt >= start
                    if end is not None:
                        keep &= lt < end
                    if not keep.all():
                        sel, lt, rows = sel[keep], lt[keep], rows[keep]
                    groups.setdefault(size, []).append((n, rows))
                    times.append(lt)
                    n += lt.size
            yield (np.concatenate(times) if times else np.zeros(0, dtype=np.int64)), groups

    def raw_messages(self, topic: str) -> tuple[np.ndarray, Payloads]:
        """Every message of ``topic`` as its log time and payload bytes, in log-time order (any
        encoding), packed in one buffer (``Payloads``)."""
        return self.raw_topics([topic])[topic]

    def raw_topics(self, topics: Sequence[str]) -> dict[str, tuple[np.ndarray, Payloads]]:
        """``raw_messages`` of each of ``topics``, from one pass over the chunks (a chunk that
        holds several of them is decompressed once, not once per topic)."""
        known = self.topics()
        for topic in topics:
            if topic not in known:
                raise ContractError(f"{self.path}: no topic {topic!r} (topics: {', '.join(sorted(known))})")
        cids = {known[t].channel_id: t for t in topics}
        collect = RawCollector(self.path, set(cids))
        chunks = sorted(
            (
                ci
                for ci in self._index.summary.chunk_indexes
                if not ci.message_index_offsets or any(c in ci.message_index_offsets for c in cids)
            ),
            key=lambda c: (c.message_start_time, c.chunk_start_offset),
        )
        tasks = [chunks[i : i + CHUNKS_PER_TASK] for i in range(0, len(chunks), CHUNKS_PER_TASK)]

        def load(group: list[ChunkIndex]) -> list[bytes]:
            return [self._chunk_records(ci) for ci in group]

        with contextlib.ExitStack() as stack:
            if len(tasks) > 1:  # decompressed on a few threads, a few groups ahead of the one cut
                pool = stack.enter_context(ThreadPoolExecutor(max_workers=IO_THREADS))
                done: Iterator[bytes] = itertools.chain.from_iterable(ahead(pool, load, tasks, 2 * IO_THREADS))
            else:
                done = itertools.chain.from_iterable(map(load, tasks))
            for ci, records in zip(chunks, done, strict=True):
                for cid in cids:
                    if ci.message_index_offsets and cid not in ci.message_index_offsets:
                        continue
                    offs = self._offsets(ci, cid, records)
                    if offs.size:
                        where = f"{self.path}: chunk at offset {ci.chunk_start_offset}"
                        collect.add(cid, where, records, offs, (ci.message_start_time, ci.chunk_start_offset))
        for cid in cids:
            loose = self._loose(cid)
            if loose is not None:
                collect.add(cid, f"{self.path}: data section", loose[0], loose[1], LOOSE_LAST)
        return {topic: collect.messages(cid) for cid, topic in cids.items()}

    def read_columns(
        self,
        topic: str,
        start: int | None = None,
        end: int | None = None,
        fields: Sequence[str] | None = None,
    ) -> dict[str, np.ndarray]:
        """Every message of ``topic`` in [start, end) as columns; ``log_time`` first (int64 ns).

        ``fields``: only these (a field's name, or a prefix of names: ``"orientation"`` for its
        four; a field the topic lacks is not there, as in a read of every field). The file is decoded ``READ_BATCH_BYTES`` of chunks at a time and each batch cut to
        ``fields`` at once, so memory holds the columns asked for and one batch, not the topic's
        every field and every chunk.
        """
        info = self.topics().get(topic)
        if info is not None and info.message_encoding != "cdr":
            raise ContractError(
                f"{self.path}: topic {topic} is encoded as {info.message_encoding!r}; only CDR topics decode to columns"
            )
        msgtype = self.topics()[topic].msgtype if info is not None else ""
        joined = None
        if start is None and end is None and info is not None and info.count:
            joined = self._read_direct(topic, msgtype, info.count, fields)
        if joined is None:
            parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
            for lt, groups in self._batches(topic, start, end, READ_BATCH_BYTES):
                self._know(topic, msgtype, groups)
                if lt.size:
                    parts.append((lt, _wanted(self._decoded(topic, msgtype, lt.size, groups), fields)))
            joined = _joined(parts)
        if joined is None:  # batches decoded to different layouts: decode the topic as one
            lt, groups = next(self._batches(topic, start, end, None))
            joined = _joined([(lt, _wanted(self._decoded(topic, msgtype, lt.size, groups), fields))])
            assert joined is not None
        lt_all, cols = joined
        order = np.argsort(lt_all, kind="stable")
        if not bool((order == np.arange(order.size)).all()):
            lt_all = lt_all[order]
            for k in cols:  # one column at a time: memory holds one more, not a copy of them all
                cols[k] = cols[k][order]
        return {"log_time": lt_all, **cols}

    def _know(self, topic: str, msgtype: str, groups: dict[int, Any]) -> None:
        """Register the topic's schema where its type is not one the decoder knows."""
        if groups and not cdr.known(msgtype):
            schema = self.schema(topic)
            if schema is None or schema.encoding != "ros2msg":
                raise ContractError(f"{self.path}: topic {topic} has no ros2msg schema to decode it with")
            cdr.register_schema(msgtype, schema.data.decode("utf-8", "replace"))

    def _read_direct(
        self, topic: str, msgtype: str, count: int, fields: Sequence[str] | None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        """Every message of ``topic`` decoded chunk by chunk straight into columns of its
        ``count`` rows (``cdr.Target``), on a few threads: each chunk's place in the columns comes
        from its message index, so a thread decompresses, cuts and decodes its chunks into their
        rows on its own (zstd, CRC-32 and numpy's copies release the GIL). None where that does
        not hold: a chunk without a usable message index for the topic, messages outside chunks,
        messages not all of one size and one layout, or not ``count`` of them (the caller decodes
        in batches and joins them)."""
        cid = self.topics()[topic].channel_id
        if self._index.loose.get(cid):
            return None
        listed = [
            (ci, self._index_bytes(ci, cid))
            for ci in sorted(
                self._index.summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)
            )
            if cid in ci.message_index_offsets or not ci.message_index_offsets
        ]
        if any(blen is None for _, blen in listed):
            return None
        # chunks that list none of the topic's messages are left out: the first chunk decoded
        # (on this thread, before the others start) always gives the layout
        chunks = [ci for ci, blen in listed if blen]
        sizes = [blen // 16 for _, blen in listed if blen]
        if not chunks or sum(sizes) != count:
            return None
        starts = np.cumsum([0, *sizes])
        times = np.empty(count, dtype=np.int64)
        state: dict[str, Any] = {}  # the layout, its first message's bytes and the target

        class NotDirect(Exception):
            pass

        def decode(items: list[int]) -> None:
            for k in items:
                ci, at = chunks[k], int(starts[k])
                where = f"{self.path}: chunk at offset {ci.chunk_start_offset}"
                records = self._chunk_records(ci)
                offs = self._offsets(ci, cid, records)
                if offs.size != sizes[k]:
                    raise NotDirect
                groups = list(_gather(records, offs, cid, where))
                if len(groups) != 1:  # messages of several sizes
                    raise NotDirect
                ((size, _, lt, rows),) = groups
                if "target" not in state:
                    self._know(topic, msgtype, {size: [(0, rows)]})
                    layout = cdr.layout_of(msgtype, rows[0].tobytes())
                    wanted = None if fields is None else (lambda name: in_fields(name, fields))
                    state.update(layout=layout, first=rows[0].copy(), target=cdr.Target.of(layout, count, wanted))
                layout, first = state["layout"], state["first"]
                if size != layout.size or not layout.matches(rows, first):
                    raise NotDirect
                state["target"].fill(rows, at)
                times[at : at + lt.size] = lt

        tasks = [list(range(i, min(i + CHUNKS_PER_TASK, len(chunks)))) for i in range(0, len(chunks), CHUNKS_PER_TASK)]
        try:
            decode(tasks[0])  # the layout comes from the first chunk, before the threads start
            if len(tasks) > 1:
                with ThreadPoolExecutor(max_workers=IO_THREADS) as pool:
                    for _ in ahead(pool, decode, tasks[1:], 2 * IO_THREADS):
                        pass
        except (NotDirect, cdr.CdrError):
            return None
        return times, state["target"].columns()

    def _decoded(
        self, topic: str, msgtype: str, n: int, groups: dict[int, list[tuple[int, np.ndarray]]]
    ) -> dict[str, np.ndarray]:
        """One batch's payload groups as columns, its messages in the batch's order."""
        try:
            decoded = [
                (
                    np.concatenate([base + np.arange(rows.shape[0]) for base, rows in parts]),
                    cdr.decode_blocks(msgtype, [r for _, r in parts]),
                )
                for parts in groups.values()
            ]
        except cdr.CdrError as err:
            raise LogFileError(f"{self.path}: topic {topic}: {err}") from err
        keys = list(decoded[0][1])
        same = all(list(d) == keys for _, d in decoded) and all(
            d[k].shape[1:] == decoded[0][1][k].shape[1:] and d[k].dtype == decoded[0][1][k].dtype
            for _, d in decoded
            for k in keys
        )
        if len(decoded) == 1 and decoded[0][0].size == n and (decoded[0][0] == np.arange(n)).all():
            return decoded[0][1]
        out: dict[str, np.ndarray] = {}
        if len(decoded) == 1 or same:
            for k in keys:
                col = np.empty((n, *decoded[0][1][k].shape[1:]), dtype=decoded[0][1][k].dtype)
                for idx, d in decoded:
                    col[idx] = d[k]
                out[k] = col
            return out
        # Layouts differ between messages: decode every payload on its own, in order.
        payloads: list[bytes] = [b""] * n
        for parts in groups.values():
            for base, rows in parts:
                for i, r in enumerate(rows):
                    payloads[base + i] = r.tobytes()
        return cdr.decode_many(msgtype, payloads)

    def read_frame(
        self, topic: str, start: int | None = None, end: int | None = None, fields: Sequence[str] | None = None
    ) -> Any:
        """``read_columns`` as a polars DataFrame (fixed arrays become Array columns)."""
        import polars as pl  # noqa: PLC0415 - polars is only needed for frames

        cols = self.read_columns(topic, start, end, fields)
        series = []
        for name, col in cols.items():
            if col.dtype.kind == "U" and col.size and (col.strides == (0,) or (col == col[0]).all()):
                series.append(pl.repeat(str(col[0]), col.size, eager=True).alias(name))
            elif col.dtype == object and col.size and all(_same(x, col[0]) for x in col):
                # one value on every row (joint names, say): convert it once, then gather
                series.append(pl.Series(name, [col[0]]).gather(np.zeros(col.size, dtype=np.int64)))
            elif col.dtype == object and col.size and _equal_length_arrays(col):
                # variable-length arrays that happen to share a length (JointState): stack once
                flat = pl.Series(name, np.stack(list(col)))
                series.append(flat.cast(pl.List(flat.dtype.inner)))  # type: ignore[attr-defined]
            elif col.dtype == object or col.dtype.kind == "U":
                series.append(pl.Series(name, col.tolist()))
            elif col.ndim == 1:
                series.append(pl.Series(name, col))
            elif col.shape[1] == 0:
                empty = pl.Series(name, [[]], dtype=pl.List(pl.Float64))
                series.append(empty.gather(np.zeros(col.shape[0], dtype=np.int64)))
            else:
                series.append(pl.Series(name, col))
        return pl.DataFrame(series)


def in_fields(name: str, fields: Sequence[str]) -> bool:
    """Whether the column ``name`` is one of ``fields`` (a field's name, or a prefix of names:
    ``"orientation"`` holds ``orientation.x`` .. ``orientation.w``)."""
    return any(name == f or name.startswith(f + ".") for f in fields)


def _wanted(cols: dict[str, np.ndarray], fields: Sequence[str] | None) -> dict[str, np.ndarray]:
    """The columns named by ``fields`` (a name or a prefix of names; one the topic lacks gives
    none, as a read of every field would not have it either), each its own array, so that the
    batch's other columns are freed (a float column is a row of a block of several)."""
    if fields is None:
        return cols
    out: dict[str, np.ndarray] = {}
    for k, v in cols.items():  # in the message's order, as a read of every field gives them
        if in_fields(k, fields):
            out[k] = v if v.base is None or v.strides == (0,) else v.copy()
    return out


def _joined(
    parts: list[tuple[np.ndarray, dict[str, np.ndarray]]],
) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """The batches' times and columns end to end (``cdr.concat_columns``); None where the batches
    decoded to different fields, shapes, types or strings (the caller decodes the topic as one)."""
    if not parts:
        return np.zeros(0, dtype=np.int64), {}
    cols = cdr.concat_columns([c for _, c in parts])
    if cols is None:
        return None
    return (np.concatenate([t for t, _ in parts]) if len(parts) > 1 else parts[0][0]), cols


def _equal_length_arrays(col: np.ndarray) -> bool:
    first = col[0]
    if not isinstance(first, np.ndarray) or first.ndim != 1 or first.dtype.kind not in "fiub" or first.size == 0:
        return False
    return all(isinstance(x, np.ndarray) and x.shape == first.shape and x.dtype == first.dtype for x in col)


def _same(a: Any, b: Any) -> bool:
    """Equality of two decoded field values (lists, tuples, arrays or scalars)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))
    return bool(a == b)


LOOSE_LAST = (2**64, 2**64)  # the order key of a data section's loose messages: after every chunk


class RawCollector:
    """Messages gathered chunk by chunk into each channel's packed payloads (``Payloads``: in
    memory, or a temporary file for a long topic) and log times, and given back in the order
    ``LogReader.raw_messages`` reads them: chunks by (start time, offset), then a stable sort by
    log time. ``LogReader.raw_topics`` fills one; ``doctor`` fills one as its ``ChunkSink``
    (ingest's single pass over an MCAP), which also checks each message index against the
    messages its chunk holds (``consistent``: the same order, so the same messages as a read)."""

    def __init__(self, path: Path | str, channels: set[int] | None = None) -> None:
        self.path = path
        self.channels = channels  # None: every channel
        self.times: dict[int, list[np.ndarray]] = {}
        self.sizes: dict[int, list[np.ndarray]] = {}
        self.bufs: dict[int, Builder] = {}
        self.keys: dict[int, list[tuple[int, int, int]]] = {}  # channel -> (start time, offset, messages) per piece
        self.scanned: dict[tuple[int, int], np.ndarray] = {}  # (chunk, channel) -> offsets, until its index is seen
        self.consistent = True
        self.count = 0

    def add(self, cid: int, where: str, records: bytes, offs: np.ndarray, key: tuple[int, int]) -> None:
        """The messages at ``offs`` of ``records`` (a chunk's, ``key`` its start time and offset)."""
        if self.channels is None or cid in self.channels:
            self._keep(cid, list(_gather(records, offs, cid, where)), key, owned=False)

    def _keep(
        self, cid: int, pieces: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]], key: tuple[int, int], owned: bool
    ) -> None:
        buf = self.bufs.setdefault(cid, Builder())
        m = 0
        for _, _, lt, rows in pieces:  # several sizes: one block each
            buf.add(rows, owned=owned)
            self.sizes.setdefault(cid, []).append(np.full(rows.shape[0], rows.shape[1], dtype=np.int64))
            self.times.setdefault(cid, []).append(lt)
            m += rows.shape[0]
        self.keys.setdefault(cid, []).append((*key, m))
        self.count += m

    def chunk(self, offset: int, head: ChunkHeader, records: Any, found: Any) -> Any:
        """``doctor``'s sound chunk (``found``: its scan, ``records.ChunkMessages``), on the
        thread that examined it: its messages cut per channel, for ``keep``."""
        out = []
        for cid in distinct(found.channel):
            offs = found.offset[found.channel == cid]
            if self.channels is None or cid in self.channels:
                cut = _gather(records, offs, cid, f"{self.path}: chunk at offset {offset}")
                # copied here, on the examining thread, so that ``keep`` only appends them
                out.append((cid, offs, [(a, b, lt, np.array(rows, dtype=np.uint8)) for a, b, lt, rows in cut]))
        return (head.message_start_time, offset), out

    def keep(self, cut: Any) -> None:
        """What ``chunk`` cut, kept (``doctor`` calls it in file order, so that a file whose
        chunks lie in time order needs no reordering)."""
        key, per = cut
        for cid, offs, pieces in per:
            self.scanned[(key[1], cid)] = offs
            self._keep(cid, pieces, key, owned=True)

    def message_index(self, chunk_offset: int, channel_id: int, listed: np.ndarray) -> None:
        """``doctor``'s message index of the chunk at ``chunk_offset`` (after the chunk): the
        offsets it lists for ``channel_id``, in its order."""
        scanned = self.scanned.pop((chunk_offset, channel_id), None)
        if scanned is None:
            self.consistent &= not listed.size
        else:
            self.consistent &= bool(np.array_equal(listed, scanned))

    def messages(self, cid: int) -> tuple[np.ndarray, Payloads]:
        """A channel's log times and payloads, in log-time order (a stable sort of the chunks'
        order), and forgotten here."""
        lt_all = np.concatenate([np.zeros(0, np.int64), *self.times.pop(cid, [])])
        ends = np.cumsum(np.concatenate([np.zeros(0, np.int64), *self.sizes.pop(cid, [])]))
        packed = self.bufs.pop(cid, Builder()).finish(ends)
        keys = self.keys.pop(cid, [])
        pos = None  # the messages in the chunks' order, where it is not the order they came in
        if any(a[:2] > b[:2] for a, b in itertools.pairwise(keys)):
            firsts = np.cumsum([0, *(k[2] for k in keys[:-1])], dtype=np.int64)
            rank = sorted(range(len(keys)), key=lambda i: keys[i][:2])
            pos = np.concatenate([np.arange(firsts[i], firsts[i] + keys[i][2], dtype=np.int64) for i in rank])
        order = np.argsort(lt_all if pos is None else lt_all[pos], kind="stable")
        if pos is not None:
            order = pos[order]
        if bool((order == np.arange(order.size)).all()):
            return lt_all, packed
        return lt_all[order], packed.take(order)


def _gather(
    records: bytes, offs: np.ndarray, channel_id: int, where: str
) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Cut the messages at ``offs`` out of a chunk's records: (size, positions, log times, rows).

    Where the channel's messages sit back to back (a chunk of one topic), they are a view of the
    records; otherwise the rows of a strided window over the chunk are taken at ``offs`` (one
    copy, no per-message slicing); messages of several sizes are sliced one by one.
    """
    arr = np.frombuffer(records, dtype=np.uint8)
    if offs.min() < 0 or offs.max() + MESSAGE_PREFIX > arr.size:
        raise LogFileError(f"{where}: message index points past the chunk's data")
    (first_len,) = struct.unpack_from("<Q", records, int(offs[0]) + 1)
    rec_len = 9 + int(first_len)
    n = offs.size
    if first_len >= 22 and offs.max() + rec_len <= arr.size:
        if bool((np.diff(offs) == rec_len).all()):  # one run
            full = arr[int(offs[0]) : int(offs[0]) + n * rec_len].reshape(n, rec_len)
        else:
            full = as_strided(arr, shape=(arr.size - rec_len + 1, rec_len), strides=(1, 1))[offs]
        ops = full[:, 0]
        lens = full[:, 1:9].view("<u8")[:, 0]
        chans = full[:, 9:11].view("<u2")[:, 0]
        if (ops == Op.MESSAGE).all() and (lens == first_len).all() and (chans == channel_id).all():
            lt = full[:, 15:23].view("<u8")[:, 0].astype(np.int64)
            yield rec_len - MESSAGE_PREFIX, np.arange(n), lt, full[:, MESSAGE_PREFIX:]
            return
    # Messages of several sizes: one record at a time, grouped by payload size.
    by_size: dict[int, list[tuple[int, int, int]]] = {}
    for i, o in enumerate(offs.tolist()):
        op, length, ch = struct.unpack_from("<BQH", records, o)
        if op != Op.MESSAGE or ch != channel_id or length < 22 or o + 9 + length > arr.size:
            raise LogFileError(f"{where}: message index entry at byte {o} does not point at a message of its channel")
        (lt_i,) = struct.unpack_from("<Q", records, o + 15)
        by_size.setdefault(length - 22, []).append((i, o, lt_i))
    for size, items in by_size.items():
        pos = np.array([it[0] for it in items], dtype=np.int64)
        lt = np.array([it[2] for it in items], dtype=np.int64)
        mv = memoryview(records)
        rows = np.frombuffer(
            b"".join([mv[o + MESSAGE_PREFIX : o + MESSAGE_PREFIX + size] for _, o, _ in items]), dtype=np.uint8
        ).reshape(len(items), size)
        yield size, pos, lt, rows
