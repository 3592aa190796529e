"""WitMotion serial IMU streams (WT901 family): 0x55-framed 11-byte packets with a checksum.

Packets: 0x50 time (YY MM DD hh mm ss ms_lo ms_hi), 0x51 acceleration (+-16 g), 0x52 angular
rate (+-2000 deg/s), 0x53 angle (+-180 deg), each three int16 LE then two more bytes, then the
checksum (sum of the first ten bytes, mod 256). A sample is the 0x51, 0x52 and 0x53 packets
between two 0x51s; its time is that of the last 0x50 packet, or a fixed period when the stream
has no time packets. A packet with a bad checksum makes its sample quarantined (never a crash);
bytes that are not packets are skipped and counted.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from ingest.base import IngestError, Source, file_bytes
from ingest.mapping import Mapping, to_base_link
from ingest.select import mount_and_orient
from workbench.core import cdr
from workbench.core.rotations import quat_from_euler

NAME = "witmotion"
PACKET = 11
ACC_SCALE = 16.0 / 32768.0  # g per count
GYRO_SCALE = 2000.0 / 32768.0  # deg/s per count
ANGLE_SCALE = 180.0 / 32768.0  # deg per count
G = 9.80665


@dataclass(frozen=True)
class Frame:
    """What the byte stream holds at ``offset``: a packet (``values`` set), a packet that fails
    its checksum or names no known kind (``why``), a run of bytes outside packets, or a packet
    cut by the end of a capture."""

    offset: int
    length: int
    kind: int | None = None
    values: tuple[int, ...] | None = None
    why: str = ""  # "" | "checksum" | "kind" | "outside" | "truncated"


def frames(buf: bytes | bytearray, final: bool = True) -> Iterator[Frame]:
    """The one WitMotion framer (ingest and ``workbench live`` both read through it): the frames
    of ``buf``, one after another from byte 0 (the last one's end is how many bytes they cover).
    A bad packet costs one byte (the stream resynchronises on the next 0x55). With ``final``
    False (a live stream) the bytes after the last whole frame are left for the next call; with
    ``final`` a cut last packet is a ``truncated`` frame."""
    i, n = 0, len(buf)
    while i < n:
        if buf[i] != 0x55:
            j = buf.find(b"\x55", i + 1)
            j = n if j < 0 else j
            if not final and n - i < PACKET:
                return
            yield Frame(i, j - i, why="outside")
            i = j
            continue
        if n - i < PACKET:
            if final:
                yield Frame(i, n - i, why="truncated")
            return
        pkt = bytes(buf[i : i + PACKET])
        kind = pkt[1]
        if not 0x50 <= kind <= 0x5A:
            yield Frame(i, 1, kind, why="kind")
            i += 1
        elif sum(pkt[:10]) & 0xFF != pkt[10]:
            yield Frame(i, 1, kind, why="checksum")
            i += 1
        else:
            yield Frame(i, PACKET, kind, struct.unpack("<hhhh", pkt[2:10]))
            i += PACKET


def packet_time_ns(frame_bytes: bytes) -> int | None:
    """The device time of a 0x50 packet (YY MM DD hh mm ss ms_lo ms_hi), ns (None: not a date)."""
    yy, mo, dd, hh, mi, ss = frame_bytes[2:8]
    ms = frame_bytes[8] | (frame_bytes[9] << 8)
    try:
        return int(datetime(2000 + yy, mo, dd, hh, mi, ss, tzinfo=UTC).timestamp()) * 1_000_000_000 + ms * 1_000_000
    except ValueError:
        return None


def sniff(head: bytes) -> bool:
    """At least three checksummed packets in the first bytes."""
    good = 0
    for f in frames(head, final=False):
        good += f.values is not None
        if good >= 3:
            return True
    return False


def _packet(kind: int, values: tuple[int, ...]) -> bytes:
    body = bytes([0x55, kind]) + struct.pack("<hhhh", *values)
    return body + bytes([sum(body) & 0xFF])


def encode(t_ns: np.ndarray, acc_ms2: np.ndarray, gyro_rads: np.ndarray, angle_rad: np.ndarray) -> bytes:
    """A WitMotion byte stream for samples at ``t_ns`` (for synthetic logs and tests)."""
    out = bytearray()
    for i in range(t_ns.size):
        a = np.clip(np.round(acc_ms2[i] / G / ACC_SCALE), -32768, 32767).astype(int)
        w = np.clip(np.round(np.degrees(gyro_rads[i]) / GYRO_SCALE), -32768, 32767).astype(int)
        e = np.clip(np.round(np.degrees(angle_rad[i]) / ANGLE_SCALE), -32768, 32767).astype(int)
        out += _packet(0x51, (int(a[0]), int(a[1]), int(a[2]), 2500))
        out += _packet(0x52, (int(w[0]), int(w[1]), int(w[2]), 2500))
        out += _packet(0x53, (int(e[0]), int(e[1]), int(e[2]), 0))
        dt = datetime.fromtimestamp(int(t_ns[i]) // 1_000_000_000, tz=UTC)
        ms = (int(t_ns[i]) // 1_000_000) % 1000
        body = bytes([0x55, 0x50, dt.year % 100, dt.month, dt.day, dt.hour, dt.minute, dt.second, ms & 0xFF, ms >> 8])
        out += body + bytes([sum(body) & 0xFF])
    return bytes(out)


@dataclass
class _Scan:
    """A capture's samples (the 0x51, 0x52, 0x53 packets between two 0x51s), each with the
    reason it cannot be trusted ("" if it can) and the time of the 0x50 packet before it."""

    samples: list[dict[int, tuple[int, ...]]] = field(default_factory=list)
    bad: list[str] = field(default_factory=list)
    times: list[int | None] = field(default_factory=list)
    others: list[tuple[int | None, int, tuple[int, ...]]] = field(default_factory=list)  # (time, kind, values)
    skipped: int = 0  # bytes outside valid packets

    def close(self, cur: dict[int, tuple[int, ...]] | None, why: str, t: int | None) -> None:
        if cur is not None:
            self.samples.append(cur)
            self.bad.append(why)
            self.times.append(t)


def _scan(data: bytes, src: Source) -> _Scan:
    """Walk the frames of a whole capture into samples, counting the damage on ``src``."""
    out, n = _Scan(), len(data)
    current_time: int | None = None
    skip_from: int | None = None  # start of the current run of bytes outside packets
    cur: dict[int, tuple[int, ...]] | None = None
    cur_bad = ""
    for f in frames(data):
        kind, i = f.kind, f.offset
        if f.why == "truncated":
            src.damage.truncated = f"the capture ends inside a packet at byte {i} ({n - i} of its {PACKET} bytes)"
            break
        if f.values is None:
            # A corrupt packet: its sample cannot be trusted (the framer resynchronises on the next 0x55)
            if f.why == "checksum" and kind in (0x51, 0x52, 0x53):
                if kind == 0x51 or cur is None:
                    out.close(cur, cur_bad, current_time)
                    cur, cur_bad = {}, f"bad checksum in 0x{kind:02x} packet@{i}"
                elif not cur_bad:
                    cur_bad = f"bad checksum in 0x{kind:02x} packet@{i}"
            skip_from = i if skip_from is None else skip_from
            out.skipped += f.length
            continue
        if skip_from is not None:
            src.damage.skip(skip_from, i, "bytes outside valid packets")
            skip_from = None
        src.damage.records_scanned += 1
        if kind == 0x50:
            current_time = packet_time_ns(data[i : i + PACKET])
        elif kind == 0x51:
            out.close(cur, cur_bad, current_time)
            cur, cur_bad = {0x51: f.values}, ""
        elif kind in (0x52, 0x53) and cur is not None:
            cur[kind] = f.values
        elif kind is not None and kind > 0x53:
            out.others.append((current_time, kind, f.values))
    if skip_from is not None:
        src.damage.skip(skip_from, n, "bytes outside valid packets")
    src.damage.bytes_total = src.damage.bytes_scanned = n
    for rng in src.damage.skipped:
        rng["estimated_records"] = rng["bytes"] // (4 * PACKET)  # a sample is four packets
    src.damage.records_lost_estimated = sum(r["estimated_records"] for r in src.damage.skipped)
    src.damage.estimate_basis = "skipped bytes / 44 bytes per sample (four packets)"
    out.close(cur, cur_bad, current_time)
    return out


def _imu_columns(scan: _Scan, have_time: bool, src: Source) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The trusted samples in SI units (which ones, and their /imu columns less the times); the
    others quarantined on ``src`` with their reason."""
    n = len(scan.samples)
    keep = np.zeros(n, dtype=bool)
    acc, gyro, ang = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for k, s in enumerate(scan.samples):
        if scan.bad[k]:
            reason, _, byte = scan.bad[k].partition("@")
            src.reject("/imu", f"sample {k} (byte {byte})", reason)
        elif not all(p in s for p in (0x51, 0x52, 0x53)):
            src.reject("/imu", f"sample {k}", "incomplete sample (missing packets)")
        elif have_time and scan.times[k] is None:
            src.reject("/imu", f"sample {k}", "no valid time packet before it")
        else:
            keep[k] = True
            acc[k] = np.array(s[0x51][:3]) * ACC_SCALE * G
            gyro[k] = np.radians(np.array(s[0x52][:3]) * GYRO_SCALE)
            ang[k] = np.radians(np.array(s[0x53][:3]) * ANGLE_SCALE)
    q = quat_from_euler(ang[keep, 0], ang[keep, 1], ang[keep, 2])
    cols = {
        "orientation.x": q[:, 0],
        "orientation.y": q[:, 1],
        "orientation.z": q[:, 2],
        "orientation.w": q[:, 3],
        "angular_velocity.x": gyro[keep, 0],
        "angular_velocity.y": gyro[keep, 1],
        "angular_velocity.z": gyro[keep, 2],
        "linear_acceleration.x": acc[keep, 0],
        "linear_acceleration.y": acc[keep, 1],
        "linear_acceleration.z": acc[keep, 2],
    }
    return keep, cols


def read(path: Path, mapping: Mapping | None, opts: Any = None) -> Source:
    data = file_bytes(path)
    src = Source(path, NAME, clock="witmotion 0x50 time")
    period_ns = round((mapping.period_s if mapping and mapping.period_s else 0.01) * 1e9)
    scan = _scan(data, src)
    if not scan.samples:
        raise IngestError(f"{path}: no WitMotion packets found (is this a WitMotion capture?)")
    # Times: the device clock (the 0x50 packet that closes each sample), else a fixed period.
    have_time = any(x is not None for x in scan.times)
    t = np.array(
        [x if (have_time and x is not None) else k * period_ns for k, x in enumerate(scan.times)], dtype=np.int64
    )
    if not have_time:
        src.clock = "fixed period"
    keep, imu = _imu_columns(scan, have_time, src)
    if scan.skipped:
        src.notes.append(f"{scan.skipped} bytes outside valid packets were skipped")
    cols = {"log_time": t[keep], "header.stamp": t[keep], **imu}
    convention = mapping.convention if mapping else "flu"
    rotation = mapping.rotation_deg if mapping else (0.0, 0.0, 0.0)
    if keep.any():
        to_base_link(cols, convention, rotation, str(path))
    src.add("/imu", cols, read=len(scan.samples), source="packets 0x51 (acceleration), 0x52 (rate), 0x53 (angle)")
    if scan.others:
        _keep_others(src, scan.others, t[0] if t.size else 0, period_ns)
    stream = src.streams["/imu"]
    if stream.n:
        mount_and_orient(src, stream.columns, opts)
    return src


def _keep_others(src: Source, others: list[tuple[int | None, int, tuple[int, ...]]], t0: int, period_ns: int) -> None:
    """Packets of the kinds the IMU does not use (magnetometer, pressure, GPS, quaternion, ...),
    as they are: kind and the four int16 values, at the time of the last 0x50 packet."""
    cdr.define("witmotion_msgs/msg/Packet", [("uint8", "kind"), ("int16[4]", "values")])
    t = np.array([x if x is not None else t0 + k * period_ns for k, (x, _, _) in enumerate(others)], dtype=np.int64)
    kind = np.array([k for _, k, _ in others], dtype=np.uint8)
    cols = {"log_time": t, "kind": kind, "values": np.array([v for _, _, v in others], dtype=np.int16)}
    kinds = ", ".join(f"0x{k:02x}" for k in sorted(set(kind.tolist())))
    src.add(
        "/witmotion/packets",
        cols,
        read=len(others),
        msgtype="witmotion_msgs/msg/Packet",
        source=f"packets of kinds {kinds}",
        kind="source",
        time_base=src.clock,
    )
