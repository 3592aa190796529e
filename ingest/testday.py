"""A test day without a manifest: the files of a folder grouped into runs, their clocks aligned.

1. **Recordings.** Every file is read once. The pieces of one split recording become one
   recording, in order: a rosbag2 folder's storage files (its ``metadata.yaml`` list), and files
   named ``<name>_<k>.<ext>`` of one format in one folder whose time ranges follow one another
   (each piece starts where the one before ended, within ``MAX_SPLIT_GAP_S``).
2. **Runs.** Recordings are taken richest first (the most contract topics). One joins a run when
   its motion lines up with the run's (``workbench.core.clocksync``: yaw rate from a gyro, an
   odometry, the tracks' speed difference or a GNSS course, on each clock); its offset and drift
   to the run's first recording are applied. A recording that lines up with no run starts one.
   Two recordings are never joined where their logs name different vehicles (a MAVLink system
   id, a flight controller's uuid or board, a ROS namespace of frame ids or topics:
   ``Source.vehicle``), nor where they hold the same set of two or more topics: each is then a
   vehicle's own log (two robots of one kind driving alike correlate by chance of their similar
   drives). The pieces of a split recording give the same ids.
   Recordings of one clock that overlap in time with no topic in common (a robot that records
   two bags side by side) join without a shift. Every file's reason is kept.
3. **runs.toml.** The plan in the manifest's terms, one ``[[run]]`` per run, editable:
   ``ingest FOLDER --runs runs.toml`` takes it as the user left it.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ingest import lerobot
from ingest.base import VEHICLE_IDS, IngestError, Source, inside_folder, join_sources
from ingest.csvlog import closest_mapping, header_of
from ingest.runner import (
    FORMATS,
    MAPPINGS_DIR,
    MAX_CLOCK_OFFSET_S,
    SKIP_SUFFIXES,
    FileSpec,
    RunSpec,
    check_run_id,
    detect,
    read_source,
    shipped_mapping,
)
from workbench.core.clocksync import Alignment, Signal, align
from workbench.core.files import path_problem, read_toml
from workbench.core.frames import enu_of, valid_fixes

MAX_SPLIT_GAP_S = 60.0  # pieces of one recording follow each other within this
MAX_OFFSET_S = 900.0  # clocks of one kind are searched this far apart
MAX_DRIFT_CI_PPM = 50.0  # a drift less sure than this is not applied
EPOCH_NS = 978_307_200 * 10**9  # 2001-01-01: earlier times are a boot clock
SPLIT_NAME = re.compile(r"^(?P<stem>.+)_(?P<k>\d+)$")


@dataclass
class Recording:
    """One file, or the pieces of one split recording."""

    files: list[Path]
    format: str
    reason: str
    name: str  # what the run is named after: the file's stem, the split's stem, the bag folder's name
    source: Source | None = None
    start_ns: int = 0
    end_ns: int = 0
    topics: frozenset[str] = frozenset()
    mapping: str | None = None

    @cached_property
    def signals(self) -> list[Signal]:
        """Its yaw-rate signals (``motion``), found once."""
        return motion(self.source) if self.source is not None else []

    @property
    def source_vehicle(self) -> dict[str, str]:
        """What the log says of its vehicle (``Source.vehicle``)."""
        return self.source.vehicle if self.source is not None else {}

    @property
    def epoch(self) -> bool:
        return self.start_ns >= EPOCH_NS


@dataclass
class PlannedFile:
    recording: Recording
    offset_ns: int
    drift_ppm: float
    reason: str
    alignment: Alignment | None = None


@dataclass
class PlannedRun:
    run_id: str
    files: list[PlannedFile] = field(default_factory=list)


@dataclass
class Plan:
    folder: Path
    runs: list[PlannedRun]
    unreadable: list[tuple[str, str]]  # files that could not be read: (path, why)
    tried: list[dict[str, Any]] = field(default_factory=list)  # every alignment tried, for the report
    manual: list[Path] = field(default_factory=list)  # folders with a manifest: ingested as it says

    def to_json(self) -> dict[str, Any]:
        return {
            "folder": str(self.folder),
            "runs": [
                {
                    "run_id": r.run_id,
                    "files": [
                        {
                            "files": [str(p) for p in f.recording.files],
                            "format": f.recording.format,
                            "vehicle": f.recording.source_vehicle,
                            "clock_offset_s": f.offset_ns / 1e9,
                            "clock_drift_ppm": f.drift_ppm,
                            "reason": f.reason,
                            "alignment": f.alignment.to_json() if f.alignment else None,
                        }
                        for f in r.files
                    ],
                }
                for r in self.runs
            ],
            "unreadable": [{"path": p, "reason": w} for p, w in self.unreadable],
            "manifest_folders": [str(m) for m in self.manual],
            "alignments_tried": self.tried,
        }


# ------------------------------------------------------------------------------ recordings


def _files(folder: Path, manual: list[Path]) -> tuple[list[Path], list[list[Path]], list[tuple[str, str]]]:
    """Loose files, rosbag2 folders (their storage files in order), and what is refused; folders
    with a manifest.toml go to ``manual`` (their manifest says what their run is)."""
    loose: list[Path] = []
    bags: list[list[Path]] = []
    refused: list[tuple[str, str]] = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.name == "runs.toml":
            continue
        problem = path_problem(p, folder_ok=True)
        if problem is not None:
            refused.append((str(p), problem))
            continue
        if p.is_dir():
            if (p / "manifest.toml").is_file() or lerobot.is_dataset(p):
                manual.append(p)
                continue
            if (p / "metadata.yaml").is_file():
                bags.append(_bag_order(p))
                continue
            sub_loose, sub_bags, sub_refused = _files(p, manual)
            loose += sub_loose
            bags += sub_bags
            refused += sub_refused
            continue
        if p.suffix.lower() in SKIP_SUFFIXES:
            continue
        loose.append(p)
    return loose, [b for b in bags if b], refused


def _bag_order(folder: Path) -> list[Path]:
    """A rosbag2 folder's storage files in the order its metadata.yaml lists them."""
    files = sorted(x for x in folder.iterdir() if x.suffix in (".db3", ".mcap") and x.is_file())
    text = (folder / "metadata.yaml").read_text(errors="replace")
    listed = re.findall(r"^\s*-\s*([^\s#]+\.(?:db3|mcap))\s*$", text, flags=re.MULTILINE)
    if listed:
        by_name = {f.name: f for f in files}
        ordered = [by_name[Path(n).name] for n in listed if Path(n).name in by_name]
        return ordered + [f for f in files if f not in ordered]
    return sorted(files, key=lambda f: (len(f.stem), f.stem))


def _mapping(path: Path, fmt: str) -> tuple[str | None, str]:
    """The mapping of a file that needs one: ``<stem>.toml`` beside it, a shipped one its name
    matches, or the shipped one that finds every column it needs in the header; and how."""
    beside = path.with_suffix(".toml")
    if beside.is_file():
        return str(beside), f"mapping {beside.name} (beside it)"
    shipped = shipped_mapping(path)
    if shipped is not None:
        return str(shipped), f"shipped mapping {shipped.name} (its name matches)"
    if fmt == "csv":
        near = closest_mapping(header_of(path))
        if near is not None and near[1] == 1.0:
            return str(MAPPINGS_DIR / near[0]), f"shipped mapping {near[0]} (every column it reads is in the header)"
    return None, ""


def _read(files: list[Path], reason: str, label: str) -> Recording:
    fmt = detect(files[0])
    mapping, how = _mapping(files[0], fmt)
    if how:
        reason = f"{reason}, read with the {how}"
    src, _ = read_source(FileSpec(str(files[0]), fmt, mapping, parts=tuple(str(f) for f in files)))
    return _recording(files, fmt, reason, label, src, mapping)


def _bag(pieces: list[Path], label: str) -> Recording:
    """A rosbag2 folder's storage files, as one recording."""
    if len(pieces) == 1:
        return _read(pieces, "a rosbag2 recording", label)
    return _read(pieces, f"a rosbag2 recording of {len(pieces)} files, in its metadata.yaml's order", label)


def _recording(files: list[Path], fmt: str, reason: str, label: str, src: Source, mapping: str | None) -> Recording:
    """A recording of what ``src`` holds: its time range and contract topics."""
    times = [
        (int(np.min(st.columns["log_time"])), int(np.max(st.columns["log_time"])))
        for st in src.streams.values()
        if st.n
    ] + [(int(r.log_time.min()), int(r.log_time.max())) for r in src.raw.values() if r.n]
    start, end = (min(a for a, _ in times), max(b for _, b in times)) if times else (0, 0)
    topics = frozenset(t for t, st in src.streams.items() if st.n and st.kind == "contract" and t != "/tf_static")
    return Recording(files, fmt, reason, label, src, start, end, topics, mapping)


def recordings(folder: Path, manual: list[Path] | None = None) -> tuple[list[Recording], list[tuple[str, str]]]:
    """Every recording in ``folder``: split pieces joined (with the reason), each read once;
    folders with a manifest are listed in ``manual`` instead."""
    loose, bags, refused = _files(folder, manual if manual is not None else [])
    out: list[Recording] = []
    for pieces in bags:
        try:
            out.append(_bag(pieces, pieces[0].parent.name))
        except IngestError as err:
            refused.append((str(pieces[0].parent), str(err)))
    singles: list[Recording] = []
    for p in loose:
        try:
            singles.append(_read([p], "one file", p.stem))
        except IngestError as err:
            refused.append((str(p), str(err)))
    out += _join_splits(singles)
    return out, refused


def _join_splits(singles: list[Recording]) -> list[Recording]:
    """Files named <stem>_<k> of one format and folder whose spans follow one another: one
    recording, read again as its pieces in order."""
    groups: dict[tuple[Path, str, str, str], list[tuple[int, Recording]]] = {}
    rest: list[Recording] = []
    for r in singles:
        m = SPLIT_NAME.match(r.files[0].stem)
        if m is None:
            rest.append(r)
            continue
        key = (r.files[0].parent, m["stem"], r.files[0].suffix, r.format)
        groups.setdefault(key, []).append((int(m["k"]), r))
    for (_, stem, _, _), members in sorted(groups.items(), key=lambda kv: str(kv[0])):
        members.sort(key=lambda kr: kr[0])
        if len(members) < 2:
            rest += [r for _, r in members]
            continue
        chain: list[Recording] = [members[0][1]]
        for _, r in members[1:]:
            prev = chain[-1]
            gap = (r.start_ns - prev.end_ns) / 1e9
            if -1.0 <= gap <= MAX_SPLIT_GAP_S and r.topics == prev.topics and _other_ids(prev, r) is None:
                chain.append(r)
                continue
            rest.append(_joined(chain, stem))
            chain = [r]
        rest.append(_joined(chain, stem))
    return rest


def _joined(chain: list[Recording], stem: str) -> Recording:
    if len(chain) == 1:
        return chain[0]
    files = [p for r in chain for p in r.files]
    reason = (
        f"{len(files)} pieces of one split recording ({stem}_<k>): each starts where the one before ended "
        f"(gaps {', '.join(f'{(b.start_ns - a.end_ns) / 1e9:.3f}' for a, b in itertools.pairwise(chain))} s)"
    )
    first = chain[0]
    how = first.reason.partition(", read with ")[2]
    if how:
        reason = f"{reason}, read with {how}"
    sources = [r.source for r in chain if r.source is not None]
    return _recording(files, first.format, reason, stem, join_sources(sources), first.mapping)


# ------------------------------------------------------------------------------ motion


def motion(src: Source) -> list[Signal]:
    """The yaw-rate signals a source holds, on its own clock."""
    out: list[Signal] = []

    def add(name: str, t: np.ndarray, v: np.ndarray, rest: float) -> None:
        ok = np.isfinite(v)
        t, v = np.asarray(t, dtype=np.int64)[ok], np.asarray(v, dtype=np.float64)[ok]
        if t.size >= 20:
            order = np.argsort(t, kind="stable")
            out.append(Signal(t[order], v[order], name, float(np.std(v)), rest))

    # measured motion only: a command leads the motion by the drive's lag, and would bias the offset
    s = {t: st for t, st in src.streams.items() if "cmd" not in st.source.lower()}
    if "/imu" in s and "angular_velocity.z" in s["/imu"].columns:
        c = s["/imu"].columns
        add("/imu gyro z", c["log_time"], np.asarray(c["angular_velocity.z"], dtype=np.float64), 0.02)
    if "/odom" in s and "twist.twist.angular.z" in s["/odom"].columns:
        c = s["/odom"].columns
        add("/odom yaw rate", c["log_time"], np.asarray(c["twist.twist.angular.z"], dtype=np.float64), 0.02)
    if "/tracks/state" in s and "velocity" in s["/tracks/state"].columns:
        c = s["/tracks/state"].columns
        vel = np.asarray(c["velocity"], dtype=np.float64)
        if vel.ndim == 2 and vel.shape[1] >= 2:
            add("/tracks/state right - left", c["log_time"], vel[:, 1] - vel[:, 0], 0.05)
    if "/gps" in s and {"latitude", "longitude"} <= set(s["/gps"].columns):
        c = s["/gps"].columns
        lat, lon = np.asarray(c["latitude"], dtype=np.float64), np.asarray(c["longitude"], dtype=np.float64)
        ok = valid_fixes(lat, lon)
        if ok.sum() >= 20:
            t = np.asarray(c["log_time"], dtype=np.int64)[ok]
            e, n = enu_of(lat[ok], lon[ok])
            de, dn, dt = np.diff(e), np.diff(n), np.diff(t) / 1e9
            moving = np.hypot(de, dn) / np.maximum(dt, 1e-3) > 0.2
            course = np.unwrap(np.arctan2(dn, de))
            rate = np.gradient(course, np.cumsum(np.concatenate([[0.0], dt[1:]])) if dt.size > 1 else 1.0)
            add("/gps course rate", t[1:][moving], rate[moving], 0.02)
    return out


def _best(ref: Recording, other: Recording, tried: list[dict[str, Any]]) -> Alignment | None:
    """The best alignment of ``other`` to ``ref`` over every pair of their signals (None: refused)."""
    best: Alignment | None = None
    for a in ref.signals:
        for b in other.signals:
            res = align(a, b, MAX_OFFSET_S)
            tried.append({"lead": ref.name, "other": other.name, **res.to_json()})
            if res.ok and (best is None or res.r > best.r):
                best = res
    return best


def _side_by_side(a: Recording, b: Recording) -> bool:
    """One clock, overlapping by half the shorter, no topic in common: one robot, two recorders."""
    if a.epoch != b.epoch or not a.topics or not b.topics or a.topics & b.topics:
        return False
    overlap = min(a.end_ns, b.end_ns) - max(a.start_ns, b.start_ns)
    shorter = min(a.end_ns - a.start_ns, b.end_ns - b.start_ns)
    return shorter > 0 and overlap >= 0.5 * shorter


def _other_ids(a: Recording, b: Recording) -> str | None:
    """The first vehicle id both logs give with different values (``ingest.base.VEHICLE_IDS``)."""
    for key in VEHICLE_IDS:
        x, y = a.source_vehicle.get(key), b.source_vehicle.get(key)
        if x is not None and y is not None and x != y:
            return f"its {key} is {y}, {a.name}'s {x}"
    return None


def _another_vehicle(lead: Recording, rec: Recording) -> str | None:
    """Why ``rec`` cannot be a recorder beside ``lead``: the logs name different vehicles (a
    MAVLink system id, a flight controller's uuid or board, a ROS namespace), or both hold the
    same set of two or more topics, so each is a vehicle's own log (two vehicles of one kind
    driving alike, or two runs of one), however well their motions correlate; None where it may be."""
    ids = _other_ids(lead, rec)
    if ids is not None:
        return f"another vehicle ({ids})"
    if len(rec.topics) >= 2 and rec.topics == lead.topics:
        return f"the same {len(rec.topics)} topics as {lead.name}: another vehicle's log or another run's, not a recorder beside it"
    return None


def _same_vehicle(a: Recording, b: Recording) -> str:
    """The ids both logs give alike, as a clause for a reason ("" where none)."""
    same = [
        f"{k} {a.source_vehicle[k]}"
        for k in VEHICLE_IDS
        if k in a.source_vehicle and a.source_vehicle.get(k) == b.source_vehicle.get(k)
    ]
    return f"; the same {', '.join(same)}" if same else ""


def plan(folder: str | Path) -> Plan:
    """The runs of a test-day folder (see the module)."""
    root = Path(folder)
    manual: list[Path] = []
    if (root / "metadata.yaml").is_file():  # the folder is one rosbag2 recording
        recs = [_bag(_bag_order(root), root.name)]
        refused: list[tuple[str, str]] = []
    else:
        recs, refused = recordings(root, manual)
    recs.sort(key=lambda r: (-len(r.topics), -(r.end_ns - r.start_ns), str(r.files[0])))
    runs: list[PlannedRun] = []
    leads: list[Recording] = []
    tried: list[dict[str, Any]] = []
    used_ids: set[str] = set()
    for rec in recs:
        placed = False
        for run, lead in zip(runs, leads, strict=True):
            if _side_by_side(lead, rec):
                run.files.append(
                    PlannedFile(
                        rec,
                        0,
                        0.0,
                        f"{rec.reason}; recorded beside {lead.name} (one clock, other topics){_same_vehicle(lead, rec)}",
                    )
                )
                placed = True
                break
            other = _another_vehicle(lead, rec)
            if other is not None:
                refusal = Alignment(False, other, "", "").to_json()
                tried.append({"lead": lead.name, "other": rec.name, **refusal, "another_vehicle": True})
                continue
            al = _best(lead, rec, tried)
            if al is not None:
                ci = f" +- {al.offset_ci_ns / 1e6:.1f} ms"
                drift_ppm = al.drift_ppm
                if not al.windows:
                    drift = ", no drift estimated (too short)"
                elif al.drift_ci_ppm is None or al.drift_ci_ppm > MAX_DRIFT_CI_PPM:
                    drift = (
                        f", drift not identified ({al.drift_ppm:+.0f} +- {al.drift_ci_ppm or 0:.0f} ppm over "
                        f"{al.overlap_s:.0f} s): none applied"
                    )
                    drift_ppm = 0.0
                else:
                    drift = f", drift {al.drift_ppm:+.1f} ppm +- {al.drift_ci_ppm:.1f}"
                run.files.append(
                    PlannedFile(
                        rec,
                        al.offset_ns,
                        drift_ppm,
                        f"{rec.reason}; its {al.other} follows {lead.name}'s {al.ref} (r = {al.r:.2f}, "
                        f"{al.overlap_s:.0f} s): clock offset {al.offset_ns / 1e9:+.3f} s{ci}{drift}"
                        f"{_same_vehicle(lead, rec)}",
                        al,
                    )
                )
                placed = True
                break
        if placed:
            continue
        rid = _run_id(rec.name, used_ids)
        why = "the first recording of its run" if not runs else "lines up with no run before it: a run of its own"
        mine = [a for a in tried if a["other"] == rec.name and not a["ok"]]
        if mine:
            rest = [a for a in mine if "no motion to align" in a["reason"] and a["reason"].startswith(a["signal"])]
            kin = [a for a in mine if a.get("another_vehicle")]
            first = rest[0] if rest else kin[0] if kin else max(mine, key=lambda a: a["correlation"])
            why += f" ({first['reason']})"
        if not rec.signals:
            why += " (no yaw-rate signal to align it by)"
        runs.append(PlannedRun(rid, [PlannedFile(rec, 0, 0.0, f"{rec.reason}; {why}")]))
        leads.append(rec)
    return Plan(root, runs, refused, tried, manual)


def _run_id(name: str, used: set[str]) -> str:
    base = "field-" + "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:100]
    rid, k = base, 2
    while rid in used:
        rid, k = f"{base}-{k}", k + 1
    used.add(rid)
    return rid


# ------------------------------------------------------------------------------ runs.toml


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def runs_toml(p: Plan) -> str:
    """The plan as a runs.toml (paths relative to the folder)."""
    lines = [
        f"# The runs 'workbench ingest {p.folder} --dry-run' proposes: edit, then",
        f"#   workbench ingest {p.folder} --runs runs.toml --campaign DIR",
        "# Each [[run.file]] is one recording (parts: the pieces of a split one, in order), with the",
        "# offset and drift that put its clock on the run's first file's: t = t_file + clock_offset_s",
        "# + clock_drift_ppm * 1e-6 * (t_file - its first time).",
        "",
    ]
    for r in p.runs:
        lines += ["[[run]]", f"run_id = {_q(r.run_id)}", ""]
        for f in r.files:
            rel = [str(x.relative_to(p.folder)) for x in f.recording.files]
            lines.append("[[run.file]]")
            lines.append(f"parts = [{', '.join(_q(x) for x in rel)}]" if len(rel) > 1 else f"path = {_q(rel[0])}")
            lines.append(f"format = {_q(f.recording.format)}")
            if f.recording.mapping:
                lines.append(f"mapping = {_q(Path(f.recording.mapping).name)}")
            lines.append(f"clock_offset_s = {f.offset_ns / 1e9:.9f}")
            lines.append(f"clock_drift_ppm = {f.drift_ppm:.3f}")
            lines.append(f"reason = {_q(f.reason)}")
            lines.append("")
    for path, why in p.unreadable:
        lines.append(f"# not read: {path}: {why}")
    return "\n".join(lines).rstrip() + "\n"


def load_runs(path: str | Path) -> list[RunSpec]:
    """The runs of a runs.toml (as ``runs_toml`` writes it, or as the user edited it)."""
    from ingest.runner import _resolve_mapping  # noqa: PLC0415 - the manifest's own path rules

    rt = Path(path)
    table = read_toml(rt, "runs file", IngestError)
    folder = rt.parent
    runs = table.get("run")
    if not isinstance(runs, list) or not runs:
        raise IngestError(f"{rt}: a runs file needs at least one [[run]]")
    out = []
    for i, r in enumerate(runs):
        if not isinstance(r, dict):
            raise IngestError(f"{rt}: run[{i}] must be a table")
        rid = check_run_id(str(r.get("run_id", "")), f"{rt}: run[{i}]")
        files = []
        for j, f in enumerate(r.get("file", [])):
            where = f"{rt}: run[{i}].file[{j}]"
            if not isinstance(f, dict) or ("path" in f) == ("parts" in f):
                raise IngestError(f"{where}: give a path or a list of parts")
            unknown = sorted(
                set(f) - {"path", "parts", "format", "mapping", "clock_offset_s", "clock_drift_ppm", "reason"}
            )
            if unknown:
                raise IngestError(f"{where}: unknown key {unknown[0]!r}")
            names = f["parts"] if "parts" in f else [f["path"]]
            if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
                raise IngestError(f"{where}: parts must be a list of paths")
            paths = [inside_folder(folder, n, "path", rt) for n in names]
            fmt = f.get("format")
            if fmt is not None and fmt not in FORMATS:
                raise IngestError(f"{where}: format {fmt!r} is unknown (known: {', '.join(FORMATS)})")
            off, drift = f.get("clock_offset_s", 0.0), f.get("clock_drift_ppm", 0.0)
            for name, v, bound in (("clock_offset_s", off, MAX_CLOCK_OFFSET_S), ("clock_drift_ppm", drift, 1e4)):
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or abs(v) > bound:
                    raise IngestError(f"{where}: {name} must be a finite number within +-{bound:g}, got {v!r}")
            mapping = _resolve_mapping(f["mapping"], folder, rt) if "mapping" in f else None
            if mapping is None and fmt in (None, "csv", "mat"):
                shipped = shipped_mapping(paths[0])
                mapping = str(shipped) if shipped else None
            files.append(
                FileSpec(
                    str(paths[0]),
                    fmt,
                    mapping,
                    float(off),
                    parts=tuple(str(p) for p in paths) if len(paths) > 1 else (),
                    clock_drift_ppm=float(drift),
                )
            )
        if not files:
            raise IngestError(f"{rt}: run[{i}] ({rid}) has no [[run.file]]")
        out.append(RunSpec(rid, tuple(files), {"grouped_by": "runs file"}))
    return out


def run_specs(p: Plan) -> list[RunSpec]:
    """The plan as the runs the ingest writes."""
    out = []
    for r in p.runs:
        files = []
        for f in r.files:
            rec = f.recording
            files.append(
                FileSpec(
                    str(rec.files[0]),
                    rec.format,
                    rec.mapping,
                    f.offset_ns / 1e9,
                    parts=tuple(str(x) for x in rec.files) if len(rec.files) > 1 else (),
                    clock_drift_ppm=f.drift_ppm,
                )
            )
        out.append(RunSpec(r.run_id, tuple(files), {"grouped_by": "test-day plan"}))
    return out


def plan_text(p: Plan) -> str:
    lines = [f"{p.folder}: {sum(len(r.files) for r in p.runs)} recording(s) in {len(p.runs)} run(s)"]
    for r in p.runs:
        lines.append(f"  {r.run_id}")
        for f in r.files:
            names = ", ".join(x.name for x in f.recording.files)
            ids = ", ".join(f"{k} {v}" for k, v in f.recording.source_vehicle.items())
            lines.append(f"    {names} ({f.recording.format}{'; ' + ids if ids else ''}): {f.reason}")
    for m in p.manual:
        lines.append(f"  {m}: has a manifest.toml or is a LeRobot data set, ingested as it says")
    for path, why in p.unreadable:
        lines.append(f"  not read: {path}: {why}")
    return "\n".join(lines)


def day_runs(paths: list[str]) -> tuple[list[RunSpec], list[str], list[tuple[str, str]], list[Plan]]:
    """What ``workbench ingest PATH...`` ingests: each folder without a manifest.toml planned as a
    test day (its manifest folders as they say), anything else as the runner finds it. Returns the
    planned runs, the paths left to the runner, what was refused, and the plans."""
    runs: list[RunSpec] = []
    rest: list[str] = []
    refused: list[tuple[str, str]] = []
    plans: list[Plan] = []
    for raw in paths:
        p = Path(raw)
        own = (p / "manifest.toml").is_file() or lerobot.is_dataset(p)  # folders that say what their runs are
        if p.is_dir() and not own and path_problem(p, folder_ok=True) is None:
            pl = plan(p)
            plans.append(pl)
            runs += run_specs(pl)
            rest += [str(m) for m in pl.manual]
            refused += pl.unreadable
        else:
            rest.append(raw)
    return runs, rest, refused, plans


__all__ = ["Plan", "day_runs", "load_runs", "plan", "plan_text", "recordings", "run_specs", "runs_toml"]
