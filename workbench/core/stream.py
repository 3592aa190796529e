"""An MCAP file written as messages arrive: chunks closed at least every second, a summary at the end.

``StreamWriter`` writes the header at once, a channel (and its schema) when a topic first
appears, and every ``flush_s`` seconds (or ``chunk_size`` bytes) one chunk of what arrived, with
its message indexes; each chunk is flushed to the file and synced. The file grows under a
temporary name (``RUN.mcap.part``); ``close`` writes attachments, metadata, the data-end CRC, the
full summary and the footer, and renames it to ``RUN.mcap``. After SIGKILL or power loss the
``.part`` file holds every chunk written so far, and ``workbench recover RUN.mcap.part OUT.mcap``
restores all of them: at most the last ``flush_s`` seconds are lost.

Messages are given by flat field names (as ``LogWriter.write``) and encoded per topic in one
batch at each flush (``cdr.encode_columns``).
"""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path
from typing import IO, Any

import numpy as np

from workbench.core import cdr
from workbench.core.cdr import schema_text
from workbench.core.contract import TOPIC_BY_NAME
from workbench.core.errors import ContractError, LogFileError
from workbench.core.frames import qos_profile
from workbench.core.logfile import LIBRARY, MAGIC, ZSTD_LEVEL, build_chunk, write_tail
from workbench.core.records import Channel, ChunkIndex, Header, Op, Schema, crc32

PART = ".part"


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return bool(a == b)
    return len(a) == len(b) and all(x == y for x, y in zip(a, b, strict=True))


class StreamWriter:
    def __init__(
        self, path: str | Path, *, flush_s: float = 1.0, chunk_size: int = 256 * 1024, compression: str = "zstd"
    ) -> None:
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + PART)
        self.flush_s = flush_s
        self.chunk_size = chunk_size
        self.compression = compression
        self._f: IO[bytes] = open(self.part, "wb")  # noqa: SIM115 - held open while recording
        self._pos = 0
        self._crc = 0
        self._schemas: dict[str, int] = {}
        self._schema_records: list[Schema] = []
        self._channels: dict[str, Channel] = {}
        self._msgtypes: dict[str, str] = {}
        self._counts: dict[int, int] = {}
        self._seq: dict[int, int] = {}
        self._pending: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
        self._pending_bytes = 0
        self._chunks: list[ChunkIndex] = []
        self._span = [0, 0]
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._attachments: list[tuple[str, str, bytes, int, int]] = []
        self._last_flush = time.monotonic()
        self._emit(MAGIC)
        self._emit(Header(profile="ros2", library=LIBRARY).encode())
        self.closed = False

    def _emit(self, data: bytes) -> None:
        self._crc = crc32(data, self._crc)
        self._f.write(data)
        self._pos += len(data)

    def add_topic(self, topic: str, msgtype: str | None = None) -> None:
        if topic in self._channels:
            return
        if msgtype is None:
            if topic not in TOPIC_BY_NAME:
                raise ContractError(f"{topic} is not a contract topic; give its message type")
            msgtype = TOPIC_BY_NAME[topic].msgtype
        if msgtype not in self._schemas:
            sid = len(self._schemas) + 1
            self._schemas[msgtype] = sid
            rec = Schema(sid, msgtype, "ros2msg", schema_text(msgtype).encode())
            self._schema_records.append(rec)
            self._emit(rec.encode())
        cid = len(self._channels) + 1
        ch = Channel(cid, self._schemas[msgtype], topic, "cdr", {"offered_qos_profiles": qos_profile(topic)})
        self._channels[topic] = ch
        self._msgtypes[topic] = msgtype
        self._counts[cid] = 0
        self._seq[cid] = 0
        self._emit(ch.encode())

    def write(self, topic: str, log_time: int, message: dict[str, Any], publish_time: int | None = None) -> None:
        """Queue one message; it reaches the file with the next chunk (within ``flush_s``)."""
        if self.closed:
            raise LogFileError(f"{self.path}: the recording is closed")
        self.add_topic(topic)
        self._pending.setdefault(topic, []).append(
            (int(log_time), int(log_time if publish_time is None else publish_time), message)
        )
        self._pending_bytes += 64 + 8 * len(message)
        if self._pending_bytes >= self.chunk_size or time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def due(self) -> bool:
        return bool(self._pending) and time.monotonic() - self._last_flush >= self.flush_s

    def flush(self) -> int:
        """Write what arrived as one chunk (synced to disk); returns the messages written."""
        self._last_flush = time.monotonic()
        if not self._pending:
            return 0
        parts: list[bytes] = []
        lts: list[np.ndarray] = []
        chans: list[np.ndarray] = []
        for topic, rows in self._pending.items():
            ch = self._channels[topic]
            msgtype = self._msgtypes[topic]
            keys = sorted({k for _, _, m in rows for k in m})
            cols: dict[str, Any] = {}
            for k in keys:
                values: list[Any] = [m.get(k) for _, _, m in rows]
                if any(v is None for v in values):
                    raise ContractError(f"{topic}: field {k!r} is missing in some messages")
                first = values[0]
                if isinstance(first, str | list | tuple | np.ndarray):
                    same = all(v is first or _equal(v, first) for v in values)
                    if same:  # a constant (frame ids, joint names): broadcast by the encoder
                        cols[k] = list(first) if not isinstance(first, str) else first
                    elif isinstance(first, str):
                        cols[k] = np.array(values, dtype=object)
                    elif len({len(v) for v in values}) > 1 or any(isinstance(x, str) for x in first):
                        obj = np.empty(len(values), dtype=object)
                        obj[:] = [list(v) for v in values]
                        cols[k] = obj
                    else:
                        cols[k] = np.array(values, dtype=np.float64)
                else:
                    cols[k] = np.array(values)
            payload = cdr.encode_columns(msgtype, len(rows), cols)
            datas = list(payload) if isinstance(payload, list) else [bytes(r) for r in payload]
            for (t_log, t_pub, _), data in zip(rows, datas, strict=True):
                seq = self._seq[ch.id]
                self._seq[ch.id] = seq + 1
                parts.append(
                    struct.pack("<BQHIQQ", Op.MESSAGE, 22 + len(data), ch.id, seq & 0xFFFFFFFF, t_log, t_pub) + data
                )
            n = len(rows)
            lts.append(np.array([r[0] for r in rows], dtype=np.int64))
            chans.append(np.full(n, ch.id, dtype=np.uint16))
            self._counts[ch.id] += n
        lt = np.concatenate(lts)
        chan = np.concatenate(chans)
        length = np.array([len(p) for p in parts], dtype=np.int64)
        order = np.argsort(lt, kind="stable")
        lt, chan, length = lt[order], chan[order], length[order]
        data = b"".join(parts[i] for i in order.tolist())
        rel = np.concatenate([[0], np.cumsum(length)[:-1]])
        chunk, index_bytes, ci = build_chunk(data, lt, rel, chan, self.compression, ZSTD_LEVEL, self._pos)
        self._emit(chunk)
        self._emit(index_bytes)
        self._f.flush()
        os.fsync(self._f.fileno())
        self._chunks.append(ci)
        lo, hi = int(lt[0]), int(lt[-1])
        self._span = [lo if not self._chunks[:-1] else min(self._span[0], lo), max(self._span[1], hi)]
        written = len(parts)
        self._pending = {}
        self._pending_bytes = 0
        return written

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._metadata.append((name, {str(k): str(v) for k, v in data.items()}))

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/json", log_time: int = 0) -> None:
        self._attachments.append((name, media_type, data, log_time, log_time))

    def counts(self) -> dict[str, int]:
        return {t: self._counts[ch.id] for t, ch in self._channels.items()}

    def close(self) -> Path:
        """Flush, write the tail and the summary, and rename the file to its final name."""
        if self.closed:
            return self.path
        self.flush()
        write_tail(
            self._f,
            self._pos,
            self._crc,
            self._schema_records,
            list(self._channels.values()),
            dict(self._counts),
            (self._span[0], self._span[1]),
            self._chunks,
            self._attachments,
            self._metadata,
        )
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        os.replace(self.part, self.path)
        self.closed = True
        return self.path

    def abort(self) -> None:
        """Stop without a summary, leaving the ``.part`` file for ``workbench recover``."""
        if not self.closed:
            self.flush()
            self._f.close()
            self.closed = True
