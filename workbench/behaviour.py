"""What the simulator does, as one digest: a fixed set of runs, hashed message by message.

The results fingerprint (``workbench/results.py``) is a digest of the simulator's *code*: any
edit to ``sims/`` makes every simulated document stale, also a refactor that changes nothing a
run writes. The behaviour digest is the other half: the sha256 over every message, attachment
and metadata record (less the software version) of :data:`CANON` — presets and encounters on
both backends, rough ground, a non-expert controller and twin replays. ``workbench results
equivalence`` records today's code fingerprint with its digest in ``docs/results/
equivalence.json``; ``results check`` then accepts a document made with another fingerprint
when both fingerprints are recorded there with the same digest (the code changed, the runs did
not), and says so. ``tests/apps/test_results.py`` recomputes today's digest, so a record cannot claim
what the code does not do.
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ingest.simrun import write_sim_run
from workbench.core.config import Config
from workbench.core.controller import Observation, TrackCommand
from workbench.core.logfile import LogReader


@dataclass(frozen=True)
class Canon:
    """One run of the digest: a scenario as ``sim run`` names it, on a backend, driven by the
    expert or the probe, optionally followed by a twin replay of it."""

    name: str
    backend: str = "physics"
    preset: str | None = None
    seed: int = 0
    condition: int | None = None
    slope_kind: str | None = None
    slope_deg: float | None = None
    ground: str | None = None
    roughness: str | None = None
    probe: bool = False
    twin: str | None = None  # the twin's backend


CANON: tuple[Canon, ...] = (
    Canon("paper-500 #0", preset="paper-500", seed=0),
    Canon("paper-500 #77", preset="paper-500", seed=77),
    Canon("paper-500 #311", preset="paper-500", seed=311),
    Canon("paper-500 #123", preset="paper-500", seed=123),
    Canon("paper-500 #499", preset="paper-500", seed=499),
    Canon("paper-500 #0 kinematic", backend="kinematic", preset="paper-500", seed=0),
    Canon("paper-500 #77 kinematic", backend="kinematic", preset="paper-500", seed=77),
    Canon("hard-300 #0", preset="hard-300", seed=0),
    Canon("hard-300 #150", preset="hard-300", seed=150),
    Canon("hard-300 #299", preset="hard-300", seed=299),
    Canon("hard-300 #13 (a collision)", preset="hard-300", seed=13),
    Canon("hard-300 #260 (a timeout)", preset="hard-300", seed=260),
    Canon("hard-300 #13 kinematic", backend="kinematic", preset="hard-300", seed=13),
    Canon("paper-500 #103 (a collision)", preset="paper-500", seed=103),
    Canon("hard-300 #150 kinematic", backend="kinematic", preset="hard-300", seed=150),
    Canon("field-1", preset="field-1", twin="kinematic"),
    Canon("field-2", preset="field-2", twin="physics"),
    Canon("field-3", preset="field-3"),
    Canon("condition 4 uphill 9 deg, rough D", condition=4, slope_kind="uphill", slope_deg=9, roughness="D"),
    Canon("condition 9 cross 12 deg, ramp", condition=9, slope_kind="cross", slope_deg=12, ground="ramp", seed=3),
    Canon("condition 13 downhill 15 deg", condition=13, slope_kind="downhill", slope_deg=15, seed=5),
    Canon("paper-500 #5, probe driver", preset="paper-500", seed=5, probe=True),
    Canon("paper-500 #5, probe driver, kinematic", backend="kinematic", preset="paper-500", seed=5, probe=True),
)


def canon_id() -> str:
    """A digest of :data:`CANON` itself: digests of another list of runs are not comparable."""
    return hashlib.sha256(repr(CANON).encode()).hexdigest()[:12]


class Probe:
    """A deterministic driver that is not the expert: it steers by every field of the observation
    (ranges, attitude, rates, wheel speeds, DSE), so the observation path is part of the digest."""

    def reset(self, initial_heading: float) -> None:
        self.heading = initial_heading

    def step(self, obs: Observation) -> TrackCommand:
        near = min((r for r in obs.ranges if math.isfinite(r)), default=5.0)
        err = math.remainder(self.heading - obs.yaw, math.tau)
        turn = 2.0 * err + 0.3 * math.tanh(2.0 - near) - 0.2 * obs.gyro[2] + 0.05 * (obs.roll - obs.pitch)
        base = 6.0 - 0.5 * obs.dse - 0.01 * obs.slope_deg + 0.02 * (obs.wheel_speeds[0] - obs.wheel_speeds[1])
        base -= 0.01 * (obs.accel[0] + obs.accel[1])
        return TrackCommand(base - turn, base + turn)


def _digest_file(path: Path, folder: Path) -> str:
    """sha256 over a run's messages (topic, log time, bytes), attachments and metadata; the
    software version is left out (a version bump is not a behaviour change), and so is the
    temporary ``folder`` the run was written in (a twin names the file it replays)."""
    here = str(folder).encode()
    h = hashlib.sha256()
    with LogReader(path) as r:
        for topic in sorted(r.topics()):
            times, datas = r.raw_messages(topic)
            h.update(topic.encode() + b"\0" + times.tobytes())
            for d in datas:
                h.update(len(d).to_bytes(8, "little") + d)
        for name, data in sorted(r.attachments().items()):
            h.update(name.encode() + b"\0" + data.replace(here, b"<tmp>"))
        meta = {
            k: {f: v for f, v in rec.items() if not f.endswith("software_version")} for k, rec in r.metadata().items()
        }
        h.update(json.dumps(meta, sort_keys=True).encode().replace(here, b"<tmp>"))
    return h.hexdigest()


def run_one(canon: Canon, config: Config | None = None) -> str:
    """The digest of one :class:`Canon` run (and of its twin, when it has one)."""
    from sims.campaign import run  # noqa: PLC0415 - pybullet only when a digest is made
    from sims.scenario import requested  # noqa: PLC0415

    try:
        from sims.replay import write_twin  # noqa: PLC0415
    except ImportError:  # the code of an older commit ('results equivalence --at'): it was sims/twin.py
        from sims.twin import write_twin  # type: ignore[no-redef]  # noqa: PLC0415

    cfg = config or Config()
    sc = requested(
        cfg,
        preset=canon.preset,
        condition=canon.condition,
        slope_kind=canon.slope_kind,
        slope_deg=canon.slope_deg,
        seed=canon.seed,
        ground=canon.ground,
        roughness=canon.roughness,
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = write_sim_run(run(sc, cfg, canon.backend, Probe() if canon.probe else None), Path(tmp) / "run.mcap", cfg)
        parts = [_digest_file(path, Path(tmp))]
        if canon.twin:
            twin = Path(tmp) / "twin.mcap"
            write_twin(path, cfg, twin, canon.twin)
            parts.append(_digest_file(twin, Path(tmp)))
    return "+".join(parts)


@dataclass(frozen=True)
class BehaviourDigest:
    digest: str  # 16 hex digits over every run's digest
    runs: tuple[tuple[str, str], ...]  # (canon name, its digest)

    def to_json(self) -> dict[str, object]:
        return {"digest": self.digest, "runs": [{"run": n, "sha256": d} for n, d in self.runs]}


def behaviour_digest(workers: int = 2, progress: Callable[[str], None] | None = None) -> BehaviourDigest:
    """Run :data:`CANON` (in ``workers`` processes) and digest what every run wrote."""
    with ProcessPoolExecutor(max(1, workers)) as pool:
        digests = list(pool.map(run_one, CANON))
    if progress:
        for c, d in zip(CANON, digests, strict=True):
            progress(f"{c.name}: {d[:16]}")
    h = hashlib.sha256("\n".join(digests).encode())
    return BehaviourDigest(h.hexdigest()[:16], tuple((c.name, d) for c, d in zip(CANON, digests, strict=True)))


__all__ = ["CANON", "BehaviourDigest", "Canon", "Probe", "behaviour_digest", "canon_id", "run_one"]
