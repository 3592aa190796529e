"""``workbench live``: log a running vehicle (or the simulator) to MCAP, with the DSE alarm online.

The loop: poll the source; put every packet on the receive clock (``Clock``); write contract
messages as they come (``StreamWriter``: a chunk at least every second, so a power cut loses at
most the last second); compute the online DSE on every /imu sample and write /stability and,
when the alarm level changes, /stability/alarm (and say so on the terminal); feed the viewers;
print a one-line status twice a second. Malformed packets are counted and quarantined with their
reason, message types the workbench does not map are counted by name: the integrity report
(attached to the MCAP as ``integrity_report.json``) balances what arrived against what was
written. SIGINT and SIGTERM end the file properly; SIGKILL leaves ``RUN.mcap.part`` for
``workbench recover``.

Time: a packet with the vehicle's own time (MAVLink ``time_boot_ms`` / ``time_usec``, a
replayed log's times) is placed at vehicle time + offset, the offset being the smallest
``receive - vehicle`` seen so far (the fastest delivery: latency only adds); a vehicle clock that
jumps back by more than a second (a reboot, a restarted sender) starts a new estimate, counted
as a restart. Packets without a vehicle time take their receive time. A replay (or the simulator)
runs its clock at SPEED times the wall's, so its offset is the first packet's and stays.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from workbench.core.config import Config
from workbench.core.stream import StreamWriter
from workbench.live.online import LEVELS, OnlineStability
from workbench.live.sources import Packet, ReplaySource, Source, open_source


@dataclass
class Clock:
    fixed: bool = False  # a replay runs its own clock faster: keep the first offset
    offset: int | None = None
    last_boot: int | None = None
    restarts: int = 0
    offsets: list[int] = field(default_factory=list)  # each estimate's final value

    def place(self, p: Packet) -> int:
        if p.boot_ns is None:
            return p.recv_ns
        if self.last_boot is not None and p.boot_ns < self.last_boot - 1_000_000_000:
            self.restarts += 1
            if self.offset is not None:
                self.offsets.append(self.offset)
            self.offset = None
        self.last_boot = p.boot_ns
        d = p.recv_ns - p.boot_ns
        if self.offset is None or (d < self.offset and not self.fixed):
            self.offset = d
        return p.boot_ns + self.offset


@dataclass
class Tally:
    read: dict[str, int] = field(default_factory=dict)
    written: dict[str, int] = field(default_factory=dict)
    quarantined: dict[str, dict[str, int]] = field(default_factory=dict)
    not_mapped: dict[str, int] = field(default_factory=dict)
    order: dict[str, int] = field(default_factory=dict)  # per topic: the last log time written

    def count(self, table: dict[str, int], key: str, n: int = 1) -> None:
        table[key] = table.get(key, 0) + n


class Status:
    """One terminal line, rewritten twice a second: rates, drops, clock offset, DSE, alarms."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.last = time.monotonic()
        self.prev: dict[str, int] = {}

    def show(self, tally: Tally, clock: Clock, online: OnlineStability, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (now - self.last < 0.5 and not force):
            return
        dt = max(1e-3, now - self.last)
        rates = {t: (n - self.prev.get(t, 0)) / dt for t, n in tally.written.items()}
        self.prev, self.last = dict(tally.written), now
        drops = sum(sum(v.values()) for v in tally.quarantined.values())
        off = "-" if clock.offset is None else f"{clock.offset / 1e9:+.3f}s"
        top = ", ".join(f"{t} {r:.0f}Hz" for t, r in sorted(rates.items())[:6])
        line = (
            f"{top} | quarantined {drops} | clock {off} | DSE {online.last:.2f} (max {online.dse_max:.2f}) "
            f"| alarm {LEVELS[online.level]}"
        )
        sys.stderr.write("\r" + line[:160].ljust(160))
        sys.stderr.flush()


@dataclass
class _Take:
    """What happens to each packet of a live session: counted, placed on the receive clock,
    written (or quarantined with its reason), the DSE updated on every IMU sample and the
    viewers fed."""

    writer: StreamWriter
    online: OnlineStability
    clock: Clock
    tally: Tally
    sinks: list[Any]
    status: bool
    latency: list[float] | None
    first_ns: int | None = None

    def packet(self, p: Any) -> None:
        tally = self.tally
        tally.count(tally.read, p.kind)
        if p.error is not None:
            tally.quarantined.setdefault(p.kind, {})
            tally.count(tally.quarantined[p.kind], p.error.split(" (")[0].split(", ")[0])
            return
        if p.topic is None:
            tally.count(tally.not_mapped, p.kind)
            return
        t = self.clock.place(p)
        assert p.message is not None
        if t < tally.order.get(p.topic, -1):  # out of order on its topic: quarantined
            tally.quarantined.setdefault(p.kind, {})
            tally.count(tally.quarantined[p.kind], f"time before the previous {p.topic} message")
            return
        tally.order[p.topic] = t
        self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
        self.writer.write(p.topic, t, {**p.message, "header.stamp": t} if "header.frame_id" in p.message else p.message)
        tally.count(tally.written, p.topic)
        if p.topic == "/imu":
            self.imu(t, p)
        for s in self.sinks:
            s.message(p.topic, t, p.message)

    def imu(self, t: int, p: Any) -> None:
        st, alarm = self.online.update(t, p.message)
        if st is not None:
            self.writer.write("/stability", int(st["header.stamp"]), st)
            self.tally.count(self.tally.written, "/stability")
        if alarm is not None:
            self.writer.write("/stability/alarm", t, alarm)
            self.tally.count(self.tally.written, "/stability/alarm")
            if self.status:
                sys.stderr.write(f"\nALARM {LEVELS[alarm['level']]}: {alarm['text']}\n")
        if self.latency is not None:
            self.latency.append((time.time_ns() - p.recv_ns) / 1e6)
        for s in self.sinks:
            if st is not None:
                s.stability(int(st["header.stamp"]), st, alarm)


@dataclass(frozen=True)
class LiveClock:
    """How the vehicle's clock was put on this machine's: the offset now, every estimate, restarts."""

    offset_s: float | None
    offsets_s: tuple[float, ...]
    restarts: int
    how: str = "vehicle time + min(receive - vehicle) so far; a jump back of more than 1 s restarts the estimate"


@dataclass(frozen=True)
class LiveStability:
    """The online DSE: its maximum, the alarms raised per level, how far it lags the newest sample."""

    dse_max: float
    alarms_raised: dict[str, int]
    lag_s: float
    derivative: str = "the analysis's Savitzky-Golay slope, at the middle of the newest window (lag_s behind)"


@dataclass(frozen=True)
class LiveReport:
    """What ``run_live`` recorded: per topic what arrived, was written, quarantined (with the
    reasons) or not mapped; whether every packet is accounted for; the clock and the alarm."""

    source: str
    spec: str
    stopped_by: str
    seconds: float
    arrived: dict[str, int]
    written: dict[str, int]
    quarantined: dict[str, dict[str, int]]
    not_mapped: dict[str, int]
    balanced: bool
    clock: LiveClock
    stability: LiveStability
    output: str = ""

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        if not self.output:  # the recording's own copy: written before the file is named
            del out["output"]
        return out


def run_live(
    spec: str,
    out: str | Path,
    cfg: Config,
    *,
    duration_s: float | None = None,
    sinks: list[Any] | None = None,
    status: bool = True,
    source: Source | None = None,
    latency: list[float] | None = None,
) -> LiveReport:
    """Record ``spec`` to ``out`` until SIGINT/SIGTERM, ``duration_s`` or the end of a replay."""
    src = source or open_source(spec, cfg)
    if src.scenario is not None:
        for s in sinks or []:
            s.scene(src.scenario)
    writer = StreamWriter(out)
    online = OnlineStability(cfg)
    clock, tally = Clock(fixed=isinstance(src, ReplaySource)), Tally()
    take = _Take(writer, online, clock, tally, list(sinks or []), status, latency)
    shown = Status(status)
    stop = {"why": ""}

    def on_signal(signum: int, frame: object) -> None:
        stop["why"] = signal.Signals(signum).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    start = time.monotonic()
    try:
        while not stop["why"]:
            if duration_s is not None and time.monotonic() - start >= duration_s:
                stop["why"] = "duration"
                break
            if isinstance(src, ReplaySource) and src.done:
                stop["why"] = "end of replay"
                break
            for p in src.poll(0.05):
                take.packet(p)
            if writer.due():
                writer.flush()
            shown.show(tally, clock, online)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        src.close()
        for s in sinks or []:
            s.close()
    shown.show(tally, clock, online, force=True)
    report = _report(src, spec, tally, clock, online, stop["why"], time.monotonic() - start)
    writer.add_attachment("integrity_report.json", json.dumps(report.to_json(), indent=1).encode())
    if src.scenario is not None:  # a sim: or replay: source knows its terrain and obstacles: `view` draws them
        writer.add_attachment("scenario.json", json.dumps(src.scenario, indent=1).encode())
    writer.add_metadata(
        "run",
        {
            "run_id": Path(out).stem,
            "source": "field",
            "live_source": src.name,
            "start_ns": str(take.first_ns or 0),
            "stopped_by": stop["why"],
        },
    )
    path = writer.close()
    return replace(report, output=str(path))


def _report(
    src: Source, spec: str, tally: Tally, clock: Clock, online: OnlineStability, why: str, wall: float
) -> LiveReport:
    quarantined = {k: sum(v.values()) for k, v in tally.quarantined.items()}
    written_from_source = {k: n for k, n in tally.written.items() if k not in ("/stability", "/stability/alarm")}
    arrived = sum(tally.read.values())
    offsets = [*clock.offsets, *([clock.offset] if clock.offset is not None else [])]
    balanced = arrived == sum(tally.not_mapped.values()) + sum(quarantined.values()) + _packets_written(
        tally, written_from_source
    )  # every packet is written (once per contract message), quarantined, or counted as not mapped
    return LiveReport(
        source=src.name,
        spec=spec,
        stopped_by=why,
        seconds=round(wall, 3),
        arrived=tally.read,
        written=tally.written,
        quarantined=tally.quarantined,
        not_mapped={**tally.not_mapped, **{k: v for k, v in src.unmapped().items() if k not in tally.not_mapped}},
        balanced=balanced,
        clock=LiveClock(
            None if clock.offset is None else clock.offset / 1e9, tuple(o / 1e9 for o in offsets), clock.restarts
        ),
        stability=LiveStability(online.dse_max, online.raised, online.lag_s),
    )


def _packets_written(tally: Tally, written: dict[str, int]) -> int:
    """Packets that became messages (a MAVLink message gives at most one contract message)."""
    return int(sum(written.values()))


def percentiles(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    if not a.size:
        return {"p50": math.nan, "p99": math.nan}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}
