"""MCAP files of the log contract: a columnar writer and a columnar reader (ros2msg schemas, CDR).

The writer takes whole columns per topic (``write_columns``) or single messages (``write``),
merges all topics in log-time order into zstd chunks, and writes message indexes, a full
summary (schemas, channels, statistics, chunk/attachment/metadata indexes, summary offsets) and
CRCs. Output goes to a temporary name and is renamed only when ``close()`` succeeds.

The reader uses the summary and the per-chunk message indexes to gather one channel's payloads
with numpy and decodes them in one structured-array view (see ``workbench.core.cdr``). Times are
integer nanoseconds throughout.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import os
import struct
import threading
import zlib
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from workbench import __version__
from workbench.core import cdr
from workbench.core.contract import TOPIC_BY_NAME, schema_text
from workbench.core.errors import ContractError, LogFileError
from workbench.core.files import settled

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
MESSAGE_PREFIX = 31  # opcode 1 + length 8 + channel 2 + sequence 4 + log_time 8 + publish_time 8
# 128 KiB of uncompressed records per chunk: a 1 s range query reads only a few small chunks,
# while whole-file reads still see zstd ratios close to those of 1 MiB chunks.
DEFAULT_CHUNK_SIZE = 128 * 1024
ZSTD_BLOCK = 16 * 1024  # zstd blocks are flushed every 16 KiB of records inside a chunk
MAX_CHUNK_UNCOMPRESSED = 1 << 30  # bound on a size read from a chunk header
LIBRARY = f"tracked-workbench/{__version__}"
_LOCAL = threading.local()  # one zstd decompressor per thread (they are not thread-safe)


def _message_dtype(size: int) -> np.dtype:
    return np.dtype(
        [
            ("op", "u1"),
            ("len", "<u8"),
            ("ch", "<u2"),
            ("seq", "<u4"),
            ("lt", "<u8"),
            ("pt", "<u8"),
            ("data", "u1", (size,)),
        ]
    )


@dataclass
class _Batch:
    log_time: np.ndarray  # int64 ns
    records: bytes  # message records, concatenated
    lengths: np.ndarray  # record length of each message (bytes)


@dataclass
class _Channel:
    id: int
    topic: str
    msgtype: str
    schema_id: int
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
        zstd_level: int = 3,
    ) -> None:
        if compression not in ("zstd", ""):
            raise LogFileError(f"unsupported compression {compression!r} (use 'zstd' or '')")
        self.path = Path(path)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._chunk_size = chunk_size
        self._compression = compression
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._schemas: dict[str, int] = {}
        self._schema_data: dict[str, bytes] = {}
        self._channels: dict[str, _Channel] = {}
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._attachments: list[tuple[str, str, bytes, int]] = []
        self._closed = False

    # -- declaration -----------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str | None = None) -> None:
        """Declare a topic; contract topics know their type, others must name one."""
        if topic in self._channels:
            return
        if msgtype is None:
            if topic not in TOPIC_BY_NAME:
                raise ContractError(f"topic {topic!r} is not in the log contract: give its message type")
            msgtype = TOPIC_BY_NAME[topic].msgtype
        cdr.fields_of(msgtype)  # raises for unknown types
        if msgtype not in self._schemas:
            self._schemas[msgtype] = len(self._schemas) + 1
        self._channels[topic] = _Channel(len(self._channels) + 1, topic, msgtype, self._schemas[msgtype])

    def add_raw_topic(self, topic: str, msgtype: str, schema_data: bytes) -> None:
        """Declare a topic whose schema text is given as is (recovered or foreign files)."""
        if topic in self._channels:
            return
        if msgtype not in self._schemas:
            self._schemas[msgtype] = len(self._schemas) + 1
            self._schema_data[msgtype] = schema_data
        self._channels[topic] = _Channel(len(self._channels) + 1, topic, msgtype, self._schemas[msgtype])

    def write_raw(self, topic: str, log_time: np.ndarray, payloads: list[bytes]) -> None:
        """Write already encoded CDR payloads of a declared topic."""
        if topic not in self._channels:
            raise ContractError(f"{topic!r} must be declared with add_raw_topic first")
        lt = np.asarray(log_time, dtype=np.int64)
        if lt.size:
            self._add_batch(self._channels[topic], lt, list(payloads))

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
        payload = cdr.encode_columns(ch.msgtype, n, self._with_frame(topic, columns))
        self._add_batch(ch, lt, payload)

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

    def _add_batch(self, ch: _Channel, lt: np.ndarray, payload: np.ndarray | list[bytes]) -> None:
        n = lt.size
        seq = np.arange(ch.count, ch.count + n, dtype=np.uint64) & 0xFFFFFFFF
        if isinstance(payload, np.ndarray):
            size = payload.shape[1]
            rec = np.empty(n, dtype=_message_dtype(size))
            rec["op"] = OP_MESSAGE
            rec["len"] = 22 + size
            rec["ch"] = ch.id
            rec["seq"] = seq
            rec["lt"] = lt
            rec["pt"] = lt
            rec["data"] = payload
            lengths = np.full(n, MESSAGE_PREFIX + size, dtype=np.int64)
            records = rec.tobytes()
        else:
            parts = []
            for i, data in enumerate(payload):
                parts.append(
                    struct.pack("<BQHIQQ", OP_MESSAGE, 22 + len(data), ch.id, int(seq[i]), int(lt[i]), int(lt[i]))
                )
                parts.append(data)
            lengths = np.array([MESSAGE_PREFIX + len(d) for d in payload], dtype=np.int64)
            records = b"".join(parts)
        ch.batches.append(_Batch(lt, records, lengths))
        ch.count += n

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise ContractError(f"metadata {name!r}: keys and values must be strings ({bad[0]!r})")
        self._metadata.append((name, dict(data)))

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/json", log_time: int = 0) -> None:
        self._attachments.append((name, media_type, bytes(data), int(log_time)))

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
        self._tmp.unlink(missing_ok=True)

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
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(self._tmp, "wb") as f:
                self._write_file(f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(self._tmp, self.path)
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise
        return self.path

    def _write_file(self, f: IO[bytes]) -> None:
        crc = zlib.crc32(MAGIC)
        f.write(MAGIC)

        def emit(data: bytes) -> None:
            nonlocal crc
            crc = zlib.crc32(data, crc)
            f.write(data)

        rb = RecordBuilder()
        Header(profile="ros2", library=LIBRARY).write(rb)
        schema_records = [
            Schema(id=sid, name=mt, encoding="ros2msg", data=self._schema_data.get(mt) or schema_text(mt).encode())
            for mt, sid in self._schemas.items()
        ]
        channel_records = [
            Channel(id=ch.id, topic=ch.topic, message_encoding="cdr", schema_id=ch.schema_id, metadata={})
            for ch in self._channels.values()
        ]
        for schema_rec in schema_records:
            schema_rec.write(rb)
        for channel_rec in channel_records:
            channel_rec.write(rb)
        emit(rb.end())

        # All messages of all topics, merged in log-time order.
        batches = [(ch, b) for ch in self._channels.values() for b in ch.batches]
        chunk_indexes: list[ChunkIndex] = []
        counts = {ch.id: ch.count for ch in self._channels.values()}
        total = sum(counts.values())
        start_time = end_time = 0
        if total:
            lt = np.concatenate([b.log_time for _, b in batches])
            lengths = np.concatenate([b.lengths for _, b in batches])
            chan = np.concatenate([np.full(b.log_time.size, ch.id, dtype=np.uint16) for ch, b in batches])
            views = [memoryview(b.records) for _, b in batches]
            slices: list[memoryview] = []
            for view, b in zip(views, [b for _, b in batches], strict=True):
                ends = np.cumsum(b.lengths)
                starts = ends - b.lengths
                slices.extend(view[s:e] for s, e in zip(starts.tolist(), ends.tolist(), strict=True))
            order = np.argsort(lt, kind="stable")
            lt, lengths, chan = lt[order], lengths[order], chan[order]
            start_time, end_time = int(lt[0]), int(lt[-1])
            cum = np.cumsum(lengths)
            # Cut chunks at chunk_size bytes of records.
            bounds = np.searchsorted(cum, np.arange(self._chunk_size, int(cum[-1]), self._chunk_size), side="left") + 1
            bounds = np.unique(np.concatenate([[0], bounds, [total]]))
            order_list = order.tolist()
            pos = f.tell()
            for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
                data = b"".join([slices[i] for i in order_list[a:b]])
                rel = (cum[a:b] - lengths[a:b]) - (cum[a] - lengths[a])
                chunk = self._chunk_bytes(data, int(lt[a:b].min()), int(lt[a:b].max()))
                emit(chunk)
                chunk_start = pos
                pos += len(chunk)
                index_offsets: dict[int, int] = {}
                index_parts: list[bytes] = []
                c = chan[a:b]
                for cid in np.unique(c).tolist():
                    sel = c == cid
                    pairs = np.empty((int(sel.sum()), 2), dtype="<u8")
                    pairs[:, 0] = lt[a:b][sel]
                    pairs[:, 1] = rel[sel]
                    body = pairs.tobytes()
                    index_rec = struct.pack("<BQHI", OP_MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body)) + body
                    index_offsets[cid] = pos + sum(len(p) for p in index_parts)
                    index_parts.append(index_rec)
                index_bytes = b"".join(index_parts)
                emit(index_bytes)
                pos += len(index_bytes)
                chunk_indexes.append(
                    ChunkIndex(
                        message_start_time=int(lt[a:b].min()),
                        message_end_time=int(lt[a:b].max()),
                        chunk_start_offset=chunk_start,
                        chunk_length=len(chunk),
                        message_index_offsets=index_offsets,
                        message_index_length=len(index_bytes),
                        compression=self._compression,
                        compressed_size=self._last_compressed,
                        uncompressed_size=len(data),
                    )
                )

        rb = RecordBuilder()
        attachment_indexes: list[AttachmentIndex] = []
        metadata_indexes: list[MetadataIndex] = []
        pos = f.tell()
        for name, media, data, at in self._attachments:
            start = pos + rb.count
            Attachment(create_time=at, log_time=at, name=name, media_type=media, data=data).write(rb)
            attachment_indexes.append(
                AttachmentIndex(
                    offset=start,
                    length=rb.count - (start - pos),
                    create_time=at,
                    log_time=at,
                    data_size=len(data),
                    name=name,
                    media_type=media,
                )
            )
        for name, meta in self._metadata:
            start = pos + rb.count
            Metadata(name=name, metadata=meta).write(rb)
            metadata_indexes.append(MetadataIndex(offset=start, length=rb.count - (start - pos), name=name))
        emit(rb.end())
        rb = RecordBuilder()
        DataEnd(data_section_crc=crc).write(rb)
        f.write(rb.end())

        summary_start = f.tell()
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: Iterable[Any]) -> None:
            start = sb.count
            for r in records:
                r.write(sb)
            if sb.count > start:
                offsets.append(
                    SummaryOffset(group_opcode=opcode, group_start=summary_start + start, group_length=sb.count - start)
                )

        group(OP_SCHEMA, schema_records)
        group(OP_CHANNEL, channel_records)
        stats = Statistics(
            message_count=total,
            schema_count=len(schema_records),
            channel_count=len(channel_records),
            attachment_count=len(self._attachments),
            metadata_count=len(self._metadata),
            chunk_count=len(chunk_indexes),
            message_start_time=start_time,
            message_end_time=end_time,
            channel_message_counts=counts,
        )
        group(OP_STATISTICS, [stats])
        group(OP_CHUNK_INDEX, chunk_indexes)
        group(OP_ATTACHMENT_INDEX, attachment_indexes)
        group(OP_METADATA_INDEX, metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for off in offsets:
            off.write(sb)
        summary = sb.end()
        scrc = zlib.crc32(summary)
        scrc = zlib.crc32(struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start), scrc)
        f.write(summary)
        rb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=scrc).write(rb)
        f.write(rb.end())
        f.write(MAGIC)

    _last_compressed = 0

    def _chunk_bytes(self, data: bytes, start: int, end: int) -> bytes:
        ucrc = zlib.crc32(data)
        if self._compression == "zstd":
            # Flushed in blocks so that a chunk torn by a crash still yields its first blocks.
            cobj = self._zstd.compressobj(size=len(data))
            parts = []
            for i in range(0, len(data), ZSTD_BLOCK):
                parts.append(cobj.compress(data[i : i + ZSTD_BLOCK]))
                parts.append(cobj.flush(zstandard.COMPRESSOBJ_FLUSH_BLOCK))
            parts.append(cobj.flush())
            body = b"".join(parts)
        else:
            body = data
        self._last_compressed = len(body)
        comp = self._compression.encode()
        head = struct.pack("<QQQI", start, end, len(data), ucrc) + struct.pack("<I", len(comp)) + comp
        head += struct.pack("<Q", len(body))
        return struct.pack("<BQ", OP_CHUNK, len(head) + len(body)) + head + body


# ====================================================================================== reading


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str
    count: int
    channel_id: int


def decompress(compression: str, data: bytes, size: int, where: str) -> bytes:
    """Decompress one chunk's records, bounding the output by the size its header declares."""
    if size > MAX_CHUNK_UNCOMPRESSED:
        raise LogFileError(f"{where}: chunk declares {size} bytes uncompressed, above the 1 GiB bound")
    if compression == "":
        return data
    if compression == "zstd":
        try:
            dctx = getattr(_LOCAL, "zstd", None)
            if dctx is None:
                dctx = _LOCAL.zstd = zstandard.ZstdDecompressor()
            out = dctx.decompress(data, max_output_size=size)
        except zstandard.ZstdError as err:
            raise LogFileError(f"{where}: chunk does not decompress ({err})") from err
        return bytes(out)
    if compression == "lz4":
        import lz4.frame  # noqa: PLC0415 - optional, only for files of other writers

        try:
            return bytes(lz4.frame.decompress(data))
        except RuntimeError as err:
            raise LogFileError(f"{where}: chunk does not decompress ({err})") from err
    raise LogFileError(f"{where}: unsupported chunk compression {compression!r}")


def parse_chunk(buf: bytes | memoryview, offset: int, where: str) -> tuple[int, int, int, int, str, bytes]:
    """Parse the body of a Chunk record at ``offset`` (just past its opcode and length)."""
    try:
        start, end, usize, ucrc = struct.unpack_from("<QQQI", buf, offset)
        (clen,) = struct.unpack_from("<I", buf, offset + 28)
        if clen > 64:
            raise LogFileError(f"{where}: chunk compression name of {clen} bytes")
        comp = bytes(buf[offset + 32 : offset + 32 + clen]).decode("ascii", "replace")
        (rlen,) = struct.unpack_from("<Q", buf, offset + 32 + clen)
        rstart = offset + 40 + clen
        if rstart + rlen > len(buf):
            raise LogFileError(f"{where}: chunk records run past the end of the data")
        return start, end, usize, ucrc, comp, bytes(buf[rstart : rstart + rlen])
    except struct.error as err:
        raise LogFileError(f"{where}: chunk header is cut short") from err


def scan_records(data: bytes | memoryview, base: int = 0) -> Iterator[tuple[int, int, int]]:
    """Yield (opcode, offset of the body, body length) of every record in ``data``."""
    pos = 0
    n = len(data)
    while pos + 9 <= n:
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > n:
            raise LogFileError(f"record at byte {base + pos} (opcode 0x{op:02x}) runs past the end of the data")
        yield op, pos + 9, length
        pos += 9 + length
    if pos != n:
        raise LogFileError(f"{n - pos} stray bytes at byte {base + pos}")


# Parsed summaries of recently opened files, keyed by path, size, mtime and inode: reading a
# run topic by topic reopens it, and a long run's summary holds thousands of chunk indexes.
_SUMMARIES: dict[tuple[str, int, int, int, bool], Any] = {}


class LogReader:
    """Reads a contract MCAP file by topic, as numpy columns or polars frames."""

    def __init__(self, path: str | Path, *, validate_crcs: bool = True) -> None:
        self.path = Path(path)
        self.validate_crcs = validate_crcs
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise LogFileError(f"{self.path}: cannot open ({err.strerror})") from err
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise

    def _open(self) -> None:
        f = self._file
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise LogFileError(f"{self.path}: empty file, not an MCAP log")
        head = f.read(8)
        if head != MAGIC:
            raise LogFileError(f"{self.path}: not an MCAP file (bad magic bytes at offset 0)")
        f.seek(max(0, size - 8))
        if size < 16 + 29 or f.read(8) != MAGIC:
            raise LogFileError(
                f"{self.path}: truncated MCAP file (no closing magic); run 'workbench recover {self.path} OUT.mcap'"
            )
        f.seek(0)
        st = os.fstat(f.fileno())
        key = (str(self.path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino, self.validate_crcs)
        summary = _SUMMARIES.get(key)
        if summary is None:
            try:
                summary = make_reader(f, validate_crcs=self.validate_crcs).get_summary()
            except (McapError, struct.error, ValueError, KeyError) as err:
                raise LogFileError(
                    f"{self.path}: damaged summary section ({err}); run 'workbench doctor' then 'workbench recover'"
                ) from err
            if summary is None:
                raise LogFileError(
                    f"{self.path}: MCAP file without a summary section; run 'workbench recover' to index it"
                )
            if settled(st):
                _SUMMARIES[key] = summary
                while len(_SUMMARIES) > 16:
                    _SUMMARIES.pop(next(iter(_SUMMARIES)))
        self._summary = summary
        self._size = size

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- catalogue -------------------------------------------------------------------------
    def topics(self) -> dict[str, TopicInfo]:
        stats = self._summary.statistics
        counts = stats.channel_message_counts if stats else {}
        out: dict[str, TopicInfo] = {}
        for cid, ch in self._summary.channels.items():
            schema = self._summary.schemas.get(ch.schema_id)
            out[ch.topic] = TopicInfo(ch.topic, schema.name if schema else "", int(counts.get(cid, 0)), cid)
        return out

    def time_range(self) -> tuple[int, int]:
        stats = self._summary.statistics
        if stats is None:
            return (0, 0)
        return int(stats.message_start_time), int(stats.message_end_time)

    def metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        for idx in self._summary.metadata_indexes:
            rec = self._read_record(idx.offset, idx.length, OP_METADATA, "metadata")
            out.update({Metadata.read(_stream(rec)).name: Metadata.read(_stream(rec)).metadata})
        return out

    def attachments(self) -> dict[str, bytes]:
        out: dict[str, bytes] = {}
        for idx in self._summary.attachment_indexes:
            rec = self._read_record(idx.offset, idx.length, OP_ATTACHMENT, "attachment")
            att = Attachment.read(_stream(rec))
            out[att.name] = bytes(att.data)
        return out

    def _read_record(self, offset: int, length: int, opcode: int, what: str) -> bytes:
        if offset + length > self._size or length < 9:
            raise LogFileError(f"{self.path}: {what} index points past the end of the file (offset {offset})")
        self._file.seek(offset)
        data = self._file.read(length)
        if data[0] != opcode:
            raise LogFileError(f"{self.path}: {what} index at offset {offset} does not point at a {what} record")
        return data[9:]

    # -- messages --------------------------------------------------------------------------
    @contextlib.contextmanager
    def keep_chunks(self, max_bytes: int = 1 << 30) -> Iterator[None]:
        """Within the block, each chunk is decompressed once for every topic read (up to
        ``max_bytes`` of them kept): topics are interleaved in chunks, so reading several topics
        one by one would otherwise decompress every chunk once per topic."""
        self._kept: dict[int, bytes] | None = {}
        self._kept_room = max_bytes
        try:
            yield
        finally:
            self._kept = None

    def _chunk_records(self, ci: ChunkIndex) -> bytes:
        kept = getattr(self, "_kept", None)
        if kept is not None and ci.chunk_start_offset in kept:
            return kept[ci.chunk_start_offset]
        data = self._decompress_chunk(ci)
        if kept is not None and len(data) <= self._kept_room:
            kept[ci.chunk_start_offset] = data
            self._kept_room -= len(data)
        return data

    def _decompress_chunk(self, ci: ChunkIndex) -> bytes:
        where = f"{self.path}: chunk at offset {ci.chunk_start_offset}"
        if ci.chunk_start_offset + ci.chunk_length > self._size:
            raise LogFileError(f"{where} runs past the end of the file")
        raw = os.pread(self._file.fileno(), ci.chunk_length, ci.chunk_start_offset)  # thread-safe
        if len(raw) < 9 or raw[0] != OP_CHUNK:
            raise LogFileError(f"{where}: the chunk index does not point at a chunk")
        _, _, usize, ucrc, comp, body = parse_chunk(raw, 9, where)
        data = decompress(comp, body, usize, where)
        if self.validate_crcs and ucrc and zlib.crc32(data) != ucrc:
            raise LogFileError(f"{where}: CRC mismatch, the chunk is corrupt; run 'workbench recover'")
        return data

    def _offsets(self, ci: ChunkIndex, channel_id: int, records: bytes) -> np.ndarray:
        off = ci.message_index_offsets.get(channel_id)
        if off is not None:
            self._file.seek(off)
            head = self._file.read(15)
            if len(head) == 15 and head[0] == OP_MESSAGE_INDEX:
                _, _, cid, blen = struct.unpack("<BQHI", head)
                if cid == channel_id and blen % 16 == 0 and off + 15 + blen <= self._size:
                    pairs = np.frombuffer(self._file.read(blen), dtype="<u8").reshape(-1, 2)
                    return pairs[:, 1].astype(np.int64)
        # No usable message index: walk the chunk's records.
        found = [
            pos - 9
            for op, pos, length in scan_records(records)
            if op == OP_MESSAGE and length >= 22 and struct.unpack_from("<H", records, pos)[0] == channel_id
        ]
        return np.asarray(found, dtype=np.int64)

    def payloads(
        self, topic: str, start: int | None = None, end: int | None = None
    ) -> tuple[np.ndarray, list[tuple[np.ndarray, list[np.ndarray]]]]:
        """Sorted log times and payload groups [(positions in those times, blocks of rows (m, size))]."""
        info = self.topics().get(topic)
        if info is None:
            raise ContractError(f"{self.path}: no topic {topic!r} (topics: {', '.join(sorted(self.topics()))})")
        times: list[np.ndarray] = []
        groups: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
        n_total = 0
        selected = [
            ci
            for ci in sorted(self._summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
            if not (ci.message_index_offsets and info.channel_id not in ci.message_index_offsets)
            and not (start is not None and ci.message_end_time < start)
            and not (end is not None and ci.message_start_time >= end)
        ]
        # zstd and crc32 release the GIL: chunks are read and decompressed on a few threads.
        with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
            loaded = (
                list(pool.map(self._chunk_records, selected))
                if len(selected) > 8
                else [self._chunk_records(c) for c in selected]
            )
        for ci, records in zip(selected, loaded, strict=True):
            offs = self._offsets(ci, info.channel_id, records)
            if offs.size == 0:
                continue
            where = f"{self.path}: chunk at offset {ci.chunk_start_offset}"
            for size, sel, lt, rows in _gather(records, offs, info.channel_id, where):
                keep = np.ones(lt.size, dtype=bool)
                if start is not None:
                    keep &= lt >= start
                if end is not None:
                    keep &= lt < end
                if not keep.all():
                    sel, lt, rows = sel[keep], lt[keep], rows[keep]
                groups.setdefault(size, []).append((n_total, sel, rows))
                times.append(lt)
                n_total += lt.size
        all_t = np.concatenate(times) if times else np.zeros(0, dtype=np.int64)
        order = np.argsort(all_t, kind="stable")
        sorted_already = bool((order == np.arange(order.size)).all())
        rank = order if sorted_already else np.empty_like(order)
        if not sorted_already:
            rank[order] = np.arange(order.size)
        merged = []
        for parts in groups.values():
            idx = np.concatenate([base + np.arange(rows.shape[0]) for base, _, rows in parts])
            merged.append((rank[idx], [p[2] for p in parts]))
        return all_t[order], merged

    def read_columns(self, topic: str, start: int | None = None, end: int | None = None) -> dict[str, np.ndarray]:
        """Every message of ``topic`` in [start, end) as columns; ``log_time`` first (int64 ns)."""
        lt, groups = self.payloads(topic, start, end)
        msgtype = self.topics()[topic].msgtype
        out: dict[str, np.ndarray] = {"log_time": lt}
        if not groups:
            return out
        try:
            decoded = [(idx, cdr.decode_blocks(msgtype, blocks)) for idx, blocks in groups]
        except cdr.CdrError as err:
            raise LogFileError(f"{self.path}: topic {topic}: {err}") from err
        keys = list(decoded[0][1])
        same = all(list(d) == keys for _, d in decoded) and all(
            d[k].shape[1:] == decoded[0][1][k].shape[1:] and d[k].dtype == decoded[0][1][k].dtype
            for _, d in decoded
            for k in keys
        )
        if len(decoded) == 1 and decoded[0][0].size == lt.size and (decoded[0][0] == np.arange(lt.size)).all():
            out.update(decoded[0][1])
            return out
        if len(decoded) == 1 or same:
            for k in keys:
                col = np.empty((lt.size, *decoded[0][1][k].shape[1:]), dtype=decoded[0][1][k].dtype)
                for idx, d in decoded:
                    col[idx] = d[k]
                out[k] = col
            return out
        # Layouts differ between messages: decode every payload on its own, in order.
        payloads: list[bytes] = [b""] * lt.size
        for idx, blocks in groups:
            rows = [r for b in blocks for r in b]
            for i, r in zip(idx.tolist(), rows, strict=True):
                payloads[i] = r.tobytes()
        out.update(cdr.decode_many(msgtype, payloads))
        return out

    def read_frame(self, topic: str, start: int | None = None, end: int | None = None) -> Any:
        """``read_columns`` as a polars DataFrame (fixed arrays become Array columns)."""
        import polars as pl  # noqa: PLC0415 - polars is only needed for frames

        cols = self.read_columns(topic, start, end)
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


def _gather(
    records: bytes, offs: np.ndarray, channel_id: int, where: str
) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Cut the messages at ``offs`` out of a chunk's records: (size, positions, log times, rows).

    Where consecutive messages of the channel sit back to back (a high-rate topic), whole runs are
    reshaped without copying per message; otherwise each record is sliced on its own.
    """
    arr = np.frombuffer(records, dtype=np.uint8)
    if offs.min() < 0 or offs.max() + MESSAGE_PREFIX > arr.size:
        raise LogFileError(f"{where}: message index points past the chunk's data")
    (first_len,) = struct.unpack_from("<Q", records, int(offs[0]) + 1)
    rec_len = 9 + int(first_len)
    n = offs.size
    if first_len >= 22 and offs[-1] + rec_len <= arr.size:
        brk = np.nonzero(np.diff(offs) != rec_len)[0] + 1
        if brk.size < max(4, n // 16):
            bounds = [0, *brk.tolist(), n]
            blocks = [
                arr[int(offs[a]) : int(offs[a]) + (b - a) * rec_len].reshape(b - a, rec_len)
                for a, b in itertools.pairwise(bounds)
            ]
            full = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
        else:
            mv = memoryview(records)
            full = np.frombuffer(b"".join([mv[o : o + rec_len] for o in offs.tolist()]), dtype=np.uint8)
            full = full.reshape(n, rec_len)
        ops = full[:, 0]
        lens = full[:, 1:9].view("<u8")[:, 0]
        chans = full[:, 9:11].view("<u2")[:, 0]
        if (ops == OP_MESSAGE).all() and (lens == first_len).all() and (chans == channel_id).all():
            lt = full[:, 15:23].view("<u8")[:, 0].astype(np.int64)
            yield rec_len - MESSAGE_PREFIX, np.arange(n), lt, full[:, MESSAGE_PREFIX:]
            return
    # Messages of several sizes: one record at a time, grouped by payload size.
    by_size: dict[int, list[tuple[int, int, int]]] = {}
    for i, o in enumerate(offs.tolist()):
        op, length, ch = struct.unpack_from("<BQH", records, o)
        if op != OP_MESSAGE or ch != channel_id or length < 22 or o + 9 + length > arr.size:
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


def _stream(body: bytes) -> Any:
    from mcap.data_stream import ReadDataStream  # noqa: PLC0415

    return ReadDataStream(io.BytesIO(body))
