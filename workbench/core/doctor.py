"""Checking and repairing MCAP files: ``doctor`` validates every record, ``recover`` salvages data.

``doctor`` reads the whole file: magic bytes, footer and summary CRC, every chunk (decompressed,
CRC-checked, its records walked), the chunk and message indexes against what the chunks hold,
the statistics against the counted messages, log-time order, and per topic the count, time range,
rate and gaps. The first problem found is the one-line verdict.

``recover`` walks the records from the start without trusting the summary, keeps every chunk
whose CRC holds, decodes what it can of a torn last chunk (incremental zstd), resynchronises on
the next chunk after damaged bytes, and writes what it saved to a fresh, fully indexed file.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

from workbench.core import cdr
from workbench.core.errors import LogFileError
from workbench.core.logfile import (
    MAGIC,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    OP_STATISTICS,
    LogWriter,
    decompress,
    parse_chunk,
)

GAP_FACTOR = 5.0  # a gap is an interval longer than this many median periods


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
    chunks: int = 0
    messages: int = 0
    start_ns: int = 0
    end_ns: int = 0
    topics: list[TopicHealth] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if self.problems:
            more = f" (+{len(self.problems) - 1} more)" if len(self.problems) > 1 else ""
            return f"{self.path}: {self.problems[0]}{more}"
        dur = (self.end_ns - self.start_ns) / 1e9
        return (
            f"{self.path}: OK, {len(self.topics)} topics, {self.messages} messages, {self.chunks} chunks, {dur:.2f} s"
        )

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["verdict"] = self.verdict
        return out


def _str(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > len(buf):
        raise struct.error("string past end")
    return buf[pos + 4 : pos + 4 + n].decode("utf-8", "replace"), pos + 4 + n


def _parse_schema(body: bytes) -> tuple[int, str, str, bytes]:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = _str(body, 2)
    enc, pos = _str(body, pos)
    (n,) = struct.unpack_from("<I", body, pos)
    return sid, name, enc, body[pos + 4 : pos + 4 + n]


def _parse_channel(body: bytes) -> tuple[int, int, str, str]:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _str(body, 4)
    enc, pos = _str(body, pos)
    return cid, sid, topic, enc


def _walk(data: bytes, start: int, end: int) -> tuple[list[tuple[int, int, int]], str | None]:
    """Top-level records in data[start:end]: [(opcode, record offset, body length)] and the error."""
    out: list[tuple[int, int, int]] = []
    pos = start
    while pos < end:
        if pos + 9 > end:
            return out, f"record header cut short at byte {pos}"
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > end:
            return out, f"record at byte {pos} (opcode 0x{op:02x}, {length} bytes) runs past byte {end}"
        out.append((op, pos, length))
        pos += 9 + length
        if op == OP_DATA_END:
            break
    return out, None


def _scan_chunk(records: bytes) -> tuple[list[tuple[int, int, int, int]], str | None]:
    """Messages in a chunk's records: [(channel, log_time, offset, payload length)] and the error."""
    out: list[tuple[int, int, int, int]] = []
    pos, n = 0, len(records)
    unpack = struct.unpack_from
    while pos + 9 <= n:
        op, length = unpack("<BQ", records, pos)
        if pos + 9 + length > n:
            return out, f"record at byte {pos} of the chunk runs past its end"
        if op == OP_MESSAGE:
            if length < 22:
                return out, f"message record at byte {pos} of the chunk is too short"
            ch, _, lt = unpack("<HIQ", records, pos + 9)
            out.append((ch, lt, pos, length - 22))
        pos += 9 + length
    if pos != n:
        return out, f"{n - pos} stray bytes at the end of a chunk"
    return out, None


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise LogFileError(f"{path}: cannot read ({err.strerror})") from err


def doctor(path: str | Path) -> DoctorReport:
    """Validate one MCAP file end to end; ``report.ok`` is True only for a sound file."""
    p = Path(path)
    data = _read(p)
    rep = DoctorReport(str(p), len(data), ok=False)
    if not data:
        rep.problems.append("empty file (0 bytes), not an MCAP log")
        return rep
    if data[:8] != MAGIC:
        rep.problems.append("not an MCAP file (bad magic bytes at offset 0)")
        return rep
    summary_start = len(data)
    if len(data) < 8 + 29 + 8 or data[-8:] != MAGIC:
        rep.problems.append("truncated: the closing magic is missing; 'workbench recover' salvages the complete data")
    else:
        op, length, s_start, _, s_crc = struct.unpack_from("<BQQQI", data, len(data) - 8 - 29)
        if op != OP_FOOTER or length != 20:
            rep.problems.append("footer record missing or malformed")
        elif s_start:
            summary_start = s_start
            if s_crc and zlib.crc32(data[s_start : len(data) - 8 - 4]) != s_crc:
                rep.problems.append("summary CRC mismatch: the summary section is corrupt")
        else:
            rep.problems.append("no summary section (the file is not indexed)")

    # Data section.
    records, err = _walk(data, 8, summary_start if summary_start < len(data) else len(data))
    if err:
        rep.problems.append(f"data section: {err}")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    found_chunks: dict[int, tuple[int, int, int]] = {}  # offset -> (length, start, end)
    msgs: dict[int, list[tuple[int, int]]] = {}  # channel -> [(log_time, file order)]
    index_entries: dict[int, dict[int, set[int]]] = {}  # chunk offset -> channel -> offsets
    chunk_messages: dict[int, dict[int, set[int]]] = {}
    last_chunk = None
    seen_data_end = False
    crc_bad = 0
    order = 0
    for op, off, length in records:
        body = data[off + 9 : off + 9 + length]
        try:
            if op == OP_SCHEMA:
                sid, name, _, _ = _parse_schema(body)
                schemas[sid] = name
            elif op == OP_CHANNEL:
                cid, sid, topic, _ = _parse_channel(body)
                channels[cid] = (topic, sid)
            elif op == OP_CHUNK:
                last_chunk = off
                where = f"chunk at byte {off}"
                start, end, usize, ucrc, comp, recs = parse_chunk(data, off + 9, where)
                found_chunks[off] = (9 + length, start, end)
                try:
                    plain = decompress(comp, recs, usize, where)
                except LogFileError as e:
                    rep.problems.append(str(e))
                    continue
                if len(plain) != usize:
                    rep.problems.append(f"{where}: {len(plain)} bytes decompressed, header says {usize}")
                if ucrc and zlib.crc32(plain) != ucrc:
                    crc_bad += 1
                    rep.problems.append(f"{where}: CRC mismatch, its data is corrupt")
                    continue
                inner, ierr = _scan_chunk(plain)
                if ierr:
                    rep.problems.append(f"{where}: {ierr}")
                per: dict[int, set[int]] = {}
                for ch, lt, moff, _ in inner:
                    msgs.setdefault(ch, []).append((lt, order))
                    order += 1
                    per.setdefault(ch, set()).add(moff)
                    if not start <= lt <= end:
                        rep.problems.append(f"{where}: a message time lies outside the chunk's time range")
                        break
                chunk_messages[off] = per
                # Schemas and channels may also live inside chunks.
                pos = 0
                while pos + 9 <= len(plain):
                    iop, ilen = struct.unpack_from("<BQ", plain, pos)
                    if iop == OP_SCHEMA:
                        sid, name, _, _ = _parse_schema(plain[pos + 9 : pos + 9 + ilen])
                        schemas[sid] = name
                    elif iop == OP_CHANNEL:
                        cid, sid, topic, _ = _parse_channel(plain[pos + 9 : pos + 9 + ilen])
                        channels[cid] = (topic, sid)
                    pos += 9 + ilen
            elif op == OP_MESSAGE_INDEX and last_chunk is not None:
                cid, blen = struct.unpack_from("<HI", body, 0)
                pairs = np.frombuffer(body[6 : 6 + blen], dtype="<u8").reshape(-1, 2)
                index_entries.setdefault(last_chunk, {})[cid] = set(pairs[:, 1].tolist())
            elif op == OP_MESSAGE:
                ch, _, lt = struct.unpack_from("<HIQ", body, 0)
                msgs.setdefault(ch, []).append((lt, order))
                order += 1
            elif op == OP_ATTACHMENT:
                (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                if crc and zlib.crc32(body[:-4]) != crc:
                    rep.problems.append(f"attachment at byte {off}: CRC mismatch")
            elif op == OP_DATA_END:
                seen_data_end = True
                (dcrc,) = struct.unpack_from("<I", body, 0)
                if dcrc and zlib.crc32(data[:off]) != dcrc:
                    rep.problems.append("data section CRC mismatch: bytes before the summary are corrupt")
        except (struct.error, UnicodeDecodeError, ValueError) as e:
            rep.problems.append(f"record at byte {off} (opcode 0x{op:02x}) is malformed ({e})")
    if not seen_data_end and not err:
        rep.problems.append("no DataEnd record: the writer did not finish")
    rep.chunks = len(found_chunks)

    for coff, per in chunk_messages.items():
        if err and coff == last_chunk:
            continue  # the data section was cut after this chunk: its index may be cut too
        idx = index_entries.get(coff)
        if idx is None:
            if per:
                rep.warnings.append(f"chunk at byte {coff} has no message index")
            continue
        if {k: v for k, v in idx.items() if v} != per:
            rep.problems.append(f"chunk at byte {coff}: message index does not match the messages it holds")

    # Summary: statistics and chunk indexes against what was counted.
    if summary_start < len(data) and not any("summary CRC" in x for x in rep.problems):
        srecs, serr = _walk(data, summary_start, len(data) - 8 - 29)
        if serr:
            rep.problems.append(f"summary: {serr}")
        for op, off, length in srecs:
            body = data[off + 9 : off + 9 + length]
            try:
                if op == OP_STATISTICS:
                    (mcount,) = struct.unpack_from("<Q", body, 0)
                    (n_map,) = struct.unpack_from("<I", body, 42)
                    cmap = body[46 : 46 + n_map]
                    counts = {
                        struct.unpack_from("<H", cmap, i)[0]: struct.unpack_from("<Q", cmap, i + 2)[0]
                        for i in range(0, len(cmap), 10)
                    }
                    total = sum(len(v) for v in msgs.values())
                    if mcount != total:
                        rep.problems.append(f"statistics say {mcount} messages, the chunks hold {total}")
                    for cid, c in counts.items():
                        if c != len(msgs.get(cid, [])):
                            topic = channels.get(cid, (f"channel {cid}", 0))[0]
                            rep.problems.append(
                                f"statistics say {c} messages on {topic}, found {len(msgs.get(cid, []))}"
                            )
                elif op == OP_CHUNK_INDEX:
                    start, end, coff, clen = struct.unpack_from("<QQQQ", body, 0)
                    if coff not in found_chunks or found_chunks[coff][0] != clen:
                        rep.problems.append(f"chunk index points at byte {coff}, where no chunk of {clen} bytes lies")
                    elif found_chunks[coff][1:] != (start, end):
                        rep.problems.append(f"chunk index time range of the chunk at byte {coff} is wrong")
                elif op == OP_CHANNEL:
                    cid, sid, topic, _ = _parse_channel(body)
                    channels.setdefault(cid, (topic, sid))
                elif op == OP_SCHEMA:
                    sid, name, _, _ = _parse_schema(body)
                    schemas.setdefault(sid, name)
            except struct.error as e:
                rep.problems.append(f"summary record at byte {off} is malformed ({e})")

    # Per-topic health.
    all_t: list[int] = []
    for cid, items in sorted(msgs.items()):
        topic, sid = channels.get(cid, (f"<unknown channel {cid}>", 0))
        if topic.startswith("<unknown"):
            rep.problems.append(f"messages on channel {cid}, which no Channel record declares")
        t = np.array([lt for lt, _ in sorted(items, key=lambda x: x[1])], dtype=np.int64)
        all_t.extend((int(t.min()), int(t.max())))
        dt = np.diff(t)
        out_of_order = int((dt < 0).sum())
        ts = np.sort(t)
        dts = np.diff(ts)
        med = float(np.median(dts[dts > 0])) if (dts > 0).any() else 0.0
        gaps = int((dts > GAP_FACTOR * med).sum()) if med else 0
        rep.topics.append(
            TopicHealth(
                topic=topic,
                msgtype=schemas.get(sid, ""),
                count=int(t.size),
                first_ns=int(ts[0]),
                last_ns=int(ts[-1]),
                rate_hz=1e9 / med if med else 0.0,
                gaps=gaps,
                max_gap_s=float(dts.max()) / 1e9 if dts.size else 0.0,
                out_of_order=out_of_order,
            )
        )
        if out_of_order:
            rep.warnings.append(f"{topic}: {out_of_order} messages out of log-time order")
        if gaps:
            rep.warnings.append(
                f"{topic}: {gaps} gaps longer than {GAP_FACTOR:g} periods (largest {rep.topics[-1].max_gap_s:.3f} s)"
            )
    rep.messages = sum(tp.count for tp in rep.topics)
    if all_t:
        rep.start_ns, rep.end_ns = min(all_t), max(all_t)
    if crc_bad:
        rep.problems.append(f"{crc_bad} chunks fail their CRC; 'workbench recover' keeps the sound ones")
    rep.ok = not rep.problems
    return rep


# ============================================================================== recovery


@dataclass
class RecoveryReport:
    source: str
    output: str
    saved: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int | None] = field(default_factory=dict)  # None: unknown (summary gone)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def total_saved(self) -> int:
        return sum(self.saved.values())


def _partial_zstd(data: bytes) -> bytes:
    """Decompress as much of a cut zstd frame as its bytes allow."""
    dobj = zstandard.ZstdDecompressor().decompressobj()
    out = bytearray()
    step = 1 << 16
    try:
        for i in range(0, len(data), step):
            out += dobj.decompress(data[i : i + step])
    except zstandard.ZstdError:
        pass
    return bytes(out)


_CHUNK_SIG = b"\x04\x00\x00\x00zstd"  # compression name inside a zstd chunk header


def recover(src: str | Path, dst: str | Path) -> RecoveryReport:
    """Salvage every sound message of ``src`` into a new, fully indexed file at ``dst``."""
    sp, dp = Path(src), Path(dst)
    data = _read(sp)
    if not data:
        raise LogFileError(f"{sp}: empty file, nothing to recover")
    if data[:8] != MAGIC:
        raise LogFileError(f"{sp}: not an MCAP file (bad magic bytes at offset 0), nothing to recover")
    rep = RecoveryReport(str(sp), str(dp))
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: dict[int, tuple[str, int]] = {}
    saved: dict[int, list[tuple[int, bytes]]] = {}
    lost_known: dict[int, int] = {}
    metadata: list[tuple[str, dict[str, str]]] = []
    attachments: list[tuple[str, str, bytes, int]] = []

    def take_inner(plain: bytes, torn: bool, where: str) -> None:
        pos, n = 0, len(plain)
        kept = dropped = 0
        while pos + 9 <= n:
            op, length = struct.unpack_from("<BQ", plain, pos)
            if pos + 9 + length > n:
                break
            body = plain[pos + 9 : pos + 9 + length]
            if op == OP_SCHEMA:
                sid, name, enc, sdata = _parse_schema(body)
                schemas[sid] = (name, enc, sdata)
            elif op == OP_CHANNEL:
                cid, sid, topic, _ = _parse_channel(body)
                channels[cid] = (topic, sid)
            elif op == OP_MESSAGE and length >= 22:
                ch, _, lt = struct.unpack_from("<HIQ", body, 0)
                payload = body[22:]
                if torn:
                    # No CRC covers a torn chunk: keep a message only if it decodes as its type.
                    sid = channels.get(ch, ("", 0))[1]
                    name = schemas.get(sid, ("", "", b""))[0]
                    try:
                        cdr.decode(name, payload)
                    except Exception:
                        dropped += 1
                        pos += 9 + length
                        continue
                saved.setdefault(ch, []).append((lt, payload))
                kept += 1
            pos += 9 + length
        if torn:
            rep.notes.append(
                f"{where}: torn chunk, {kept} messages decoded from its surviving bytes, {dropped} rejected"
            )

    pos = 8
    end = len(data)
    while pos < end:
        if pos + 9 > end:
            rep.notes.append(f"file ends inside a record header at byte {pos}")
            break
        op, length = struct.unpack_from("<BQ", data, pos)
        body_end = pos + 9 + length
        if op == OP_CHUNK:
            where = f"chunk at byte {pos}"
            if body_end > end or length < 40:
                # Torn: decode what the cut zstd frame still yields.
                try:
                    (clen,) = struct.unpack_from("<I", data, pos + 9 + 28)
                    comp = data[pos + 9 + 32 : pos + 9 + 32 + clen]
                    rstart = pos + 9 + 40 + clen
                    if comp == b"zstd":
                        take_inner(_partial_zstd(data[rstart:end]), True, where)
                    elif comp == b"":
                        take_inner(data[rstart:end], True, where)
                except struct.error:
                    rep.notes.append(f"{where}: cut inside its header, nothing to decode")
                break
            try:
                _, _, usize, ucrc, comp_s, recs = parse_chunk(data, pos + 9, where)
                plain = decompress(comp_s, recs, usize, where)
                if ucrc and zlib.crc32(plain) != ucrc:
                    raise LogFileError(f"{where}: CRC mismatch")
                take_inner(plain, False, where)
            except LogFileError as e:
                rep.notes.append(f"{e}; its messages are dropped")
                # Count what its message indexes say was there.
                q = body_end
                while q + 15 <= end and data[q] == OP_MESSAGE_INDEX:
                    (ilen,) = struct.unpack_from("<Q", data, q + 1)
                    cid, blen = struct.unpack_from("<HI", data, q + 9)
                    lost_known[cid] = lost_known.get(cid, 0) + blen // 16
                    q += 9 + ilen
            pos = body_end
            continue
        if body_end > end or op == 0 or op > 0x0F:
            # Damaged bytes: look for the next chunk that parses and passes its CRC.
            nxt = data.find(_CHUNK_SIG, pos + 1)
            resynced = False
            while nxt != -1:
                cand = nxt - 37
                if cand > pos and data[cand] == OP_CHUNK:
                    (clen2,) = struct.unpack_from("<Q", data, cand + 1)
                    if cand + 9 + clen2 <= end:
                        rep.notes.append(f"damaged bytes at {pos}..{cand}: resumed at the next sound chunk")
                        pos = cand
                        resynced = True
                        break
                nxt = data.find(_CHUNK_SIG, nxt + 1)
            if not resynced:
                rep.notes.append(f"record at byte {pos} runs past the end of the file: stopped there")
                break
            continue
        body = data[pos + 9 : body_end]
        try:
            if op == OP_SCHEMA:
                sid, name, enc, sdata = _parse_schema(body)
                schemas[sid] = (name, enc, sdata)
            elif op == OP_CHANNEL:
                cid, sid, topic, _ = _parse_channel(body)
                channels[cid] = (topic, sid)
            elif op == OP_MESSAGE and length >= 22:
                ch, _, lt = struct.unpack_from("<HIQ", body, 0)
                saved.setdefault(ch, []).append((lt, body[22:]))
            elif op == OP_METADATA:
                name, q = _str(body, 0)
                (mlen,) = struct.unpack_from("<I", body, q)
                q += 4
                stop = q + mlen
                meta: dict[str, str] = {}
                while q < stop:
                    k, q = _str(body, q)
                    v, q = _str(body, q)
                    meta[k] = v
                metadata.append((name, meta))
            elif op == OP_ATTACHMENT:
                (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                if crc and zlib.crc32(body[:-4]) != crc:
                    rep.notes.append(f"attachment at byte {pos} fails its CRC: dropped")
                else:
                    log_time, _create = struct.unpack_from("<QQ", body, 0)
                    name, q = _str(body, 16)
                    media, q = _str(body, q)
                    (dlen,) = struct.unpack_from("<Q", body, q)
                    attachments.append((name, media, body[q + 8 : q + 8 + dlen], log_time))
            elif op == OP_DATA_END:
                break
        except (struct.error, UnicodeDecodeError) as e:
            rep.notes.append(f"record at byte {pos} (opcode 0x{op:02x}) is malformed ({e}): dropped")
        pos = body_end

    # Expected counts, where a sound summary survives.
    expected: dict[int, int] | None = None
    if len(data) >= 8 + 29 + 8 and data[-8:] == MAGIC:
        try:
            op, _, s_start, _, s_crc = struct.unpack_from("<BQQQI", data, len(data) - 8 - 29)
            if op == OP_FOOTER and s_start and (not s_crc or zlib.crc32(data[s_start : len(data) - 12]) == s_crc):
                srecs, _ = _walk(data, s_start, len(data) - 8 - 29)
                for sop, soff, _slen in srecs:
                    sbody = data[soff + 9 : soff + 9 + _slen]
                    if sop == OP_STATISTICS:
                        (n_map,) = struct.unpack_from("<I", sbody, 42)
                        pairs = sbody[46 : 46 + n_map]
                        expected = {
                            struct.unpack_from("<H", pairs, i)[0]: struct.unpack_from("<Q", pairs, i + 2)[0]
                            for i in range(0, len(pairs), 10)
                        }
                    elif sop == OP_CHANNEL:
                        cid, sid, topic, _ = _parse_channel(sbody)
                        channels.setdefault(cid, (topic, sid))
                    elif sop == OP_SCHEMA:
                        sid, name, enc, sdata = _parse_schema(sbody)
                        schemas.setdefault(sid, (name, enc, sdata))
        except struct.error:
            expected = None
    if expected is None:
        rep.notes.append("no sound summary: messages lost after the cut cannot be counted")

    writer = LogWriter(dp)
    try:
        for cid in sorted(set(channels) | set(saved) | set(expected or {})):
            topic, sid = channels.get(cid, (f"/unknown/channel_{cid}", 0))
            name, _enc, sdata = schemas.get(sid, ("", "", b""))
            items = sorted(saved.get(cid, []), key=lambda x: x[0])
            rep.saved[topic] = len(items)
            if expected is not None:
                rep.lost[topic] = max(0, expected.get(cid, 0) - len(items))
            else:
                rep.lost[topic] = lost_known.get(cid) if cid in lost_known else None
            if not items:
                continue
            writer.add_raw_topic(topic, name, sdata)
            writer.write_raw(topic, np.array([t for t, _ in items], dtype=np.int64), [p for _, p in items])
        for name, meta in metadata:
            writer.add_metadata(name, meta)
        for name, media, adata, at in attachments:
            writer.add_attachment(name, adata, media, at)
        writer.add_metadata(
            "recovery",
            {
                "source_file": sp.name,
                "saved": json.dumps(rep.saved, sort_keys=True),
                "lost": json.dumps(rep.lost, sort_keys=True),
            },
        )
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return rep
