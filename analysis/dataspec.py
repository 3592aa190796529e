"""Data set specs: which streams of a run become observations and actions, on what grid, and how
runs become episodes. Written in TOML (``dataset export --spec FILE.toml``); the paper's 12-input
expert data set is the shipped spec ``analysis/specs/expert.toml``.

A stream is a field of a topic (``topic = "/cmd_vel"``, ``field = "twist.linear.x"``, or an
element of an array field: ``field = "velocity[0]"``) or a quantity the analysis derives
(``derived = ...``, ``DERIVED``). Each is held onto the grid (``align = "hold"``, the last sample at
or before the step), interpolated between its neighbours (``"interpolate"``) or taken from the
nearest sample (``"nearest"``), and is missing at a step where the sample it would use is older
than ``max_age_s`` or outside ``valid = [lo, hi]``. A step with a missing stream is dropped or
kept and masked (``missing``); either way it is counted per stream in the data card.

Episodes: one per run, or a run split where every action stays within ``stop_tolerance`` of zero
for ``stop_s`` seconds (the stop itself is left out), or where steps are missing for ``gap_s``
seconds, or at each message of ``event_topic`` (a mode change, a mission start); an episode longer than ``max_s`` is cut into consecutive pieces of ``max_s`` (one long
drive gives episodes to hold out), and one shorter than ``min_s`` is left out. Splits: by run (default), by episode, by day or by vehicle; the shipped expert spec
splits by run stratified by the simulated slope class (``stratify = "slope"``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from analysis.frames import AnalysisError
from workbench.core.features import EXTRA_INFO, FEATURE_INFO, FEATURES, TARGET_INFO, UNIT_OF
from workbench.core.files import read_toml

SPECS_DIR = Path(__file__).with_name("specs")
EXPERT_SPEC = SPECS_DIR / "expert.toml"
ALIGNS = {"hold": "hold", "interpolate": "linear", "nearest": "nearest"}
MISSING = ("drop", "mask")
EPISODE_RULES = ("run", "stops", "gaps", "events")
SPLIT_BY = ("run", "episode", "day", "vehicle")
# Quantities the analysis derives: name -> (the topic it reads by default, unit, description).
DERIVED: dict[str, tuple[str, str, str]] = {
    "attitude.roll": ("/imu", "rad", "roll of base_link from the Imu orientation (REP-103)"),
    "attitude.pitch": ("/imu", "rad", "pitch of base_link from the Imu orientation (REP-103: nose up negative)"),
    "attitude.yaw": ("/imu", "rad", "heading from the Imu orientation"),
    "alpha.x": ("/imu", "rad/s^2", "angular acceleration about x (Savitzky-Golay derivative of the gyro)"),
    "alpha.y": ("/imu", "rad/s^2", "angular acceleration about y (Savitzky-Golay derivative of the gyro)"),
    "alpha.z": ("/imu", "rad/s^2", "angular acceleration about z (Savitzky-Golay derivative of the gyro)"),
    "dse": ("/imu", "", "dynamic stability evaluation index of the paper (slope factor off)"),
    "scan.sectors": ("/scan", "m", "nearest LaserScan return per equal angular sector (no return: range_max)"),
    # the paper's inputs and the echo-memory extras, as the learned controller computes them
    **{f"paper.{f.name}": ("/imu", f.unit, f.description) for f in (*FEATURE_INFO, *EXTRA_INFO)},
}
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")
_FIELD = re.compile(r"([A-Za-z0-9_.]+)(?:\[(\d{1,4})\])?")


@dataclass(frozen=True)
class Stream:
    """One observation or action: where its values come from and how they meet the grid."""

    name: str
    topic: str = ""
    field: str = ""  # a column of the topic's frame ("twist.linear.x"), without the index
    index: int | None = None  # the element of an array field
    derived: str = ""
    align: str = "hold"
    max_age_s: float | None = None
    valid: tuple[float, float] | None = None
    sectors: int = 0  # scan.sectors: how many columns (name_0 .. name_{n-1})
    unit: str = ""
    description: str = ""

    @property
    def columns(self) -> tuple[str, ...]:
        """The data set columns this stream gives (a scan's sectors: one per sector)."""
        return tuple(f"{self.name}_{k}" for k in range(self.sectors)) if self.sectors else (self.name,)

    @property
    def source(self) -> str:
        """Where the stream comes from, as the data card says it."""
        if self.derived.startswith("paper."):
            return "workbench.core.features, from /imu, /sonar/a..e"
        if self.derived:
            return f"{self.derived} of {self.topic}"
        return f"{self.topic} {self.field}" + (f"[{self.index}]" if self.index is not None else "")


@dataclass(frozen=True)
class EpisodeRule:
    split_at: str = "run"  # run | stops | gaps | events
    event_topic: str = ""  # events: each message of this topic starts an episode
    stop_s: float = 2.0
    stop_tolerance: float = 1e-3
    gap_s: float = 1.0
    min_s: float = 0.0  # shorter episodes are left out (and listed)
    max_s: float = 0.0  # longer ones are cut into consecutive pieces of max_s (0: never)

    @property
    def one_per_run(self) -> bool:
        return self.split_at == "run" and not self.max_s


@dataclass(frozen=True)
class SplitRule:
    by: str = "run"
    val: float = 0.15
    test: float = 0.15
    stratify: str = ""  # "slope": the simulated campaign's slope classes (the expert spec)


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    description: str
    rate_hz: float
    observations: tuple[Stream, ...]
    actions: tuple[Stream, ...]
    runs: str = "all"  # all | sim | field: which runs of the campaign it takes
    match: str = "*"  # and of those, the run ids this pattern matches (fnmatch)
    missing: str = "drop"
    episodes: EpisodeRule = field(default_factory=EpisodeRule)
    splits: SplitRule = field(default_factory=SplitRule)
    task: str = ""  # the task text of its LeRobot episodes ("" : from the runs' slope kind)
    robot: str = ""  # the vehicle's kind, as LeRobot's robot_type
    path: str = ""  # the file it was read from

    @property
    def features(self) -> tuple[str, ...]:
        return tuple(c for s in self.observations for c in s.columns)

    @property
    def targets(self) -> tuple[str, ...]:
        return tuple(c for s in self.actions for c in s.columns)

    @property
    def paper(self) -> bool:
        """Whether it reads the paper's inputs (their grid is the run's /imu clock, as in training)."""
        return any(s.derived.startswith("paper.") for s in self.observations)

    def with_extras(self, extras: tuple[str, ...], rate_hz: float | None = None) -> DatasetSpec:
        """This spec with the echo-memory ``extras`` after its observations (and another rate)."""
        more = tuple(
            Stream(e, topic="/imu", derived=f"paper.{e}", unit=UNIT_OF[e], description=DERIVED[f"paper.{e}"][2])
            for e in extras
        )
        return replace(
            self, observations=(*self.observations, *more), rate_hz=self.rate_hz if rate_hz is None else rate_hz
        )


def _where(path: str, what: str) -> str:
    return f"{path}: {what}"


def _stream(t: Any, path: str, where: str) -> Stream:
    if not isinstance(t, dict):
        raise AnalysisError(_where(path, f"{where} must be a table (name = ..., topic = ..., field = ...)"))
    known = {"name", "topic", "field", "derived", "align", "max_age_s", "valid", "sectors", "unit", "description"}
    extra = sorted(set(t) - known)
    if extra:
        raise AnalysisError(_where(path, f"{where}: unknown key {extra[0]!r} (known: {', '.join(sorted(known))})"))
    name = t.get("name", "")
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise AnalysisError(_where(path, f"{where}: name {name!r}: use a letter then letters, digits or _"))
    derived = str(t.get("derived", ""))
    topic = str(t.get("topic", ""))
    fld, index = "", None
    if derived:
        if derived not in DERIVED:
            raise AnalysisError(
                _where(path, f"{where} ({name}): derived {derived!r} is not one of {', '.join(sorted(DERIVED))}")
            )
        topic = topic or DERIVED[derived][0]
        if "field" in t:
            raise AnalysisError(_where(path, f"{where} ({name}): give field or derived, not both"))
    else:
        m = _FIELD.fullmatch(str(t.get("field", "")))
        if not topic.startswith("/") or m is None:
            raise AnalysisError(
                _where(path, f'{where} ({name}): give topic = "/name" and field = "a.b" (or "a[0]"), or derived')
            )
        fld, index = m.group(1), (int(m.group(2)) if m.group(2) is not None else None)
    align = t.get("align", "hold")
    if align not in ALIGNS:
        raise AnalysisError(_where(path, f"{where} ({name}): align {align!r}: use {', '.join(ALIGNS)}"))
    age = t.get("max_age_s")
    if age is not None and not (isinstance(age, int | float) and 0 < age < 1e6):
        raise AnalysisError(_where(path, f"{where} ({name}): max_age_s {age!r} must be a positive number of seconds"))
    valid = t.get("valid")
    if valid is not None:
        if not (isinstance(valid, list) and len(valid) == 2 and all(isinstance(v, int | float) for v in valid)) or not (
            valid[0] < valid[1]
        ):
            raise AnalysisError(_where(path, f"{where} ({name}): valid must be [low, high] with low < high"))
        valid = (float(valid[0]), float(valid[1]))
    sectors = int(t.get("sectors", 0))
    if (derived == "scan.sectors") != (sectors > 0) or not 0 <= sectors <= 360:
        raise AnalysisError(
            _where(path, f'{where} ({name}): sectors (1-360) goes with derived = "scan.sectors", and only there')
        )
    d_unit, d_desc = (DERIVED[derived][1], DERIVED[derived][2]) if derived else ("", "")
    return Stream(
        name=name,
        topic=topic,
        field=fld,
        index=index,
        derived=derived,
        align=align,
        max_age_s=None if age is None else float(age),
        valid=valid,
        sectors=sectors,
        unit=str(t.get("unit", d_unit)),
        description=str(t.get("description", d_desc or f"{topic} {t.get('field', '')}")),
    )


def parse_spec(table: dict[str, Any], path: str = "<spec>") -> DatasetSpec:
    """A spec from its TOML table, or one line naming the file, the place and what to change."""
    top = {"dataset", "episodes", "splits", "observation", "action"}
    extra = sorted(set(table) - top)
    if extra:
        raise AnalysisError(_where(path, f"unknown section [{extra[0]}] (known: {', '.join(sorted(top))})"))
    ds = table.get("dataset", {})
    rate = ds.get("rate_hz")
    if not isinstance(rate, int | float) or not 0 < rate <= 1000:
        raise AnalysisError(_where(path, f"[dataset] rate_hz {rate!r}: give the grid's rate in Hz, in (0, 1000]"))
    missing = ds.get("missing", "drop")
    if missing not in MISSING:
        raise AnalysisError(_where(path, f"[dataset] missing {missing!r}: use drop or mask"))
    runs = ds.get("runs", "all")
    if runs not in ("all", "sim", "field"):
        raise AnalysisError(_where(path, f"[dataset] runs {runs!r}: use all, sim or field"))
    obs = tuple(_stream(t, path, f"[[observation]] {i + 1}") for i, t in enumerate(table.get("observation", [])))
    act = tuple(_stream(t, path, f"[[action]] {i + 1}") for i, t in enumerate(table.get("action", [])))
    if not obs:
        raise AnalysisError(_where(path, "no [[observation]]: a data set needs at least one"))
    names = [c for s in (*obs, *act) for c in s.columns]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise AnalysisError(_where(path, f"column {dup[0]!r} is named twice; give each stream its own name"))
    ep = table.get("episodes", {})
    rule = EpisodeRule(
        split_at=str(ep.get("split_at", "run")),
        stop_s=float(ep.get("stop_s", 2.0)),
        stop_tolerance=float(ep.get("stop_tolerance", 1e-3)),
        gap_s=float(ep.get("gap_s", 1.0)),
        event_topic=str(ep.get("event_topic", "")),
        min_s=float(ep.get("min_s", 0.0)),
        max_s=float(ep.get("max_s", 0.0)),
    )
    if rule.split_at not in EPISODE_RULES:
        raise AnalysisError(_where(path, f"[episodes] split_at {rule.split_at!r}: use {', '.join(EPISODE_RULES)}"))
    if (rule.split_at == "events") != bool(rule.event_topic) or (rule.event_topic and rule.event_topic[:1] != "/"):
        raise AnalysisError(
            _where(path, '[episodes] event_topic = "/topic" goes with split_at = "events", and only there')
        )
    if rule.split_at == "stops" and not act:
        raise AnalysisError(_where(path, '[episodes] split_at = "stops" needs [[action]] streams to stop'))
    if not all(
        math.isfinite(v) and v >= 0 for v in (rule.stop_s, rule.stop_tolerance, rule.gap_s, rule.min_s, rule.max_s)
    ):
        raise AnalysisError(_where(path, "[episodes] stop_s, stop_tolerance, gap_s, min_s and max_s must be >= 0"))
    if rule.max_s and rule.max_s * rate < 2:
        raise AnalysisError(_where(path, f"[episodes] max_s {rule.max_s:g} is under two steps at {rate:g} Hz"))
    sp = table.get("splits", {})
    split = SplitRule(
        by=str(sp.get("by", "run")),
        val=float(sp.get("val", 0.15)),
        test=float(sp.get("test", 0.15)),
        stratify=str(sp.get("stratify", "")),
    )
    if split.by not in SPLIT_BY:
        raise AnalysisError(_where(path, f"[splits] by {split.by!r}: use {', '.join(SPLIT_BY)}"))
    if not (0 <= split.val < 1 and 0 <= split.test < 1 and split.val + split.test < 1):
        raise AnalysisError(_where(path, "[splits] val and test are fractions in [0, 1) that leave room for train"))
    if split.stratify not in ("", "slope"):
        raise AnalysisError(_where(path, f'[splits] stratify {split.stratify!r}: only "slope" (simulated runs)'))
    if split.stratify and (split.by != "run" or not rule.one_per_run or runs != "sim"):
        raise AnalysisError(
            _where(path, '[splits] stratify = "slope" needs by = "run", one episode per run, runs = "sim"')
        )
    return DatasetSpec(
        name=str(ds.get("name", Path(path).stem)),
        description=str(ds.get("description", "")),
        rate_hz=float(rate),
        observations=obs,
        actions=act,
        runs=runs,
        match=str(ds.get("match", "*")),
        missing=missing,
        episodes=rule,
        splits=split,
        task=str(ds.get("task", "")),
        robot=str(ds.get("robot", "")),
        path=path,
    )


def load_spec(path: str | Path) -> DatasetSpec:
    """The spec in a TOML file (one clear line when the file is missing or malformed)."""
    return parse_spec(read_toml(path, "data set spec", AnalysisError), str(path))


def expert_spec() -> DatasetSpec:
    """The shipped spec of the paper's 12 inputs and the expert's drive-wheel speeds."""
    spec = load_spec(EXPERT_SPEC)
    assert spec.features == FEATURES and spec.targets == tuple(t.name for t in TARGET_INFO), EXPERT_SPEC
    return spec


def flag_spec(
    observe: list[str], act: list[str], rate_hz: float | None, split_by: str = "run", max_s: float = 0.0
) -> DatasetSpec:
    """A spec from ``dataset export`` flags (the common case): each stream ``TOPIC:FIELD`` (an
    element as ``FIELD[0]``) or a derived quantity by its name (``attitude.roll``, ``dse``, ...),
    held onto a grid at ``rate_hz`` (default 20 Hz), every run of the campaign, steps with a
    missing stream dropped, split by ``split_by``, episodes of at most ``max_s`` seconds."""

    def stream(text: str, i: int, role: str) -> dict[str, Any]:
        t = text.strip()
        if t in DERIVED:
            return {"name": re.sub(r"\W+", "_", t), "derived": t}
        topic, sep, fld = t.partition(":")
        if not sep:
            raise AnalysisError(
                f" {t!r} ({role} {i + 1}): give TOPIC:FIELD (say /imu:angular_velocity.z) or one of "
                f"{', '.join(k for k in DERIVED if not k.startswith('paper.'))}",
                param=role,
            )
        name = re.sub(r"\W+", "_", f"{topic.strip('/')}_{fld}").strip("_")
        return {"name": name if name[:1].isalpha() else f"s_{name}", "topic": topic, "field": fld}

    table = {
        "dataset": {"name": "flags", "rate_hz": 20.0 if rate_hz is None else rate_hz, "runs": "all"},
        "observation": [stream(t, i, "observe") for i, t in enumerate(observe)],
        "action": [stream(t, i, "act") for i, t in enumerate(act)],
        "splits": {"by": split_by},
        "episodes": {"split_at": "run", "max_s": max_s},
    }
    return parse_spec(table, "--observe/--act")
