"""Checking and repairing MCAP files: ``doctor`` validates every record, ``recover`` salvages data.

``doctor`` works in steps over one memory map of the file: the framing (magic, footer, summary
CRC), the data section (every record walked, every chunk decompressed within its bounds and
CRC-checked, its records walked), the summary section, the cross-checks of the summary against
the data section (schemas, channels, statistics, chunk, attachment and metadata indexes, message
indexes against the chunks they index), and the health of each topic (count, time range, rate,
gaps). A mismatch is a problem even where a CRC field is 0 ("not computed"). The first problem
is the one-line verdict; a file without a summary is valid and gets a note.

``recover`` walks the data section without trusting it: a sound summary's chunk indexes are
hints that let it step over a record whose length is corrupt, damaged bytes are skipped to the
next record that verifies (chunks of any compression, messages of known channels, attachments,
metadata), torn chunks yield what their bytes still hold, and no message is written twice. It
writes a fresh, fully indexed file and reports what it saved, skipped and dropped.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import mmap
import struct
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from workbench.core import catalog, cdr
from workbench.core.contract import ATTACHMENT_INTEGRITY
from workbench.core.errors import LogFileError
from workbench.core.files import path_problem
from workbench.core.logfile import CHUNKS_PER_TASK, IO_THREADS, LogWriter, ahead
from workbench.core.plausibility import TopicSpan, span_warnings
from workbench.core.records import (
    COMPRESSIONS,
    FOOTER_SIZE,
    MAGIC,
    MIN_BODY,
    Channel,
    ChunkHeader,
    ChunkIndex,
    ChunkMessages,
    Footer,
    Limits,
    Op,
    RecordError,
    Schema,
    Statistics,
    Summary,
    chunk_data,
    crc32,
    crc_of,
    decompress,
    default_limits,
    distinct,
    parse,
    read_footer,
    read_summary,
    scan_chunk,
    summary_crc_ok,
    walk,
)
from workbench.core.store import is_uri

GAP_FACTOR = 5.0  # a gap is an interval longer than this many median periods


@contextmanager
def _mapped(path: Path) -> Iterator[Any]:
    """The file's bytes as a read-only memory map (``b''`` for an empty file)."""
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except IsADirectoryError as err:
        raise LogFileError(f"{path}: is a folder, not an MCAP file") from err
    except OSError as err:
        raise LogFileError(f"{path}: cannot read ({err.strerror})") from err
    with f:
        if f.seek(0, 2) == 0:
            yield b""
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            yield mm


@dataclass
class TopicHealth:
    topic: str
    msgtype: str
    count: int
    first_ns: int
    last_ns: int
    rate_hz: float
    gaps: int
    max_gap_s: float
    out_of_order: int


@dataclass
class DoctorReport:
    path: str
    size: int
    ok: bool
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    implausible: list[str] = field(default_factory=list)  # sound, but physically implausible (plausibility)
    notes: list[str] = field(default_factory=list)
    chunks: int = 0
    messages: int = 0
    start_ns: int = 0
    end_ns: int = 0
    attachments: list[str] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)
    topics: list[TopicHealth] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if self.problems:
            more = f" (+{len(self.problems) - 1} more)" if len(self.problems) > 1 else ""
            return f"{self.path}: {self.problems[0]}{more}"
        dur = (self.end_ns - self.start_ns) / 1e9
        note = f" ({'; '.join(self.notes)})" if self.notes else ""
        if self.implausible:
            return (
                f"{self.path}: sound, but {len(self.implausible)} implausible finding(s): {self.implausible[0]}; "
                f"{len(self.topics)} topics, {self.messages} messages, {dur:.2f} s"
            )
        return (
            f"{self.path}: OK, {len(self.topics)} topics, {self.messages} messages, {self.chunks} chunks, {dur:.2f} s"
            f"{note}"
        )

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["verdict"] = self.verdict
        return out


@dataclass
class _Data:
    """What the data section holds, as the doctor found it."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: dict[int, tuple[int, ChunkHeader]] = field(default_factory=dict)  # offset -> (record length, header)
    # chunk -> channel -> offsets of its messages, sorted and distinct (arrays: a set of Python ints
    # is ~70 bytes a message, 0.5 GB for an hour of 1 kHz IMU)
    chunk_messages: dict[int, dict[int, np.ndarray]] = field(default_factory=dict)
    message_indexes: dict[int, dict[int, np.ndarray]] = field(default_factory=dict)
    times: dict[int, list[np.ndarray]] = field(default_factory=dict)  # channel -> log times, in file order
    attachments: dict[int, tuple[int, str]] = field(default_factory=dict)  # offset -> (length, name)
    integrity_warnings: list[str] = field(default_factory=list)  # from an ingest's integrity report
    metadata: dict[int, tuple[int, str]] = field(default_factory=dict)
    cut_chunk: int | None = None  # a chunk after which the data section ends early
    end: int = 0
    last_chunk: int | None = None  # the chunk the record being walked follows (None: another record between)
    seen_data_end: bool = False


# ============================================================================== doctor


def doctor(path: str | Path, limits: Limits | None = None, sink: ChunkSink | None = None) -> DoctorReport:
    """Validate one MCAP file end to end; ``report.ok`` is True only for a sound file. A run on a
    URI is validated in its copy (``catalog.local_copy``, checked against its catalogue digest).
    ``sink`` is given every sound chunk and message index as the doctor reads them (``ChunkSink``)."""
    if is_uri(path):
        try:
            local = catalog.local_copy(path, fresh=True)[0]
        except catalog.CatalogError as err:
            rep = DoctorReport(str(path), 0, ok=False)
            rep.problems.append(str(err))
            return rep
        rep = doctor(local, limits, sink)
        rep.path = str(path)
        rep.notes.append(f"read from its copy {local}")
        return rep
    p = Path(path)
    limits = limits or default_limits()
    problem = path_problem(p)
    if problem is not None:
        rep = DoctorReport(str(p), 0, ok=False)
        rep.problems.append(problem)
        return rep
    with _mapped(p) as buf:
        rep = DoctorReport(str(p), len(buf), ok=False)
        go_on, footer = _check_framing(buf, rep)
        if not go_on:
            return rep
        data = _check_data_section(buf, footer, rep, limits, sink)
        summary = _check_summary(buf, footer, rep)
        if summary is not None:
            _cross_check(buf, data, summary, rep)
        _check_message_indexes(data, rep)
        _topic_health(data, rep)
    rep.implausible.extend(
        span_warnings(
            [TopicSpan(t.topic, t.count, t.first_ns, t.last_ns) for t in rep.topics if t.topic != "/tf_static"]
        )
    )
    # what the ingest found (mounting, conventions), once
    rep.implausible.extend(w for w in dict.fromkeys(data.integrity_warnings) if w not in rep.implausible)
    rep.ok = not rep.problems
    return rep


def _check_framing(buf: Any, rep: DoctorReport) -> tuple[bool, Footer | None]:
    """Magic bytes and footer: whether to go on, and the footer (None: none usable, read to the end)."""
    if not len(buf):
        rep.problems.append("empty file (0 bytes), not an MCAP log")
        return False, None
    if bytes(buf[:8]) != MAGIC:
        rep.problems.append("not an MCAP file (bad magic bytes at offset 0)")
        return False, None
    if len(buf) < 8 + FOOTER_SIZE + 8 or bytes(buf[-8:]) != MAGIC:
        rep.problems.append("truncated: the closing magic is missing; 'workbench recover' salvages the complete data")
        return True, None
    footer = read_footer(buf)
    if footer is None:
        rep.problems.append("footer record missing or malformed")
        return True, None
    if footer.summary_start == 0:
        rep.notes.append("not indexed: no summary section (valid; readers scan the file)")
    elif not 8 <= footer.summary_start <= len(buf) - 8 - FOOTER_SIZE:
        rep.problems.append(f"footer points the summary at byte {footer.summary_start}, outside the file")
    return True, footer


def _check_data_section(
    buf: Any, footer: Footer | None, rep: DoctorReport, limits: Limits, sink: ChunkSink | None = None
) -> _Data:
    """Walk every record of the data section; decompress and walk every chunk."""
    d = _Data()
    end = len(buf) - 8 - FOOTER_SIZE if footer else len(buf)
    if footer and footer.summary_start and footer.summary_start <= end:
        end = footer.summary_start
    w = walk(buf, 8, end)
    d.end = w.stop
    if w.error:
        rep.problems.append(f"data section: {w.error}")
    if not w.records or w.records[0][0] != Op.HEADER:
        rep.problems.append("the first record is not a Header")
    chunks = [(off, length) for op, off, length in w.records if op == Op.CHUNK]
    groups = [chunks[i : i + CHUNKS_PER_TASK] for i in range(0, len(chunks), CHUNKS_PER_TASK)]

    def examine(group: list[tuple[int, int]]) -> list[_Examined]:
        return [_examine_chunk(buf, off, length, limits, sink) for off, length in group]

    # Chunks are decompressed, checked and scanned on a few threads (zstd, CRC-32 and numpy
    # release the GIL), a few groups ahead of the one merged here, in file order.
    with contextlib.ExitStack() as stack:
        if len(groups) > 1:
            pool = stack.enter_context(ThreadPoolExecutor(max_workers=IO_THREADS))
            examined: Iterator[_Examined] = itertools.chain.from_iterable(ahead(pool, examine, groups, 2 * IO_THREADS))
        else:
            examined = itertools.chain.from_iterable(map(examine, groups))
        crc_bad = _walk_records(buf, w.records, examined, d, rep, sink)
    if w.error and d.last_chunk is not None:
        d.cut_chunk = d.last_chunk
    if not d.seen_data_end and not w.error:
        rep.problems.append("no DataEnd record: the writer did not finish")
    if crc_bad:
        rep.problems.append(f"{crc_bad} chunks fail their CRC; 'workbench recover' keeps the sound ones")
    rep.chunks = len(d.chunks)
    rep.attachments = [name for _, name in d.attachments.values()]
    rep.metadata = [name for _, name in d.metadata.values()]
    return d


def _walk_records(
    buf: Any,
    records: list[tuple[int, int, int]],
    examined: Iterator[_Examined],
    d: _Data,
    rep: DoctorReport,
    sink: ChunkSink | None,
) -> int:
    """Every record of the data section in file order (each chunk's examination taken from
    ``examined``, in the same order); returns how many chunks fail their CRC."""
    crc_bad = 0
    for op, off, length in records:
        if op == Op.CHUNK:
            d.last_chunk = off
            crc_bad += _merge_chunk(next(examined), d, rep, sink)
            continue
        body = buf[off + 9 : off + 9 + length]
        if op == Op.MESSAGE_INDEX:
            index = _add_message_index(body, off, d.last_chunk, d, rep)
            if sink is not None and index is not None and d.last_chunk is not None:
                sink.message_index(d.last_chunk, *index)
            continue
        d.last_chunk = None
        d.seen_data_end |= op == Op.DATA_END  # a malformed one is a problem of its own, not a missing one
        try:
            _check_record(buf, op, off, length, body, d, rep)
        except RecordError as err:
            rep.problems.append(f"record at byte {off} (opcode 0x{op:02x}): {err}")
    return crc_bad


class ChunkSink(Protocol):
    """What a caller of ``doctor`` can take from its pass over the file instead of reading the
    file again (ingest: ``logfile.RawCollector``): each sound chunk's decompressed records and
    their scan (``chunk``, called on the thread that examined the chunk, in any order; what it
    returns is given to ``keep`` in file order), and each message index that parses: the offset
    of the chunk it follows, its channel and the offsets it lists in its order (``message_index``,
    in file order, after that chunk's ``keep``)."""

    def chunk(self, offset: int, head: ChunkHeader, records: Any, found: ChunkMessages) -> Any: ...

    def keep(self, cut: Any) -> None: ...

    def message_index(self, chunk_offset: int, channel_id: int, listed: np.ndarray) -> None: ...


@dataclass
class _Examined:
    """One chunk as a thread found it: its header, records, CRC and scan (or why not)."""

    off: int
    length: int
    where: str
    head: ChunkHeader | None = None
    error: str | None = None
    crc_ok: bool = True
    cut: Any = None  # what the sink took from it, for its ``keep``
    found: ChunkMessages | None = None


def _examine_chunk(buf: Any, off: int, length: int, limits: Limits, sink: ChunkSink | None = None) -> _Examined:
    """One chunk's header, decompression (within ``limits``), CRC and scan, and a sound one given
    to ``sink``; touches nothing else shared (run on a thread)."""
    e = _Examined(off, length, f"chunk at byte {off}")
    try:
        e.head = ChunkHeader.parse(buf, off + 9, length, e.where)
        plain = chunk_data(buf, e.head, e.where, limits)  # not kept: the scan holds what the merge needs
    except RecordError as err:
        e.error = str(err)
        return e
    if e.head.uncompressed_crc and crc32(plain) != e.head.uncompressed_crc:
        e.crc_ok = False
        return e
    e.found = scan_chunk(plain, e.where)
    if sink is not None and not e.found.error:
        e.cut = sink.chunk(off, e.head, plain, e.found)
    return e


def _merge_chunk(e: _Examined, d: _Data, rep: DoctorReport, sink: ChunkSink | None) -> int:
    """One examined chunk into what the doctor found, in file order: its header, records and
    time range; 1 when its CRC fails."""
    where, off, length, head = e.where, e.off, e.length, e.head
    if head is not None:
        d.chunks[off] = (9 + length, head)
    if e.error is not None or head is None:
        rep.problems.append(str(e.error))
        return 0
    if not e.crc_ok:
        rep.problems.append(f"{where}: CRC mismatch, its data is corrupt")
        return 1
    found = e.found
    assert found is not None
    if found.error:
        rep.problems.append(found.error)
    for sch in found.schemas:
        _add_schema(d, sch, rep)
    for chan in found.channels:
        _add_channel(d, chan, rep)
    outside = (found.log_time < head.message_start_time) | (found.log_time > head.message_end_time)
    if outside.any():
        rep.problems.append(f"{where}: {int(outside.sum())} message times lie outside the chunk's time range")
    per: dict[int, np.ndarray] = {}
    cids = distinct(found.channel)
    for cid in cids:
        sel = found.channel == cid if len(cids) > 1 else slice(None)  # a chunk of one channel: no copies
        per[cid] = found.offset[sel]  # sorted and distinct already (scan_chunk)
        d.times.setdefault(cid, []).append(found.log_time[sel])
    d.chunk_messages[off] = per
    if sink is not None and e.cut is not None:
        sink.keep(e.cut)
    return 0


def _add_message_index(
    body: Any, off: int, last_chunk: int | None, d: _Data, rep: DoctorReport
) -> tuple[int, np.ndarray] | None:
    """A message index record into what the doctor found; its channel and the offsets it lists,
    in its own order (None: it follows no chunk, or does not parse)."""
    if last_chunk is None:
        rep.problems.append(f"message index at byte {off} follows no chunk")
        return None
    try:
        mi = parse(Op.MESSAGE_INDEX, body)
    except RecordError as err:
        rep.problems.append(f"record at byte {off}: {err}")
        return None
    listed = mi.entries[:, 1].astype(np.int64)
    offs = listed
    if offs.size > 1 and not bool((np.diff(offs) > 0).all()):  # sorted and distinct (most are already)
        offs = np.unique(offs)
    d.message_indexes.setdefault(last_chunk, {})[mi.channel_id] = offs
    return mi.channel_id, listed


def _check_record(buf: Any, op: int, off: int, length: int, body: Any, d: _Data, rep: DoctorReport) -> None:
    """A record outside chunks (a RecordError when it is malformed)."""
    if op == Op.MESSAGE:
        if length < MIN_BODY[Op.MESSAGE]:
            raise RecordError("message record shorter than its header")
        cid, _, lt = struct.unpack_from("<HIQ", buf, off + 9)
        d.times.setdefault(cid, []).append(np.array([lt], dtype=np.uint64).astype(np.int64))
    elif op == Op.SCHEMA:
        _add_schema(d, parse(op, body), rep)
    elif op == Op.CHANNEL:
        _add_channel(d, parse(op, body), rep)
    elif op == Op.ATTACHMENT:
        att = parse(op, body)
        if not att.crc_ok():
            rep.problems.append(f"attachment {att.name!r} at byte {off}: CRC mismatch")
        d.attachments[off] = (9 + length, att.name)
        if att.name == ATTACHMENT_INTEGRITY and att.crc_ok() and len(att.data) <= MAX_INTEGRITY_BYTES:
            d.integrity_warnings = integrity_warnings(att.data)
    elif op == Op.METADATA:
        d.metadata[off] = (9 + length, parse(op, body).name)
    elif op == Op.DATA_END:
        dcrc = parse(op, body).data_section_crc
        if dcrc and crc_of(buf, 0, off) != dcrc:
            rep.problems.append("data section CRC mismatch: bytes before the summary are corrupt")
    elif op in (Op.FOOTER, Op.HEADER) and off != 8:
        raise RecordError(f"a {Op(op).name.title()} record inside the data section")


def _add_schema(d: _Data, sch: Schema, rep: DoctorReport) -> None:
    old = d.schemas.setdefault(sch.id, sch)
    if old != sch:
        rep.problems.append(f"schema {sch.id} is declared twice with different contents")


def _add_channel(d: _Data, chan: Channel, rep: DoctorReport) -> None:
    old = d.channels.setdefault(chan.id, chan)
    if old != chan:
        rep.problems.append(f"channel {chan.id} is declared twice differently ({old.topic!r} and {chan.topic!r})")


def _check_summary(buf: Any, footer: Footer | None, rep: DoctorReport) -> Summary | None:
    """Parse the summary section (its CRC first, where the writer computed one)."""
    if not footer or not footer.summary_start or footer.summary_start > len(buf) - 8 - FOOTER_SIZE:
        return None
    if summary_crc_ok(buf, footer) is False:
        rep.problems.append("summary CRC mismatch: the summary section is corrupt")
        return None
    try:
        return read_summary(buf, footer)
    except RecordError as err:
        rep.problems.append(f"summary: {err}")
        return None


def _cross_check(buf: Any, d: _Data, s: Summary, rep: DoctorReport) -> None:
    """The summary against the data section: every claim it makes must hold."""
    _check_records(d, s, rep)
    if s.statistics is not None:
        _check_statistics(d, s.statistics, rep)
    _check_chunk_indexes(buf, d, s, rep)
    _check_other_indexes(buf, d, s, rep)


def _check_records(d: _Data, s: Summary, rep: DoctorReport) -> None:
    """The summary's schemas and channels are the data section's."""
    used_schemas = {c.schema_id for cid, c in d.channels.items() if cid in d.times}
    idle: list[str] = []
    for sid, sch in s.schemas.items():
        if sid in d.schemas and d.schemas[sid] != sch:
            rep.problems.append(f"summary's schema {sid} ({sch.name!r}) differs from the data section's")
        elif sid not in d.schemas and sid in used_schemas:
            rep.problems.append(f"summary's schema {sid} ({sch.name!r}) is not in the data section")
    for cid, chan in s.channels.items():
        if cid in d.channels and d.channels[cid] != chan:
            rep.problems.append(
                f"summary's channel {cid} ({chan.topic!r}) differs from the data section's ({d.channels[cid].topic!r})"
            )
        elif cid not in d.channels:
            if cid in d.times:
                rep.problems.append(f"summary's channel {cid} ({chan.topic!r}) is not in the data section")
            else:
                idle.append(chan.topic)  # declared in the summary only, with no messages: valid
    if idle:
        rep.notes.append(f"channels without messages declared in the summary only: {', '.join(sorted(idle))}")


def _check_statistics(d: _Data, st: Statistics, rep: DoctorReport) -> None:
    """The statistics record's counts and time range are what the data section holds."""
    counted = {cid: int(sum(t.size for t in ts)) for cid, ts in d.times.items()}
    total = sum(counted.values())
    if st.message_count != total:
        rep.problems.append(f"statistics say {st.message_count} messages, the data section holds {total}")
    if st.channel_message_counts or total:
        for cid in sorted(set(st.channel_message_counts) | set(counted)):
            want, got = st.channel_message_counts.get(cid, 0), counted.get(cid, 0)
            if want != got:
                topic = d.channels[cid].topic if cid in d.channels else f"channel {cid}"
                rep.problems.append(f"statistics say {want} messages on {topic}, the data section holds {got}")
    for what, want, got in (
        ("chunks", st.chunk_count, len(d.chunks)),
        ("attachments", st.attachment_count, len(d.attachments)),
        ("metadata records", st.metadata_count, len(d.metadata)),
        ("channels", st.channel_count, len(d.channels)),
        ("schemas", st.schema_count, len(d.schemas)),
    ):
        if want != got:
            rep.problems.append(f"statistics say {want} {what}, the data section holds {got}")
    if total:
        lo = min(int(t.min()) for ts in d.times.values() for t in ts if t.size)
        hi = max(int(t.max()) for ts in d.times.values() for t in ts if t.size)
        if (st.message_start_time, st.message_end_time) != (lo, hi):
            rep.problems.append("statistics' message time range differs from the messages'")


def _check_chunk_indexes(buf: Any, d: _Data, s: Summary, rep: DoctorReport) -> None:
    """Every chunk index points at a chunk whose header, time range and channels it states."""
    for ci in s.chunk_indexes:
        found = d.chunks.get(ci.chunk_start_offset)
        if found is None or found[0] != ci.chunk_length:
            rep.problems.append(
                f"chunk index points at byte {ci.chunk_start_offset}, where no chunk of {ci.chunk_length} bytes lies"
            )
            continue
        head = found[1]
        if (head.message_start_time, head.message_end_time) != (ci.message_start_time, ci.message_end_time):
            rep.problems.append(f"chunk index time range of the chunk at byte {ci.chunk_start_offset} is wrong")
        if (head.compression, head.uncompressed_size, head.records_length) != (
            ci.compression,
            ci.uncompressed_size,
            ci.compressed_size,
        ):
            rep.problems.append(f"chunk index of the chunk at byte {ci.chunk_start_offset} disagrees with its header")
        in_chunk = set(d.chunk_messages.get(ci.chunk_start_offset, {}))
        if ci.message_index_offsets and set(ci.message_index_offsets) != in_chunk:
            rep.problems.append(f"chunk index of the chunk at byte {ci.chunk_start_offset} lists other channels")
        for cid, off in ci.message_index_offsets.items():
            if off + 11 > len(buf) or buf[off] != Op.MESSAGE_INDEX or struct.unpack_from("<H", buf, off + 9)[0] != cid:
                rep.problems.append(f"chunk index points at byte {off} for channel {cid}, where no message index lies")
    if s.chunk_indexes and len(s.chunk_indexes) != len(d.chunks):
        rep.problems.append(
            f"the summary indexes {len(s.chunk_indexes)} chunks, the data section holds {len(d.chunks)}"
        )


def _check_other_indexes(buf: Any, d: _Data, s: Summary, rep: DoctorReport) -> None:
    """Attachment and metadata indexes, and the summary offsets, point where their records lie."""
    for ai in s.attachment_indexes:
        if d.attachments.get(ai.offset) != (ai.length, ai.name):
            rep.problems.append(f"attachment index {ai.name!r} points at byte {ai.offset}, where it does not lie")
    for mi in s.metadata_indexes:
        if d.metadata.get(mi.offset) != (mi.length, mi.name):
            rep.problems.append(f"metadata index {mi.name!r} points at byte {mi.offset}, where it does not lie")
    if s.attachment_indexes and len(s.attachment_indexes) != len(d.attachments):
        rep.problems.append("the summary does not index every attachment")
    if s.metadata_indexes and len(s.metadata_indexes) != len(d.metadata):
        rep.problems.append("the summary does not index every metadata record")
    for so in s.summary_offsets:
        if so.group_start + so.group_length > len(buf) or buf[so.group_start] != so.group_opcode:
            rep.problems.append(f"summary offset for opcode 0x{so.group_opcode:02x} points at the wrong place")


def _check_message_indexes(d: _Data, rep: DoctorReport) -> None:
    for coff, per in d.chunk_messages.items():
        if coff == d.cut_chunk:
            continue  # the data section was cut after this chunk: its index may be cut too
        idx = d.message_indexes.get(coff)
        if idx is None:
            if per:
                rep.warnings.append(f"chunk at byte {coff} has no message index")
            continue
        listed = {k: v for k, v in idx.items() if v.size}
        if set(listed) != set(per) or not all(np.array_equal(listed[k], per[k]) for k in per):
            rep.problems.append(f"chunk at byte {coff}: message index does not match the messages it holds")


def _topic_health(d: _Data, rep: DoctorReport) -> None:
    all_t: list[int] = []
    for cid, parts in sorted(d.times.items()):
        chan = d.channels.get(cid)
        if chan is None:
            rep.problems.append(f"messages on channel {cid}, which no Channel record declares")
        t = np.concatenate(parts)
        if not t.size:
            continue
        all_t.extend((int(t.min()), int(t.max())))
        out_of_order = int((np.diff(t) < 0).sum())
        ts = np.sort(t)
        dts = np.diff(ts)
        med = float(np.median(dts[dts > 0])) if (dts > 0).any() else 0.0
        gaps = int((dts > GAP_FACTOR * med).sum()) if med else 0
        schema = d.schemas.get(chan.schema_id) if chan else None
        health = TopicHealth(
            topic=chan.topic if chan else f"<unknown channel {cid}>",
            msgtype=schema.name if schema else "",
            count=int(t.size),
            first_ns=int(ts[0]),
            last_ns=int(ts[-1]),
            rate_hz=1e9 / med if med else 0.0,
            gaps=gaps,
            max_gap_s=float(dts.max()) / 1e9 if dts.size else 0.0,
            out_of_order=out_of_order,
        )
        rep.topics.append(health)
        if out_of_order:
            rep.warnings.append(f"{health.topic}: {out_of_order} messages out of log-time order")
        if gaps:
            rep.warnings.append(
                f"{health.topic}: {gaps} gaps longer than {GAP_FACTOR:g} periods (largest {health.max_gap_s:.3f} s)"
            )
    rep.messages = sum(tp.count for tp in rep.topics)
    if all_t:
        rep.start_ns, rep.end_ns = min(all_t), max(all_t)


MAX_INTEGRITY_BYTES = 64 << 20  # an integrity report larger than this is not read for its warnings


def integrity_reports(data: bytes) -> list[dict[str, Any]]:
    """An ingest's integrity report (one table per source); [] for bytes that are not one."""
    try:
        reports = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return []
    return [rep for rep in reports if isinstance(rep, dict)] if isinstance(reports, list) else []


def integrity_warnings(data: bytes) -> list[str]:
    """The warnings an ingest wrote into its integrity report."""
    return [
        w
        for rep in integrity_reports(data)
        if isinstance(rep.get("warnings"), list)
        for w in rep["warnings"]
        if isinstance(w, str)
    ]


def check_run(path: str | Path, limits: Limits | None = None) -> str | None:
    """Why a finished run file cannot be trusted (the doctor's verdict), or None when it is sound."""
    try:
        rep = doctor(path, limits)
    except LogFileError as err:
        return str(err)
    return None if rep.ok else rep.problems[0]


# ============================================================================== recovery


@dataclass
class RecoveryReport:
    source: str
    output: str
    saved: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int | None] = field(default_factory=dict)  # None: unknown (summary gone)
    duplicates: dict[str, int] = field(default_factory=dict)  # messages dropped as repeats
    skipped: list[tuple[int, int]] = field(default_factory=list)  # damaged byte ranges [start, end)
    attachments: list[str] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def total_saved(self) -> int:
        return sum(self.saved.values())


class _Salvage:
    """What recover keeps, with the bookkeeping to never keep a message twice."""

    def __init__(self, rep: RecoveryReport) -> None:
        self.rep = rep
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: dict[int, list[tuple[int, int, int, bytes]]] = {}  # channel -> (lt, pt, seq, data)
        self.seen: set[tuple[int, int, int, bytes]] = set()
        self.dups: dict[int, int] = {}
        self.lost_known: dict[int, int] = {}
        self.attachments: list[tuple[str, str, bytes, int, int]] = []
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.hinted: set[tuple[str, int]] = set()  # ("schema" | "channel", id) taken from the summary only

    def add(self, record: Schema | Channel, hint: bool = False) -> None:
        """A schema or channel: the summary's are hints, the data section's win where they differ
        (a summary may lie with a valid CRC); the disagreement is reported."""
        what = "schema" if isinstance(record, Schema) else "channel"
        table: dict[int, Any] = self.schemas if isinstance(record, Schema) else self.channels
        key = (what, record.id)
        old = table.get(record.id)
        if hint:
            if old is None:
                table[record.id] = record
                self.hinted.add(key)
            return
        if old is not None and key in self.hinted:
            self.hinted.discard(key)
            if old != record:
                label = "topic" if what == "channel" else "name"
                self.rep.notes.append(
                    f"the summary's {what} {record.id} ({getattr(old, label)!r}) differs from the data section's "
                    f"({getattr(record, label)!r}): the data section's is kept"
                )
                table[record.id] = record
            return
        table.setdefault(record.id, record)

    def message(self, cid: int, seq: int, lt: int, pt: int, data: bytes) -> None:
        key = (cid, seq, lt, hashlib.blake2b(data, digest_size=16).digest())
        if key in self.seen:
            self.dups[cid] = self.dups.get(cid, 0) + 1
            return
        self.seen.add(key)
        self.messages.setdefault(cid, []).append((lt, pt, seq, data))

    def decodes(self, cid: int, data: bytes) -> bool:
        """Whether a message from a torn chunk (no CRC covers it) decodes as its channel's type;
        True where the encoding is not one this project can decode."""
        chan = self.channels.get(cid)
        schema = self.schemas.get(chan.schema_id) if chan else None
        if chan is None or chan.message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg":
            return chan is not None
        try:
            if not cdr.known(schema.name):
                cdr.register_schema(schema.name, schema.data.decode("utf-8", "replace"))
            cdr.decode(schema.name, data)
        except Exception:  # any failure to decode means the bytes are not this message
            return False
        return True

    def inner(self, records: bytes, where: str, torn: bool) -> None:
        found = scan_chunk(records, where, complete=not torn)
        for sch in found.schemas:
            self.add(sch)
        for chan in found.channels:
            self.add(chan)
        kept = rejected = 0
        for i in range(found.channel.size):
            o, n = int(found.offset[i]), int(found.length[i])
            data = bytes(records[o + 31 : o + 31 + n])
            cid = int(found.channel[i])
            if torn and not self.decodes(cid, data):
                rejected += 1
                continue
            self.message(cid, int(found.sequence[i]), int(found.log_time[i]), int(found.publish_time[i]), data)
            kept += 1
        if torn:
            self.rep.notes.append(
                f"{where}: torn chunk, {kept} messages decoded from its surviving bytes, {rejected} rejected"
            )
        elif found.error:
            self.rep.notes.append(f"{found.error}: kept the {kept} messages before it")


def _hints(buf: Any) -> tuple[dict[int, int], Summary | None, int]:
    """Chunk start -> record length from the summary's chunk indexes (hints, each verified before
    use), the summary itself when its CRC holds, and where the data section ends."""
    footer = read_footer(buf)
    if footer is None or not footer.summary_start:
        return {}, None, len(buf)
    try:
        summary = read_summary(buf, footer)
    except RecordError:
        return {}, None, len(buf)
    hints = {ci.chunk_start_offset: ci.chunk_length for ci in summary.chunk_indexes if ci.chunk_length >= 9}
    return hints, summary if summary_crc_ok(buf, footer) else None, footer.summary_start


def _chunk_at(
    buf: Any, pos: int, record_len: int, limits: Limits, notes: list[str] | None = None
) -> tuple[ChunkHeader, bytes] | None:
    """The chunk at ``pos`` if it parses, decompresses within bounds and passes its CRC. With
    ``notes``, a chunk whose records-length field is corrupt is still read from the bytes its
    record holds when those pass the CRC (the note says so)."""
    got = _chunk_read(buf, pos, record_len, limits, lenient=False)
    if got is None and notes is not None:
        got = _chunk_read(buf, pos, record_len, limits, lenient=True)
        if got is not None and got[0].uncompressed_crc:
            notes.append(
                f"chunk at byte {pos}: its records-length field is corrupt; read from the {got[0].records_length} "
                "bytes its record holds (CRC verified)"
            )
        elif got is not None:
            got = None  # without a CRC, bytes whose length field lies are not trusted
    return got


def _chunk_read(buf: Any, pos: int, record_len: int, limits: Limits, lenient: bool) -> tuple[ChunkHeader, bytes] | None:
    if pos + record_len > len(buf) or buf[pos] != Op.CHUNK:
        return None
    where = f"chunk at byte {pos}"
    try:
        head = ChunkHeader.parse(buf, pos + 9, record_len - 9, where, lenient=lenient)
        if head.compression not in COMPRESSIONS:
            return None
        data = decompress(
            head.compression,
            buf[head.records_start : head.records_start + head.records_length],
            head.uncompressed_size,
            where,
            limits,
        )
    except RecordError:
        return None
    if head.uncompressed_crc and crc32(data) != head.uncompressed_crc:
        return None
    if not head.uncompressed_crc and scan_chunk(data, where).error:
        return None
    return head, data


RESUME_OPS = (Op.SCHEMA, Op.CHANNEL, Op.MESSAGE, Op.CHUNK, Op.ATTACHMENT, Op.METADATA)


def _plausible(buf: Any, pos: int, end: int, channels: set[int] | None, limits: Limits, depth: int = 2) -> bool:
    """Whether a record that verifies starts at ``pos`` (followed by ``depth`` more that frame).
    ``channels`` None: a top-level message is no place to resume (a chunked file, where bytes
    that look like one may lie inside a damaged chunk, which no CRC then covers)."""
    if pos + 9 > end:
        return False
    op, length = struct.unpack_from("<BQ", buf, pos)
    if op not in MIN_BODY or length < MIN_BODY[op] or pos + 9 + length > end:
        return False
    if op == Op.CHUNK:
        return _chunk_at(buf, pos, 9 + length, limits) is not None
    body = buf[pos + 9 : pos + 9 + length]
    try:
        if op == Op.ATTACHMENT:
            return bool(parse(op, body).crc_ok())
        if op == Op.MESSAGE:
            (cid,) = struct.unpack_from("<H", body, 0)
            if depth == 2 and (channels is None or cid not in channels):
                return False
        elif depth == 2 and op not in RESUME_OPS:
            return False  # records that carry nothing to save are no place to resume
        else:
            parse(op, body)
    except RecordError:
        return False
    nxt = pos + 9 + length
    return depth == 0 or nxt >= end or _plausible(buf, nxt, end, channels, limits, depth - 1)


def _resync(
    buf: Any, pos: int, end: int, hints: dict[int, int], channels: set[int] | None, limits: Limits
) -> int | None:
    """The first offset after ``pos`` (and before ``end``) where a record that verifies starts."""
    hinted = [h for h in sorted(hints) if pos < h < end]
    stop = min(hinted[0], end) if hinted else end
    window = 1 << 20
    start = pos + 1
    while start < stop - 9:
        hi = min(stop - 9, start + window)
        seg = np.frombuffer(bytes(buf[start : min(stop, hi + 9)]), dtype=np.uint8)
        cand = np.flatnonzero(np.isin(seg[: hi - start], RESUME_OPS))
        if cand.size:
            lens = np.zeros(cand.size, dtype=np.uint64)
            for k in range(8):
                lens |= seg[cand + 1 + k].astype(np.uint64) << np.uint64(8 * k)
            fits = lens <= (np.uint64(end - 9) - (cand + start).astype(np.uint64))
            for c in (cand[fits] + start).tolist():
                if _plausible(buf, c, end, channels, limits):
                    return int(c)
        start = hi
    for h in hinted:
        if _chunk_at(buf, h, hints[h], limits) is not None:
            return h
    return None


def _swallows(buf: Any, pos: int, op: int, length: int, hints: dict[int, int], limits: Limits) -> int | None:
    """Where a record whose length field is corrupt really ends: a hinted chunk start inside it,
    or a chunk that verifies in the bytes past a chunk's or a message index's own content."""
    inside = [h for h in hints if pos < h < pos + 9 + length]
    if inside:
        return min(inside)
    try:
        if op == Op.MESSAGE_INDEX:
            (n,) = struct.unpack_from("<I", buf, pos + 11)
            content = pos + 9 + 6 + n
        elif op == Op.CHUNK:
            head = ChunkHeader.parse(buf, pos + 9, length, f"chunk at byte {pos}")
            content = head.records_start + head.records_length
        else:
            return None
    except (struct.error, RecordError):
        return None
    if content >= pos + 9 + length:
        return None
    return _resync(buf, content - 1, pos + 9 + length, {}, None, limits)


def _torn(buf: Any, pos: int, stop: int, s: _Salvage, limits: Limits) -> None:
    """Decode what a chunk cut short (by the end of the file, or by damage at ``stop``) still holds."""
    where = f"chunk at byte {pos}"
    try:
        (n,) = struct.unpack_from("<I", buf, pos + 9 + 28)
        if n > 16:
            raise struct.error("bad compression name")
        comp = bytes(buf[pos + 9 + 32 : pos + 9 + 32 + n]).decode("ascii", "replace")
        (usize,) = struct.unpack_from("<Q", buf, pos + 9 + 16)
        rstart = pos + 9 + 40 + n
    except struct.error:
        s.rep.notes.append(f"{where}: cut inside its header, nothing to decode")
        return
    if comp not in COMPRESSIONS or rstart > stop:
        s.rep.notes.append(f"{where}: cut inside its header, nothing to decode")
        return
    try:
        plain = decompress(comp, buf[rstart:stop], usize, where, limits, partial=True)
    except RecordError as err:
        s.rep.notes.append(f"{err}; nothing decoded from it")
        return
    (ucrc,) = struct.unpack_from("<I", buf, pos + 9 + 24)
    whole = bool(len(plain) == usize and ucrc and crc32(plain) == ucrc)
    if not whole and stop < len(buf):
        # Cut short by damage, not by the end of the file: its bytes may be damaged too, and no
        # CRC can vouch for a part, so nothing of it is kept.
        s.rep.notes.append(f"{where}: damaged inside; its records do not pass the chunk's CRC and are dropped")
        return
    s.inner(plain, where, torn=not whole)


def recover(src: str | Path, dst: str | Path, limits: Limits | None = None) -> RecoveryReport:
    """Salvage every sound message of ``src`` into a new, fully indexed file at ``dst``."""
    sp, dp = Path(src), Path(dst)
    if sp.resolve() == dp.resolve():
        raise LogFileError(f"{dp}: the output must not be the input file; choose another name")
    limits = limits or default_limits()
    problem = path_problem(sp)
    if problem is not None:
        raise LogFileError(f"{sp}: {problem}")
    with _mapped(sp) as buf:
        if not len(buf):
            raise LogFileError(f"{sp}: empty file, nothing to recover")
        if bytes(buf[:8]) != MAGIC:
            raise LogFileError(f"{sp}: not an MCAP file (bad magic bytes at offset 0), nothing to recover")
        rep = RecoveryReport(str(sp), str(dp))
        s = _Salvage(rep)
        hints, summary, end = _hints(buf)
        if summary is not None:
            for sch in summary.schemas.values():
                s.add(sch, hint=True)
            for chan in summary.channels.values():
                s.add(chan, hint=True)
        _salvage_data(buf, end, hints, s, limits)
        expected = summary.statistics.channel_message_counts if summary and summary.statistics else None
    if expected is None:
        rep.notes.append("no sound summary: messages lost after the damage cannot be counted")
    _write_salvage(sp, dp, s, expected)
    return rep


def _salvage_data(buf: Any, end: int, hints: dict[int, int], s: _Salvage, limits: Limits) -> None:
    rep = s.rep
    pos = 8
    chunked = bool(hints)
    unverified = 0
    while pos < end:
        if pos + 9 > end:
            if end == len(buf):
                rep.notes.append(f"file ends inside a record header at byte {pos}")
            break
        op, length = struct.unpack_from("<BQ", buf, pos)
        if op == Op.CHUNK and pos in hints and hints[pos] != 9 + length and _chunk_at(buf, pos, hints[pos], limits):
            rep.notes.append(f"chunk at byte {pos}: its length field is corrupt; the summary's chunk index gives it")
            length = hints[pos] - 9
        body_end = pos + 9 + length
        chunked = chunked or op == Op.CHUNK
        fits = op in MIN_BODY and length >= MIN_BODY[op] and body_end <= end
        inside = _swallows(buf, pos, op, length, hints, limits) if fits else None
        if not fits or inside is not None:
            nxt = (
                inside
                if inside is not None
                else _resync(buf, pos, end, hints, None if chunked else set(s.channels), limits)
            )
            if op == Op.CHUNK:
                _torn(buf, pos, nxt if nxt is not None else end, s, limits)  # what its own bytes still hold
            if nxt is None:
                if not (op == Op.CHUNK and end == len(buf) and body_end > end):
                    rep.skipped.append((pos, end))
                    rep.notes.append(
                        f"damaged bytes from {pos} to the end of the data section ({end}): nothing more verifies"
                    )
                break
            rep.skipped.append((pos, nxt))
            rep.notes.append(f"damaged bytes at {pos}..{nxt}: resumed at the next record that verifies")
            pos = nxt
            continue
        if op == Op.CHUNK:
            got = _chunk_at(buf, pos, 9 + length, limits, rep.notes)
            if got is None:
                _count_lost(buf, pos, 9 + length, end, s, limits)
            else:
                s.inner(got[1], f"chunk at byte {pos}", torn=False)
            pos = body_end
            continue
        body = buf[pos + 9 : body_end]
        try:
            if op in (Op.SCHEMA, Op.CHANNEL):
                s.add(parse(op, body))
            elif op == Op.MESSAGE:
                cid, seq, lt, pt = struct.unpack_from("<HIQQ", body, 0)
                if chunked and rep.skipped:
                    unverified += 1  # past damage in a chunked file: may lie inside a damaged chunk
                else:
                    s.message(cid, seq, lt, pt, bytes(body[22:]))
            elif op == Op.METADATA:
                meta = parse(op, body)
                s.metadata.append((meta.name, meta.metadata))
                rep.metadata.append(meta.name)
            elif op == Op.ATTACHMENT:
                att = parse(op, body)
                if att.crc_ok():
                    s.attachments.append((att.name, att.media_type, att.data, att.log_time, att.create_time))
                    rep.attachments.append(att.name)
                else:
                    rep.notes.append(f"attachment {att.name!r} at byte {pos} fails its CRC: dropped")
            elif op == Op.DATA_END:
                break
        except RecordError as err:
            rep.notes.append(f"record at byte {pos} (opcode 0x{op:02x}) is malformed ({err}): dropped")
        pos = body_end
    if unverified:
        rep.notes.append(
            f"{unverified} message records outside chunks past damaged bytes dropped: no CRC vouches for them"
        )


def _count_lost(buf: Any, pos: int, record_len: int, end: int, s: _Salvage, limits: Limits | None = None) -> None:
    """A chunk that fails its checks: its messages are dropped; its message indexes say how many."""
    why = "it does not decompress or fails its CRC"
    if limits is not None and buf[pos] == Op.CHUNK:
        try:
            head = ChunkHeader.parse(buf, pos + 9, record_len - 9, f"chunk at byte {pos}", lenient=True)
            limits.check(head.uncompressed_size, head.records_length, head.compression, f"chunk at byte {pos}")
        except RecordError as err:
            why = str(err).removeprefix(f"chunk at byte {pos}: ")
    s.rep.notes.append(f"chunk at byte {pos}: {why}; its messages are dropped")
    q = pos + record_len
    while q + 15 <= end and buf[q] == Op.MESSAGE_INDEX:
        (ilen,) = struct.unpack_from("<Q", buf, q + 1)
        cid, blen = struct.unpack_from("<HI", buf, q + 9)
        s.lost_known[cid] = s.lost_known.get(cid, 0) + blen // 16
        q += 9 + ilen


def _write_salvage(sp: Path, dp: Path, s: _Salvage, expected: dict[int, int] | None) -> None:
    rep = s.rep
    writer = LogWriter(dp)
    try:
        topics = [s.channels[c].topic for c in s.channels]
        for cid in sorted(set(s.channels) | set(s.messages) | set(expected or {})):
            chan = s.channels.get(cid, Channel(cid, 0, f"/unknown/channel_{cid}", ""))
            schema = s.schemas.get(chan.schema_id)
            items = sorted(s.messages.get(cid, []), key=lambda x: x[0])
            name = chan.topic if topics.count(chan.topic) == 1 else f"{chan.topic} (channel {cid})"
            rep.saved[name] = len(items)
            if s.dups.get(cid):
                rep.duplicates[name] = s.dups[cid]
            if expected is not None:
                rep.lost[name] = max(0, expected.get(cid, 0) - len(items))
            else:
                rep.lost[name] = s.lost_known.get(cid)
            if not items:
                continue
            key = f"{chan.topic}\x00{cid}"
            writer.add_raw_topic(
                chan.topic,
                schema.name if schema else "",
                schema.data if schema else b"",
                schema_encoding=schema.encoding if schema else "",
                message_encoding=chan.message_encoding,
                metadata=chan.metadata,
                key=key,
            )
            writer.write_raw(
                key,
                np.array([x[0] for x in items], dtype=np.int64),
                [x[3] for x in items],
                publish_time=np.array([x[1] for x in items], dtype=np.int64),
                sequence=np.array([x[2] for x in items], dtype=np.uint64),
            )
        for name, meta in s.metadata:
            writer.add_metadata(name, meta)
        for name, media, adata, at, ct in s.attachments:
            writer.add_attachment(name, adata, media, at, ct)
        if sum(rep.duplicates.values()):
            rep.notes.append(
                f"{sum(rep.duplicates.values())} repeated messages dropped (same channel, sequence, time, bytes)"
            )
        writer.add_metadata(
            "recovery",
            {
                "source_file": sp.name,
                "saved": json.dumps(rep.saved, sort_keys=True),
                "lost": json.dumps(rep.lost, sort_keys=True),
                "duplicates": json.dumps(rep.duplicates, sort_keys=True),
                "skipped": json.dumps(rep.skipped),
            },
        )
        writer.close()
    except BaseException:
        writer.abort()
        raise


__all__ = ["ChunkIndex", "DoctorReport", "RecoveryReport", "check_run", "doctor", "recover"]
