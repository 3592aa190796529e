"""Live sources: MAVLink over UDP or serial, a WitMotion serial IMU, the simulator, a replayed log.

A source's ``poll(timeout_s)`` returns the packets that arrived: each with its receive time
(this machine's clock, ns), the vehicle's own time where the packet carries one (boot clock),
and either a contract message, nothing (a message type the workbench does not map, counted by
name), or an error (a malformed packet: bad checksum, broken framing), which the recording
quarantines with its reason.

Specs (``workbench live --source``):
- ``mavlink:udp:HOST:PORT``: listen for MAVLink datagrams on HOST:PORT (what a ground station's
  "UDP out" or ArduPilot's ``SERIALn_PROTOCOL=2`` over a radio bridge sends);
- ``mavlink:serial:DEV:BAUD``: a telemetry radio or USB port (pyserial);
- ``witmotion:DEV:BAUD``: a WitMotion WT901-family IMU on a serial port (pyserial), its packets
  checked as ``ingest/witmotion.py`` checks them (axes taken as base_link's);
- ``sim:PRESET[@SPEED]``: run 0 of a preset on the physics prototype, streamed in real time
  (or SPEED times faster);
- ``replay:RUN.mcap[@SPEED]``: a recorded run played as a live stream.
"""

from __future__ import annotations

import json
import math
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ingest import witmotion
from ingest.simrun import write_sim_run
from workbench.core.config import Config
from workbench.core.contract import TOPIC_BY_NAME
from workbench.core.errors import WorkbenchError
from workbench.core.logfile import LogReader
from workbench.core.rotations import quat_from_euler
from workbench.live.mavlink import LiveMap, Mapper


class LiveError(WorkbenchError):
    """A live source cannot be opened as asked."""


@dataclass
class Packet:
    recv_ns: int
    boot_ns: int | None  # the vehicle's clock, where the packet has one
    kind: str  # what it was: a MAVLink message name, "witmotion", a topic for replays
    topic: str | None = None
    message: dict[str, Any] | None = None
    error: str | None = None  # a malformed packet: why


class Source:
    name = "source"
    scenario: dict[str, Any] | None = None  # the simulator's scenario (terrain, obstacles), where known

    def poll(self, timeout_s: float) -> list[Packet]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        pass

    def unmapped(self) -> dict[str, int]:
        return {}


class MavlinkSource(Source):
    """MAVLink 1/2 from a UDP socket or a serial port, parsed by pymavlink (robust mode)."""

    def __init__(
        self,
        cfg: Config,
        udp: tuple[str, int] | None = None,
        serial: tuple[str, int] | None = None,
        live: LiveMap | None = None,
    ) -> None:
        try:
            from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: PLC0415
        except ImportError:
            raise LiveError("a MAVLink source needs pymavlink: pip install pymavlink") from None
        self._mav = mav
        self.parser = self._new_parser()
        self.mapper = Mapper(cfg, live or LiveMap())
        self.sock: socket.socket | None = None
        self.port: Any = None
        if udp is not None:
            self.name = f"mavlink:udp:{udp[0]}:{udp[1]}"
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            try:
                self.sock.bind(udp)
            except OSError as err:
                raise LiveError(
                    f" {self.name}: cannot listen there ({err.strerror}); choose another port", param="source"
                ) from None
        elif serial is not None:
            self.name = f"mavlink:serial:{serial[0]}:{serial[1]}"
            self.port = _open_serial(*serial)
        self.datagrams = 0

    def _read(self, timeout_s: float) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        if self.sock is not None:
            self.sock.settimeout(timeout_s)
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return out
            out.append((time.time_ns(), data))
            self.sock.setblocking(False)
            try:  # everything else already waiting, without blocking
                while len(out) < 256:
                    out.append((time.time_ns(), self.sock.recv(65536)))
            except (BlockingIOError, InterruptedError):
                pass
            self.datagrams += len(out)
        elif self.port is not None:
            self.port.timeout = timeout_s
            data = self.port.read(max(1, self.port.in_waiting or 1))
            if data:
                out.append((time.time_ns(), data))
        return out

    def _new_parser(self) -> Any:
        parser = self._mav.MAVLink(None)
        parser.robust_parsing = True
        return parser

    def poll(self, timeout_s: float) -> list[Packet]:
        packets: list[Packet] = []
        for recv, data in self._read(timeout_s):
            if self.sock is not None:
                # UDP: a datagram holds whole packets; a parser of its own, so that one bad datagram
                # (truncated, garbage claiming a length) costs only itself (~6 us a datagram)
                self.parser = self._new_parser()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception as err:
                packets.append(Packet(recv, None, "BAD_DATA", error=f"malformed MAVLink ({type(err).__name__})"))
                self.parser = self._new_parser()
                continue
            if self.sock is not None and self.parser.buf_len() > 0:
                packets.append(
                    Packet(
                        recv,
                        None,
                        "BAD_DATA",
                        error=f"malformed MAVLink (a truncated packet, {self.parser.buf_len()} bytes at a datagram's end)",
                    )
                )
            for msg in msgs:
                kind = msg.get_type()
                if kind.startswith("UNKNOWN_"):  # an id this dialect lacks: its CRC cannot be checked
                    packets.append(
                        Packet(recv, None, "BAD_DATA", error=f"unknown message id ({kind}), checksum not checkable")
                    )
                    continue
                if kind == "BAD_DATA":
                    reason = getattr(msg, "reason", "bad data")
                    packets.append(
                        Packet(
                            recv, None, "BAD_DATA", error=f"malformed MAVLink ({reason}, {len(msg.get_msgbuf())} bytes)"
                        )
                    )
                    continue
                bad = self.mapper.check(msg)
                if bad is not None:
                    packets.append(Packet(recv, None, kind, error=f"invalid values ({bad})"))
                    continue
                boot = self.mapper.boot_ns(msg)
                converted = self.mapper.convert(msg)
                if not converted:
                    packets.append(Packet(recv, boot, kind))
                for topic, m in converted:
                    packets.append(Packet(recv, boot, kind, topic, m))
        return packets

    def unmapped(self) -> dict[str, int]:
        return dict(self.mapper.unmapped)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        if self.port is not None:
            self.port.close()


def _open_serial(dev: str, baud: int) -> Any:
    try:
        import serial  # noqa: PLC0415
    except ImportError:
        raise LiveError("a serial source needs pyserial: pip install pyserial") from None
    try:
        return serial.Serial(dev, baud, timeout=0.05)
    except (OSError, ValueError) as err:
        raise LiveError(f"{dev}: cannot open the serial port ({err}); check the device and --source baud") from None


class WitmotionSource(Source):
    """A WitMotion serial IMU: 0x51/0x52/0x53 packets checked by their checksums."""

    def __init__(self, dev: str, baud: int, port: Any = None) -> None:
        self.w = witmotion
        self.name = f"witmotion:{dev}:{baud}"
        self.port = port if port is not None else _open_serial(dev, baud)
        self.buf = bytearray()
        self.cur: dict[int, tuple[int, ...]] = {}

    def feed(self, data: bytes, recv: int) -> list[Packet]:
        w, out = self.w, []
        self.buf += data
        used = 0  # the frames run on from byte 0: the last one's end is what they cover
        for f in w.frames(self.buf, final=False):
            used = f.offset + f.length
            if f.why == "outside":
                out.append(Packet(recv, None, "witmotion", error=f"{f.length} bytes outside packets"))
                continue
            if f.values is None or f.kind is None:
                out.append(Packet(recv, None, "witmotion", error=f"bad checksum in a 0x{f.kind or 0:02x} packet"))
                continue
            self.cur[f.kind] = f.values
            if f.kind == 0x53 and 0x51 in self.cur and 0x52 in self.cur:
                out.append(self._imu(recv, self.cur[0x51], self.cur[0x52], f.values))
                self.cur = {}
        del self.buf[:used]
        return out

    def _imu(self, recv: int, a: tuple[int, ...], g: tuple[int, ...], e: tuple[int, ...]) -> Packet:
        """One /imu sample from the counts of a 0x51, 0x52 and 0x53 packet."""
        w = self.w
        acc = [v * w.ACC_SCALE * w.G for v in a[:3]]
        gyro = [math.radians(v * w.GYRO_SCALE) for v in g[:3]]
        roll, pitch, yaw = (math.radians(v * w.ANGLE_SCALE) for v in e[:3])
        q = quat_from_euler(np.array([roll]), np.array([pitch]), np.array([yaw]))[0].tolist()
        return Packet(
            recv,
            None,
            "witmotion",
            "/imu",
            {
                "header.frame_id": "imu_link",
                **{f"linear_acceleration.{k}": acc[n] for n, k in enumerate("xyz")},
                **{f"angular_velocity.{k}": gyro[n] for n, k in enumerate("xyz")},
                **{f"orientation.{k}": q[n] for n, k in enumerate("xyzw")},
                "orientation_covariance": [0.0] * 9,
            },
        )

    def poll(self, timeout_s: float) -> list[Packet]:
        self.port.timeout = timeout_s
        data = self.port.read(max(11, self.port.in_waiting or 11))
        return self.feed(data, time.time_ns()) if data else []

    def close(self) -> None:
        self.port.close()


class ReplaySource(Source):
    """A recorded run streamed at its own pace (times SPEED): every contract topic it holds."""

    def __init__(
        self, path: str | Path, speed: float = 1.0, skip: tuple[str, ...] = ("/stability", "/stability/alarm")
    ) -> None:
        p = Path(path)
        if not p.is_file():
            raise LiveError(f" replay:{p}: no such run file", param="source")
        if not speed > 0:
            raise LiveError(f" replay:{p}@{speed}: the speed must be positive", param="source")
        self.name = f"replay:{p}@{speed:g}"
        rows: list[tuple[int, str, dict[str, Any]]] = []
        with LogReader(p) as r:
            scenario = r.attachments().get("scenario.json")
            for topic, info in r.topics().items():
                if topic not in TOPIC_BY_NAME or topic in skip or not info.count or topic in ("/tf", "/tf_static"):
                    continue
                cols = r.read_columns(topic)
                t = cols.pop("log_time")
                cols.pop("publish_time", None)
                for i in range(t.size):
                    rows.append((int(t[i]), topic, {k: _py(v[i]) for k, v in cols.items()}))
        rows.sort(key=lambda x: x[0])
        self.rows = rows
        try:
            self.scenario = json.loads(scenario) if scenario else None
        except ValueError:
            self.scenario = None
        self.speed = speed
        self.k = 0
        self.wall0: int | None = None

    def poll(self, timeout_s: float) -> list[Packet]:
        if self.k >= len(self.rows):
            time.sleep(timeout_s)
            return []
        now = time.time_ns()
        if self.wall0 is None:
            self.wall0 = now
        t0 = self.rows[0][0]
        due = t0 + int((now - self.wall0) * self.speed)
        out = []
        while self.k < len(self.rows) and self.rows[self.k][0] <= due:
            t, topic, msg = self.rows[self.k]
            out.append(Packet(now, t, topic, topic, msg))
            self.k += 1
        if not out:
            wait = (self.rows[self.k][0] - due) / self.speed / 1e9
            time.sleep(min(timeout_s, max(0.0, wait)))
        return out

    @property
    def done(self) -> bool:
        return self.k >= len(self.rows)


def _py(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def sim_source(preset: str, speed: float, cfg: Config) -> ReplaySource:
    """Run 0 of a preset on the physics prototype, then stream it in real time (or faster)."""
    from sims.campaign import run  # noqa: PLC0415
    from sims.scenario import preset_scenario  # noqa: PLC0415

    rec = run(preset_scenario(preset, 0, cfg), cfg, "physics")
    path = Path(tempfile.mkdtemp()) / f"{rec.run_id}.mcap"
    write_sim_run(rec, path, cfg)
    src = ReplaySource(path, speed)
    src.name = f"sim:{preset}@{speed:g}"
    return src


def open_source(spec: str, cfg: Config) -> Source:
    """The source a ``--source`` spec names (see the module text)."""
    kind, _, rest = spec.partition(":")
    try:
        if kind == "mavlink":
            how, _, where = rest.partition(":")
            host, _, port = where.rpartition(":")
            if how == "udp" and host and port:
                return MavlinkSource(cfg, udp=(host, int(port)))
            if how == "serial" and host and port:
                return MavlinkSource(cfg, serial=(host, int(port)))
        elif kind == "witmotion":
            dev, _, baud = rest.rpartition(":")
            if dev and baud:
                return WitmotionSource(dev, int(baud))
        elif kind in ("sim", "replay"):
            what, _, speed = rest.partition("@")
            s = float(speed) if speed else 1.0
            if what:
                return sim_source(what, s, cfg) if kind == "sim" else ReplaySource(what, s)
    except ValueError:
        pass
    raise LiveError(
        f" {spec!r}: use mavlink:udp:HOST:PORT, mavlink:serial:DEV:BAUD, witmotion:DEV:BAUD, "
        "sim:PRESET[@SPEED] or replay:RUN.mcap[@SPEED]",
        param="source",
    )
