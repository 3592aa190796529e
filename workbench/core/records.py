"""MCAP records as data: opcodes, framing, one parser and one encoder per record, chunk bodies,
and bounded decompression. The one record layer under the writer, the reader, doctor and recover.

Parsers take a record's body (the bytes after its opcode and length), check every length they
read against what is there, ignore trailing bytes (the spec lets later versions add fields), and
raise ``RecordError`` naming what is wrong. Decompression never produces more than a chunk's
declared size, and a declared size is refused above ``Limits``. Times are int64 nanoseconds.
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import lz4.frame
import numpy as np
import zstandard
from isal.isal_zlib import crc32  # zlib's CRC-32, about 3x faster (issue 35: bench/bench_logfile.py)

from workbench.core.errors import LogFileError

MAGIC = b"\x89MCAP0\r\n"
FOOTER_SIZE = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
MESSAGE_PREFIX = 31  # opcode 1 + length 8 + channel 2 + sequence 4 + log_time 8 + publish_time 8
COMPRESSIONS = ("", "zstd", "lz4")


class Op(IntEnum):
    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


# The smallest body each record can have (its fixed fields and empty strings / maps).
MIN_BODY = {
    Op.HEADER: 8,
    Op.FOOTER: 20,
    Op.SCHEMA: 2 + 4 + 4 + 4,
    Op.CHANNEL: 2 + 2 + 4 + 4 + 4,
    Op.MESSAGE: 22,
    Op.CHUNK: 8 + 8 + 8 + 4 + 4 + 8,
    Op.MESSAGE_INDEX: 2 + 4,
    Op.CHUNK_INDEX: 8 * 4 + 4 + 8 + 4 + 8 + 8,
    Op.ATTACHMENT: 8 + 8 + 4 + 4 + 8 + 4,
    Op.ATTACHMENT_INDEX: 8 * 5 + 4 + 4,
    Op.STATISTICS: 8 + 2 + 4 * 4 + 8 + 8 + 4,
    Op.METADATA: 4 + 4,
    Op.METADATA_INDEX: 8 + 8 + 4,
    Op.SUMMARY_OFFSET: 1 + 8 + 8,
    Op.DATA_END: 4,
}


class RecordError(LogFileError):
    """A record is malformed, or a chunk cannot be decompressed within its bounds."""


@dataclass(frozen=True)
class Limits:
    """Bounds on what a file may make the reader allocate.

    A chunk's declared uncompressed size must be at most ``max_chunk_bytes`` and at most
    ``max_ratio`` times its compressed size (or ``floor_bytes``, whichever is larger): zstd and
    lz4 reach ratios of a few hundred on real logs, a decompression bomb declares far more. And
    at most ``max_memory_bytes``, the memory budget: a bomb inside the other bounds (1 GiB at
    1024x) is refused before any allocation, and a reader that keeps chunks keeps at most that.
    """

    max_chunk_bytes: int = 1 << 30
    max_ratio: int = 1024
    floor_bytes: int = 16 << 20
    max_memory_bytes: int = 256 << 20  # what one reader may hold of decompressed chunks at once

    @classmethod
    def of(cls, max_chunk_mib: int, max_ratio: int, floor_mib: int, max_memory_mib: int) -> Limits:
        """The bounds of a configuration's ``[logfile]`` section (sizes in MiB)."""
        return cls(max_chunk_mib << 20, max_ratio, floor_mib << 20, max_memory_mib << 20)

    def check(self, declared: int, compressed: int, compression: str, where: str) -> None:
        if declared > self.max_chunk_bytes:
            raise RecordError(
                f"{where}: chunk declares {declared} bytes uncompressed, above the bound of "
                f"{self.max_chunk_bytes} bytes ([logfile] max_chunk_mib raises it)"
            )
        if compression and declared > max(self.floor_bytes, compressed * self.max_ratio):
            raise RecordError(
                f"{where}: chunk declares {declared} bytes from {compressed} compressed "
                f"({declared / max(1, compressed):.0f}x), above the {self.max_ratio}x bound: a decompression bomb "
                "or a corrupt header ([logfile] max_ratio raises it)"
            )
        if declared > self.max_memory_bytes:
            raise RecordError(
                f"{where}: chunk declares {declared} bytes uncompressed, above the memory budget of "
                f"{self.max_memory_bytes >> 20} MiB: not decompressed ([logfile] max_memory_mib raises it; writers "
                "use chunks of a few MiB)"
            )


DEFAULT_LIMITS = Limits()


@contextmanager
def limits_in_force(limits: Limits) -> Iterator[None]:
    """Within the block, ``limits`` are the default of every reader of this process (its
    threads too), and the previous ones after it: the CLI applies the configuration's
    ``[logfile]`` section to one command this way. A reader given ``limits`` keeps its own."""
    global DEFAULT_LIMITS  # noqa: PLW0603 - threads read it too, which a context variable would not reach
    before, DEFAULT_LIMITS = DEFAULT_LIMITS, limits
    try:
        yield
    finally:
        DEFAULT_LIMITS = before


def default_limits() -> Limits:
    return DEFAULT_LIMITS


# ============================================================================== parsing


class _Cursor:
    """Reads little-endian fields from a record body, checking every length against its end."""

    __slots__ = ("buf", "end", "pos", "what")

    def __init__(self, buf: Any, what: str, start: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.pos = start
        self.end = len(buf) if end is None else end
        self.what = what

    def _need(self, n: int) -> None:
        if n < 0 or self.pos + n > self.end:
            raise RecordError(f"{self.what} record is cut short (needs {n} bytes at byte {self.pos} of its body)")

    def u8(self) -> int:
        self._need(1)
        v = self.buf[self.pos]
        self.pos += 1
        return int(v)

    def u16(self) -> int:
        self._need(2)
        (v,) = struct.unpack_from("<H", self.buf, self.pos)
        self.pos += 2
        return int(v)

    def u32(self) -> int:
        self._need(4)
        (v,) = struct.unpack_from("<I", self.buf, self.pos)
        self.pos += 4
        return int(v)

    def u64(self) -> int:
        self._need(8)
        (v,) = struct.unpack_from("<Q", self.buf, self.pos)
        self.pos += 8
        return int(v)

    def raw(self, n: int) -> bytes:
        self._need(n)
        out = bytes(self.buf[self.pos : self.pos + n])
        self.pos += n
        return out

    def string(self) -> str:
        data = self.raw(self.u32())
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as err:
            raise RecordError(f"{self.what} record holds a string that is not UTF-8") from err

    def bytes32(self) -> bytes:
        return self.raw(self.u32())

    def bytes64(self) -> bytes:
        return self.raw(self.u64())

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        self._need(n)
        stop = self.pos + n
        out: dict[str, str] = {}
        while self.pos < stop:
            k = self.string()
            out[k] = self.string()
        if self.pos != stop:
            raise RecordError(f"{self.what} record: a map runs past its declared length")
        return out

    def u16_u64_map(self) -> dict[int, int]:
        n = self.u32()
        self._need(n)
        if n % 10:
            raise RecordError(f"{self.what} record: a map of {n} bytes is not a whole number of entries")
        pairs = np.frombuffer(bytes(self.buf[self.pos : self.pos + n]), dtype=np.dtype([("k", "<u2"), ("v", "<u8")]))
        self.pos += n
        return {int(k): int(v) for k, v in zip(pairs["k"].tolist(), pairs["v"].tolist(), strict=True)}


def _pack_str(s: str) -> bytes:
    data = s.encode("utf-8")
    return struct.pack("<I", len(data)) + data


def _pack_str_map(m: dict[str, str]) -> bytes:
    body = b"".join(_pack_str(k) + _pack_str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def frame(op: int, body: bytes) -> bytes:
    """One record: opcode, body length, body."""
    return struct.pack("<BQ", op, len(body)) + body


# ============================================================================== records


@dataclass(frozen=True)
class Header:
    profile: str = ""
    library: str = ""

    @staticmethod
    def parse(body: Any) -> Header:
        c = _Cursor(body, "header")
        return Header(c.string(), c.string())

    def encode(self) -> bytes:
        return frame(Op.HEADER, _pack_str(self.profile) + _pack_str(self.library))


@dataclass(frozen=True)
class Footer:
    summary_start: int
    summary_offset_start: int
    summary_crc: int

    @staticmethod
    def parse(body: Any) -> Footer:
        c = _Cursor(body, "footer")
        return Footer(c.u64(), c.u64(), c.u32())

    def encode(self) -> bytes:
        return frame(Op.FOOTER, struct.pack("<QQI", self.summary_start, self.summary_offset_start, self.summary_crc))


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes

    @staticmethod
    def parse(body: Any) -> Schema:
        c = _Cursor(body, "schema")
        return Schema(c.u16(), c.string(), c.string(), c.bytes32())

    def encode(self) -> bytes:
        body = struct.pack("<H", self.id) + _pack_str(self.name) + _pack_str(self.encoding)
        return frame(Op.SCHEMA, body + struct.pack("<I", len(self.data)) + self.data)


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str] = field(default_factory=dict)

    @staticmethod
    def parse(body: Any) -> Channel:
        c = _Cursor(body, "channel")
        return Channel(c.u16(), c.u16(), c.string(), c.string(), c.str_map())

    def encode(self) -> bytes:
        body = struct.pack("<HH", self.id, self.schema_id) + _pack_str(self.topic) + _pack_str(self.message_encoding)
        return frame(Op.CHANNEL, body + _pack_str_map(self.metadata))


@dataclass(frozen=True)
class MessageHeader:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int

    @staticmethod
    def parse(body: Any, offset: int = 0) -> MessageHeader:
        if len(body) - offset < 22:
            raise RecordError("message record is shorter than its 22-byte header")
        ch, seq, lt, pt = struct.unpack_from("<HIQQ", body, offset)
        return MessageHeader(ch, seq, lt, pt)


def encode_message(channel_id: int, sequence: int, log_time: int, publish_time: int, data: bytes) -> bytes:
    return struct.pack("<BQHIQQ", Op.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time) + data


@dataclass(frozen=True)
class ChunkHeader:
    """A Chunk record's fields; ``records_start`` is the offset of its (compressed) records in the
    buffer it was parsed from, ``records_length`` their length."""

    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    records_start: int
    records_length: int

    @staticmethod
    def parse(buf: Any, body_start: int, body_length: int, where: str, lenient: bool = False) -> ChunkHeader:
        """The header; ``lenient``: a records-length field that does not fit the record is replaced
        by the bytes the record holds (a caller then verifies them by their CRC)."""
        c = _Cursor(buf, f"{where}: chunk", body_start, body_start + body_length)
        start, end, usize, ucrc = c.u64(), c.u64(), c.u64(), c.u32()
        n = c.u32()
        if n > 16:
            raise RecordError(f"{where}: chunk compression name of {n} bytes")
        c._need(n)
        comp = bytes(buf[c.pos : c.pos + n]).decode("ascii", "replace")
        c.pos += n
        rlen = c.u64()
        rest = body_start + body_length - c.pos
        if lenient and rlen != rest:
            rlen = rest
        c._need(rlen)
        return ChunkHeader(start, end, usize, ucrc, comp, c.pos, rlen)


def encode_chunk(start: int, end: int, records: bytes, compression: str, body: bytes) -> bytes:
    """A Chunk record holding ``body`` (``records`` compressed with ``compression``)."""
    comp = compression.encode()
    head = struct.pack("<QQQI", start, end, len(records), crc32(records)) + struct.pack("<I", len(comp)) + comp
    return frame(Op.CHUNK, head + struct.pack("<Q", len(body)) + body)


@dataclass(frozen=True)
class MessageIndex:
    channel_id: int
    entries: np.ndarray  # (n, 2) uint64: log_time, offset of the message in the chunk's records

    @staticmethod
    def parse(body: Any) -> MessageIndex:
        c = _Cursor(body, "message index")
        cid = c.u16()
        n = c.u32()
        c._need(n)
        if n % 16:
            raise RecordError(f"message index of {n} bytes is not a whole number of entries")
        pairs = np.frombuffer(bytes(body[c.pos : c.pos + n]), dtype="<u8").reshape(-1, 2)
        return MessageIndex(cid, pairs)

    def encode(self) -> bytes:
        data = np.ascontiguousarray(self.entries, dtype="<u8").tobytes()
        return frame(Op.MESSAGE_INDEX, struct.pack("<HI", self.channel_id, len(data)) + data)


@dataclass(frozen=True)
class ChunkIndex:
    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int

    @staticmethod
    def parse(body: Any) -> ChunkIndex:
        c = _Cursor(body, "chunk index")
        a, b, off, length = c.u64(), c.u64(), c.u64(), c.u64()
        offsets = c.u16_u64_map()
        return ChunkIndex(a, b, off, length, offsets, c.u64(), c.string(), c.u64(), c.u64())

    def encode(self) -> bytes:
        body = struct.pack(
            "<QQQQ", self.message_start_time, self.message_end_time, self.chunk_start_offset, self.chunk_length
        )
        pairs = b"".join(struct.pack("<HQ", k, v) for k, v in self.message_index_offsets.items())
        body += struct.pack("<I", len(pairs)) + pairs + struct.pack("<Q", self.message_index_length)
        body += _pack_str(self.compression) + struct.pack("<QQ", self.compressed_size, self.uncompressed_size)
        return frame(Op.CHUNK_INDEX, body)


@dataclass(frozen=True)
class Attachment:
    log_time: int
    create_time: int
    name: str
    media_type: str
    data: bytes
    crc: int

    @staticmethod
    def parse(body: Any) -> Attachment:
        c = _Cursor(body, "attachment")
        lt, ct = c.u64(), c.u64()
        name, media = c.string(), c.string()
        data = c.bytes64()
        return Attachment(lt, ct, name, media, data, c.u32())

    def crc_ok(self) -> bool:
        return not self.crc or crc32(self._signed()) == self.crc

    def _signed(self) -> bytes:
        return (
            struct.pack("<QQ", self.log_time, self.create_time)
            + _pack_str(self.name)
            + _pack_str(self.media_type)
            + struct.pack("<Q", len(self.data))
            + self.data
        )

    def encode(self) -> bytes:
        signed = self._signed()
        return frame(Op.ATTACHMENT, signed + struct.pack("<I", crc32(signed)))


@dataclass(frozen=True)
class AttachmentIndex:
    offset: int
    length: int
    log_time: int
    create_time: int
    data_size: int
    name: str
    media_type: str

    @staticmethod
    def parse(body: Any) -> AttachmentIndex:
        c = _Cursor(body, "attachment index")
        return AttachmentIndex(c.u64(), c.u64(), c.u64(), c.u64(), c.u64(), c.string(), c.string())

    def encode(self) -> bytes:
        body = struct.pack("<QQQQQ", self.offset, self.length, self.log_time, self.create_time, self.data_size)
        return frame(Op.ATTACHMENT_INDEX, body + _pack_str(self.name) + _pack_str(self.media_type))


@dataclass(frozen=True)
class Statistics:
    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: dict[int, int]

    @staticmethod
    def parse(body: Any) -> Statistics:
        c = _Cursor(body, "statistics")
        return Statistics(c.u64(), c.u16(), c.u32(), c.u32(), c.u32(), c.u32(), c.u64(), c.u64(), c.u16_u64_map())

    def encode(self) -> bytes:
        body = struct.pack(
            "<QHIIIIQQ",
            self.message_count,
            self.schema_count,
            self.channel_count,
            self.attachment_count,
            self.metadata_count,
            self.chunk_count,
            self.message_start_time,
            self.message_end_time,
        )
        pairs = b"".join(struct.pack("<HQ", k, v) for k, v in self.channel_message_counts.items())
        return frame(Op.STATISTICS, body + struct.pack("<I", len(pairs)) + pairs)


@dataclass(frozen=True)
class Metadata:
    name: str
    metadata: dict[str, str]

    @staticmethod
    def parse(body: Any) -> Metadata:
        c = _Cursor(body, "metadata")
        return Metadata(c.string(), c.str_map())

    def encode(self) -> bytes:
        return frame(Op.METADATA, _pack_str(self.name) + _pack_str_map(self.metadata))


@dataclass(frozen=True)
class MetadataIndex:
    offset: int
    length: int
    name: str

    @staticmethod
    def parse(body: Any) -> MetadataIndex:
        c = _Cursor(body, "metadata index")
        return MetadataIndex(c.u64(), c.u64(), c.string())

    def encode(self) -> bytes:
        return frame(Op.METADATA_INDEX, struct.pack("<QQ", self.offset, self.length) + _pack_str(self.name))


@dataclass(frozen=True)
class SummaryOffset:
    group_opcode: int
    group_start: int
    group_length: int

    @staticmethod
    def parse(body: Any) -> SummaryOffset:
        c = _Cursor(body, "summary offset")
        return SummaryOffset(c.u8(), c.u64(), c.u64())

    def encode(self) -> bytes:
        return frame(Op.SUMMARY_OFFSET, struct.pack("<BQQ", self.group_opcode, self.group_start, self.group_length))


@dataclass(frozen=True)
class DataEnd:
    data_section_crc: int

    @staticmethod
    def parse(body: Any) -> DataEnd:
        return DataEnd(_Cursor(body, "data end").u32())

    def encode(self) -> bytes:
        return frame(Op.DATA_END, struct.pack("<I", self.data_section_crc))


PARSERS: dict[int, Any] = {
    Op.HEADER: Header.parse,
    Op.FOOTER: Footer.parse,
    Op.SCHEMA: Schema.parse,
    Op.CHANNEL: Channel.parse,
    Op.MESSAGE: MessageHeader.parse,
    Op.MESSAGE_INDEX: MessageIndex.parse,
    Op.CHUNK_INDEX: ChunkIndex.parse,
    Op.ATTACHMENT: Attachment.parse,
    Op.ATTACHMENT_INDEX: AttachmentIndex.parse,
    Op.STATISTICS: Statistics.parse,
    Op.METADATA: Metadata.parse,
    Op.METADATA_INDEX: MetadataIndex.parse,
    Op.SUMMARY_OFFSET: SummaryOffset.parse,
    Op.DATA_END: DataEnd.parse,
}


def parse(op: int, body: Any) -> Any:
    """The record of opcode ``op`` from its body (chunks are parsed by ``ChunkHeader.parse``)."""
    try:
        return PARSERS[op](body)
    except KeyError as err:
        raise RecordError(f"no parser for opcode 0x{op:02x}") from err
    except (struct.error, ValueError) as err:
        raise RecordError(f"record of opcode 0x{op:02x} is malformed ({err})") from err


# ============================================================================== framing


@dataclass
class Walk:
    """Top-level records found between two offsets: (opcode, record offset, body length) each,
    and where and why the walk stopped early (``error`` None when it reached the end)."""

    records: list[tuple[int, int, int]]
    error: str | None = None
    stop: int = 0


def walk(buf: Any, start: int, end: int, *, until_data_end: bool = True) -> Walk:
    """The records in buf[start:end], stopping at the first that does not fit (or at DataEnd)."""
    out: list[tuple[int, int, int]] = []
    pos = start
    unpack = struct.unpack_from
    while pos < end:
        if pos + 9 > end:
            return Walk(out, f"record header cut short at byte {pos}", pos)
        op, length = unpack("<BQ", buf, pos)
        if pos + 9 + length > end:
            return Walk(out, f"record at byte {pos} (opcode 0x{op:02x}, {length} bytes) runs past byte {end}", pos)
        out.append((op, pos, length))
        pos += 9 + length
        if until_data_end and op == Op.DATA_END:
            break
    return Walk(out, None, pos)


def iter_inner(records: Any, where: str) -> Iterator[tuple[int, int, int]]:
    """(opcode, body offset, body length) of every record inside a decompressed chunk."""
    pos, n = 0, len(records)
    unpack = struct.unpack_from
    while pos + 9 <= n:
        op, length = unpack("<BQ", records, pos)
        if pos + 9 + length > n:
            raise RecordError(f"{where}: record at byte {pos} of the chunk runs past its end")
        yield op, pos + 9, length
        pos += 9 + length
    if pos != n:
        raise RecordError(f"{where}: {n - pos} stray bytes at the end of the chunk")


def distinct(values: np.ndarray) -> list[int]:
    """The distinct values of a small integer array, sorted: one look where all are the same (a
    chunk of one channel; ``np.unique`` costs about 0.15 ms a call)."""
    if not values.size:
        return []
    if bool((values == values[0]).all()):
        return [int(values[0])]
    if values.dtype.kind == "u" and values.dtype.itemsize <= 2:  # channel ids: counted, not sorted
        return np.flatnonzero(np.bincount(values)).tolist()
    return [int(v) for v in np.unique(values)]


@dataclass
class ChunkMessages:
    """The messages of one decompressed chunk, as arrays in record order."""

    channel: np.ndarray  # uint16
    sequence: np.ndarray  # uint32
    log_time: np.ndarray  # int64 ns
    publish_time: np.ndarray  # int64 ns
    offset: np.ndarray  # int64, offset of the record in the chunk's records
    length: np.ndarray  # int64, payload length
    schemas: list[Schema]
    channels: list[Channel]
    error: str | None = None


def scan_chunk(records: Any, where: str, *, complete: bool = True) -> ChunkMessages:
    """Every message (and schema / channel) record of a chunk's records. With ``complete`` False
    (a torn chunk) a cut last record ends the scan without an error."""
    offs: list[int] = []
    runs: list[np.ndarray] = []  # offsets of runs of equal-size messages, found with numpy
    schemas: list[Schema] = []
    channels: list[Channel] = []
    error = None
    pos, n = 0, len(records)
    arr = np.frombuffer(records, dtype=np.uint8)
    chain = message_chain(arr) if complete else None
    if chain is not None:  # message records only, back to back: framed with numpy
        return _chunk_messages(arr, chain, [], [], None)
    unpack = struct.unpack_from
    # Runs of equal-size records are found with numpy, the first probe over the whole chunk (one
    # topic's chunk is one run); where topics interleave, runs are short and the check costs more
    # than it saves, so after a short run the next records are framed one by one.
    probe, plain = 4096, 0
    while pos + 9 <= n:  # framing only: the fields of messages are gathered with numpy below
        op, length = unpack("<BQ", records, pos)
        if pos + 9 + length > n:
            if complete:
                error = f"{where}: record at byte {pos} of the chunk runs past its end"
            break
        if op == Op.MESSAGE:
            if length < 22:
                error = f"{where}: message record at byte {pos} of the chunk is too short"
                break
            stride = 9 + length
            nxt = pos + stride
            if plain:
                plain -= 1
            elif nxt + 9 <= n and records[nxt] == op and unpack("<Q", records, nxt + 1)[0] == length:
                k_max = min(probe, (n - pos) // stride)
                idx = pos + np.arange(k_max, dtype=np.int64) * stride
                heads = arr[idx[:, None] + np.arange(9)]
                same = (heads[:, 0] == op) & (np.ascontiguousarray(heads[:, 1:]).view("<u8")[:, 0] == length)
                k = int(np.argmin(same)) if not same.all() else k_max
                probe = min(4096, probe * 4) if k == k_max else 16
                if k < 16:
                    plain = 64
                runs.append(idx[:k])
                pos += k * stride
                continue
            offs.append(pos)
        elif op in (Op.SCHEMA, Op.CHANNEL):
            try:
                rec = parse(op, records[pos + 9 : pos + 9 + length])
            except RecordError as err:
                error = f"{where}: {err}"
                break
            (schemas if op == Op.SCHEMA else channels).append(rec)
        pos += 9 + length
    else:
        if pos != n and complete:
            error = f"{where}: {n - pos} stray bytes at the end of the chunk"
    o = np.sort(np.concatenate([np.array(offs, dtype=np.int64), *runs])) if runs else np.array(offs, dtype=np.int64)
    return _chunk_messages(arr, o, schemas, channels, error)


def message_chain(arr: np.ndarray) -> np.ndarray | None:
    """The offsets of a chunk's records where they are message records only, back to back from
    byte 0 to the chunk's end (a recorder's chunk of interleaved topics), else None (the caller
    frames record by record, and says what is wrong where).

    What a walk from byte 0 would find, without a Python step per record: every byte that could
    start a message record (the opcode, a length of 22 or more that fits) points at where the
    next record would start; the chain from byte 0 is followed by pointer doubling (each round
    doubles the steps known from every candidate), about log2(records) numpy passes. A chain that
    meets anything but a candidate, or ends anywhere but the chunk's end, is not taken.
    """
    n = arr.size
    if n < 31 or arr[0] != Op.MESSAGE:
        return None
    cand = np.flatnonzero(arr[: n - 8] == int(Op.MESSAGE))  # an IntEnum would compare 6x slower
    lens = unaligned(arr, "<u8")[cand + 1]
    fits = (lens >= 22) & (lens <= (n - 9 - cand).astype(np.uint64))
    cand, nxt = cand[fits], cand[fits] + 9 + lens[fits].astype(np.int64)
    if not cand.size or cand[0] != 0:
        return None
    end, bad = cand.size, cand.size + 1  # absorbing: the chunk's end reached, the chain broken
    j = np.minimum(np.searchsorted(cand, nxt), cand.size - 1)
    step = np.concatenate([np.where(cand[j] == nxt, j, np.where(nxt == n, end, bad)), [end, bad]])
    path = np.zeros(1, dtype=np.int64)  # path[i]: the candidate reached after i records
    while path[-1] < end:  # path holds 2^k steps, step maps 2^k steps at once
        path = np.concatenate([path, step[path]])
        step = step[step]
    stop = int(np.argmax(path >= end))
    return cand[path[:stop]] if path[stop] == end else None


def unaligned(arr: np.ndarray, dtype: str) -> np.ndarray:
    """``arr`` (contiguous uint8) read as ``dtype`` at every byte: element i is the value whose
    bytes start at byte i (a strided view, no copy), so a field of many records is one gather."""
    size = np.dtype(dtype).itemsize
    return np.ndarray((max(0, arr.size - size + 1),), dtype=dtype, buffer=arr, offset=0, strides=(1,))


def _chunk_messages(
    arr: np.ndarray, o: np.ndarray, schemas: list[Schema], channels: list[Channel], error: str | None
) -> ChunkMessages:
    u2, u4, u8 = unaligned(arr, "<u2"), unaligned(arr, "<u4"), unaligned(arr, "<u8")
    return ChunkMessages(
        u2[o + 9].astype(np.uint16),
        u4[o + 11].astype(np.uint32),
        u8[o + 15].astype(np.int64),
        u8[o + 23].astype(np.int64),
        o,
        u8[o + 1].astype(np.int64) - 22,
        schemas,
        channels,
        error,
    )


# ============================================================================== decompression

_LOCAL = threading.local()  # one zstd decompressor per thread (they are not thread-safe)


def _zstd() -> zstandard.ZstdDecompressor:
    dctx = getattr(_LOCAL, "zstd", None)
    if dctx is None:
        dctx = _LOCAL.zstd = zstandard.ZstdDecompressor()
    return dctx


def decompress(
    compression: str, data: Any, declared: int, where: str, limits: Limits | None = None, *, partial: bool = False
) -> bytes:
    """A chunk's records, never more than ``declared`` bytes. The declared size is checked against
    ``limits`` first. With ``partial`` (a torn chunk) a cut stream yields what it holds instead of
    an error, and a short result is not an error."""
    (limits or DEFAULT_LIMITS).check(declared, len(data), compression, where)
    if compression == "":
        if len(data) != declared and not partial:
            raise RecordError(f"{where}: uncompressed chunk holds {len(data)} bytes, its header says {declared}")
        return bytes(data[:declared])
    if compression == "zstd":
        out = _zstd_bounded(bytes(data), declared, where, partial)
    elif compression == "lz4":
        out = _lz4_bounded(bytes(data), declared, where, partial)
    else:
        raise RecordError(f"{where}: unsupported chunk compression {compression!r} (zstd, lz4 or none)")
    if len(out) > declared:
        raise RecordError(f"{where}: chunk decompresses to more than the {declared} bytes its header declares")
    if len(out) < declared and not partial:
        raise RecordError(f"{where}: chunk decompresses to {len(out)} bytes, its header declares {declared}")
    return out


def _zstd_bounded(data: bytes, declared: int, where: str, partial: bool) -> bytes:
    try:
        if not partial and zstandard.frame_content_size(data) == declared:
            return _zstd().decompress(data)  # the frame's own size equals the bound: one allocation
    except zstandard.ZstdError:
        pass
    reader = _zstd().stream_reader(data, read_across_frames=True)
    out = bytearray()
    try:
        while len(out) <= declared:
            block = reader.read(min(1 << 20, declared + 1 - len(out)))
            if not block:
                break
            out += block
    except zstandard.ZstdError as err:
        if not partial:
            raise RecordError(f"{where}: chunk does not decompress ({err})") from err
    return bytes(out)


def _lz4_bounded(data: bytes, declared: int, where: str, partial: bool) -> bytes:
    dec = lz4.frame.LZ4FrameDecompressor()
    try:
        out = dec.decompress(data, max_length=declared + 1)
    except RuntimeError as err:
        if partial:
            return b""
        raise RecordError(f"{where}: chunk does not decompress ({err})") from err
    if not partial and not dec.eof and len(out) <= declared:
        raise RecordError(f"{where}: lz4 chunk data ends before its frame does")
    return bytes(out)


def compress(compression: str, data: Any, level: int, block: int | None) -> bytes:
    """Compress a chunk's records. zstd is flushed every ``block`` bytes (None: in one call) so
    that a chunk torn by a crash or a cut still yields its first blocks."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        if block is None:
            return zstandard.ZstdCompressor(level=level).compress(data)
        cobj = zstandard.ZstdCompressor(level=level).compressobj(size=len(data))
        parts = []
        for i in range(0, len(data), block):
            parts.append(cobj.compress(data[i : i + block]))
            parts.append(cobj.flush(zstandard.COMPRESSOBJ_FLUSH_BLOCK))
        parts.append(cobj.flush())
        return b"".join(parts)
    if compression == "lz4":
        return bytes(lz4.frame.compress(data, store_size=True))
    raise LogFileError(f"unsupported compression {compression!r} (use zstd, lz4 or '')")


def chunk_data(buf: Any, head: ChunkHeader, where: str, limits: Limits) -> bytes:
    """The decompressed records of the chunk ``head`` heads (within ``limits``; not CRC-checked)."""
    return decompress(
        head.compression,
        buf[head.records_start : head.records_start + head.records_length],
        head.uncompressed_size,
        where,
        limits,
    )


def chunk_records(buf: Any, offset: int, length: int, where: str, limits: Limits, validate_crc: bool = True) -> bytes:
    """The decompressed records of the Chunk record at ``offset`` (body ``length``), CRC-checked."""
    head = ChunkHeader.parse(buf, offset + 9, length, where)
    data = chunk_data(buf, head, where, limits)
    if validate_crc and head.uncompressed_crc and crc32(data) != head.uncompressed_crc:
        raise RecordError(f"{where}: CRC mismatch, the chunk is corrupt")
    return data


# ============================================================================== the summary


@dataclass
class Summary:
    """What a file's summary section (or a scan standing in for it) says about the file."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    summary_offsets: list[SummaryOffset] = field(default_factory=list)


def read_footer(buf: Any) -> Footer | None:
    """The footer of a file that ends with one and the closing magic, else None."""
    n = len(buf)
    if n < len(MAGIC) * 2 + FOOTER_SIZE or bytes(buf[n - 8 :]) != MAGIC:
        return None
    op, length = struct.unpack_from("<BQ", buf, n - 8 - FOOTER_SIZE)
    if op != Op.FOOTER or length != 20:
        return None
    return Footer.parse(buf[n - 8 - 20 : n - 8])


def summary_crc_ok(buf: Any, footer: Footer) -> bool | None:
    """True / False when the summary CRC matches / does not; None when the writer left it 0."""
    if not footer.summary_crc:
        return None
    return crc_of(buf, footer.summary_start, len(buf) - 8 - 4) == footer.summary_crc


def crc_of(buf: Any, start: int, end: int, block: int = 16 << 20) -> int:
    """CRC32 of buf[start:end], in blocks (no copy of a large memory-mapped range)."""
    view = memoryview(buf)
    crc = 0
    try:
        for a in range(start, end, block):
            crc = crc32(view[a : min(end, a + block)], crc)
    finally:
        view.release()
    return crc


def read_summary(buf: Any, footer: Footer) -> Summary:
    """Parse the summary section the footer points at (raises RecordError where it is malformed)."""
    n = len(buf)
    end = n - 8 - FOOTER_SIZE
    if not 8 <= footer.summary_start <= end:
        raise RecordError(f"footer points the summary at byte {footer.summary_start}, outside the file")
    w = walk(buf, footer.summary_start, end, until_data_end=False)
    if w.error:
        raise RecordError(f"summary section: {w.error}")
    s = Summary()
    for op, off, length in w.records:
        if op not in PARSERS:
            continue  # unknown records in the summary are skipped, as the spec asks
        rec = parse(op, buf[off + 9 : off + 9 + length])
        if op == Op.SCHEMA:
            s.schemas[rec.id] = rec
        elif op == Op.CHANNEL:
            s.channels[rec.id] = rec
        elif op == Op.STATISTICS:
            s.statistics = rec
        elif op == Op.CHUNK_INDEX:
            s.chunk_indexes.append(rec)
        elif op == Op.ATTACHMENT_INDEX:
            s.attachment_indexes.append(rec)
        elif op == Op.METADATA_INDEX:
            s.metadata_indexes.append(rec)
        elif op == Op.SUMMARY_OFFSET:
            s.summary_offsets.append(rec)
    return s
