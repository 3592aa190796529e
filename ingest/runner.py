"""Batch ingest: find the runs in the given paths, detect formats, write one MCAP per run.

A path is a file (one run) or a folder. A folder with a ``manifest.toml`` is one run made of the
files it names (each with its mapping and an optional clock offset); other folders are searched
for files and sub-folders. Formats are detected from magic bytes and structure, not names.
Each run is an idempotent task on the shared executor; a run whose sources' sha256 are all in
the campaign catalogue already is skipped. Outputs are written atomically.
"""

from __future__ import annotations

import fnmatch
import hashlib
import math
import re
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field, replace
from decimal import Decimal
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from tqdm import tqdm

from ingest import csvlog, dataflash, lerobot, matlab, rosbag, ulog, witmotion
from ingest.base import IngestError, ReadOptions, Source, balanced, file_bytes, inside_folder, join_sources, write_run
from ingest.mapping import Mapping, load_mapping
from workbench.core import catalog
from workbench.core.catalog import CATALOG, recorded_digests
from workbench.core.config import TABLE_I
from workbench.core.doctor import check_run
from workbench.core.errors import ContractError, WorkbenchError
from workbench.core.executor import make_executor
from workbench.core.files import path_problem, read_toml, sha256_of, sha256_of_bytes, write_bytes_atomic
from workbench.core.frames import Transform, parse_static, tf_columns
from workbench.core.store import local_campaign

INGESTER_VERSION = "ingest/1"
FORMATS: dict[str, ModuleType] = {
    "ulog": ulog,
    "dataflash": dataflash,
    "rosbag": rosbag,
    "mat": matlab,
    "witmotion": witmotion,
    "csv": csvlog,
}
MAPPINGS_DIR = Path(__file__).with_name("mappings")
SKIP_SUFFIXES = {".toml", ".md", ".json", ".py", ".sh", ".yaml", ".yml", ".png", ".pdf"}
MAX_FILE_BYTES = 8 << 30  # bound on what one source may be
MAX_CLOCK_OFFSET_S = float(2**31 - 1)  # a ROS 2 time holds int32 seconds: no offset can be larger


def detect(path: Path) -> str:
    """The format of ``path`` from its first bytes (and, for text, its structure)."""
    head = file_bytes(path, 8192)
    for name, mod in FORMATS.items():
        if mod.sniff(head):
            return name
    raise IngestError(f"{path}: unknown format (not CSV, ULog, DataFlash, ROS bag, MATLAB or WitMotion); give --format")


def shipped_mapping(path: Path) -> Path | None:
    """A shipped mapping whose ``source`` patterns match the file name."""
    for m in sorted(MAPPINGS_DIR.glob("*.toml")):
        try:
            pats = tomllib.loads(m.read_text()).get("source", [])
        except tomllib.TOMLDecodeError:
            continue
        if any(fnmatch.fnmatch(path.name, p) for p in ([pats] if isinstance(pats, str) else pats)):
            return m
    return None


@dataclass(frozen=True)
class FileSpec:
    path: str  # the file (with parts: the first piece)
    format: str | None = None
    mapping: str | None = None
    clock_offset_s: float = 0.0
    parts: tuple[str, ...] = ()  # the pieces of one split recording, in order (read as one source)
    clock_drift_ppm: float = 0.0  # t = t_file + offset + drift * 1e-6 * (t_file - the file's first time)
    episode: int | None = None  # a LeRobot data set folder (``path``): which of its episodes

    @property
    def files(self) -> tuple[str, ...]:
        return self.parts or (self.path,)


@dataclass(frozen=True)
class RunSpec:
    run_id: str
    files: tuple[FileSpec, ...]
    meta: dict[str, str] = field(default_factory=dict)
    static_tf: tuple[Transform, ...] = ()  # the rig's sensor frames (manifest [static_tf])


RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
MANIFEST_KEYS = {
    "run_id",
    "scenario",
    "condition",
    "slope_kind",
    "slope_deg",
    "twin",
    "synthetic",
    "ground",
    "description",
    "file",
    "static_tf",
}
FILE_KEYS = {"path", "format", "mapping", "clock_offset_s"}


def check_run_id(run_id: str, where: str) -> str:
    """A run id is a file name in the campaign: letters, digits, '.', '_' and '-' only."""
    if not isinstance(run_id, str) or not RUN_ID.fullmatch(run_id) or ".." in run_id:
        raise IngestError(
            f"{where}: run_id {run_id!r} is not allowed: use 1-128 of A-Z a-z 0-9 . _ - (starting with a letter or digit)"
        )
    return run_id


def _is_dir(p: Path) -> bool:
    try:
        return p.is_dir()
    except OSError:
        return False


def _resolve_mapping(name: str, base: Path, mf: Path) -> str:
    """A mapping named in a manifest: a file inside the manifest's folder, else a shipped one."""
    if not isinstance(name, str) or not name:
        raise IngestError(f"{mf}: a mapping must be named by a string")
    beside = inside_folder(base, name, "mapping", mf)
    if beside.is_file():
        return str(beside)
    if "/" not in name and "\\" not in name:
        for cand in (MAPPINGS_DIR / name, MAPPINGS_DIR / f"{name}.toml"):
            if cand.is_file():
                return str(cand)
    raise IngestError(f"{mf}: mapping '{name}' not found (looked in the manifest's folder and in {MAPPINGS_DIR})")


def _manifest(folder: Path) -> RunSpec:
    mf = folder / "manifest.toml"
    table = read_toml(mf, "manifest", IngestError)
    extra = sorted(set(table) - MANIFEST_KEYS)
    if extra:
        raise IngestError(f"{mf}: unknown key '{extra[0]}' (known: {', '.join(sorted(MANIFEST_KEYS))})")
    entries = table.get("file", [])
    if not isinstance(entries, list) or not entries:
        raise IngestError(f"{mf}: a manifest needs at least one [[file]]")
    files = []
    for i, f in enumerate(entries):
        if not isinstance(f, dict) or "path" not in f:
            raise IngestError(f"{mf}: file[{i}] needs a path")
        bad = sorted(set(f) - FILE_KEYS)
        if bad:
            raise IngestError(f"{mf}: file[{i}] has an unknown key '{bad[0]}' (known: {', '.join(sorted(FILE_KEYS))})")
        p = inside_folder(folder, f["path"], f"file[{i}] path", mf)
        problem = path_problem(p)
        if problem is not None:
            raise IngestError(f"{mf}: file[{i}] names {f['path']!r}, which {problem.removeprefix('is ')}")
        fmt = f.get("format")
        if fmt is not None and fmt not in FORMATS:
            raise IngestError(f"{mf}: file[{i}] format {fmt!r} is unknown (known: {', '.join(FORMATS)})")
        offset = f.get("clock_offset_s", 0.0)
        if (
            isinstance(offset, bool)
            or not isinstance(offset, int | float)
            or not math.isfinite(offset)
            or abs(offset) > MAX_CLOCK_OFFSET_S
        ):
            raise IngestError(
                f"{mf}: file[{i}] clock_offset_s must be a finite number of seconds within "
                f"+-{MAX_CLOCK_OFFSET_S:g}, got {offset!r}"
            )
        mapping = _resolve_mapping(f["mapping"], folder, mf) if "mapping" in f else None
        if mapping is None and fmt in (None, "csv", "mat"):
            shipped = shipped_mapping(p)
            mapping = str(shipped) if shipped else None
        files.append(FileSpec(str(p), fmt, mapping, float(offset)))
    meta = _manifest_meta(table, mf)
    run_id = check_run_id(table.get("run_id", folder.name), str(mf))
    raw_tf = table.get("static_tf", {})
    try:
        static = parse_static(raw_tf if isinstance(raw_tf, dict) else {"?": raw_tf}, "static_tf")
    except ContractError as err:
        raise IngestError(f"{mf}: {err}") from err
    return RunSpec(run_id, tuple(files), meta, tuple(static))


def _manifest_meta(table: dict[str, Any], mf: Path) -> dict[str, str]:
    """The run's metadata from a manifest, each value checked by type and range (one line naming
    the key otherwise): condition an integer of Table I, slope_kind one of the catalogue's kinds,
    slope_deg finite within +-90, synthetic a boolean, the names short text."""
    out: dict[str, str] = {}
    conditions = sorted(row.condition for row in TABLE_I)
    for key in ("scenario", "condition", "slope_kind", "slope_deg", "twin", "synthetic", "ground", "description"):
        if key not in table:
            continue
        v = table[key]
        if key == "condition":
            if isinstance(v, bool) or not isinstance(v, int) or v not in conditions:
                raise IngestError(
                    f"{mf}: condition must be an integer of Table I ({conditions[0]}..{conditions[-1]}), got {v!r}"
                )
        elif key == "slope_deg":
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or abs(v) > 90:
                raise IngestError(f"{mf}: slope_deg must be a finite number of degrees within +-90, got {v!r}")
        elif key == "synthetic":
            if not isinstance(v, bool):
                raise IngestError(f"{mf}: synthetic must be true or false, got {v!r}")
        elif key == "slope_kind":
            kinds = [k for k in catalog.ENUMS["slope_kind"] if k]
            if v not in kinds:
                raise IngestError(f"{mf}: slope_kind must be one of {', '.join(kinds)}, got {v!r}")
        elif not isinstance(v, str) or len(v) > 512 or "\0" in v:
            raise IngestError(f"{mf}: {key} must be text of at most 512 characters, got {str(v)[:40]!r}")
        if key != "description":
            out[key] = str(v).lower() if isinstance(v, bool) else str(v)
    return out


def _run_id(path: Path) -> str:
    stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in path.stem)
    return f"field-{stem}"[:128]


def _ros2_bag_folder(p: Path) -> list[Path] | None:
    """The storage files of a ROS 2 bag folder (metadata.yaml beside .db3 or .mcap files)."""
    if not (p / "metadata.yaml").is_file():
        return None
    files = sorted(x for x in p.iterdir() if x.suffix in (".db3", ".mcap") and x.is_file())
    return files or None


def discover(
    paths: list[str], fmt: str | None = None, mapping: str | None = None, refused: list[tuple[str, str]] | None = None
) -> list[RunSpec]:
    """The runs in ``paths`` (files and folders). A path given that is not a regular file or folder
    (a named pipe, a device, a socket, a symlink loop, a NUL byte) is an error; one found inside a
    folder is left out and listed in ``refused`` with its reason, never opened."""
    runs: list[RunSpec] = []
    for raw in paths:
        problem = path_problem(raw, folder_ok=True)
        if problem is not None:
            if refused is None:
                raise IngestError(f"{raw}: {problem}")
            refused.append((str(raw), problem))
            continue
        p = Path(raw)
        if p.is_dir():
            if (p / "manifest.toml").is_file():
                runs.append(_manifest(p))
                continue
            if lerobot.is_dataset(p):  # one run per episode
                for idx, rid, synthetic in lerobot.run_ids(p):
                    meta = {"synthetic": "true"} if synthetic else {}
                    runs.append(RunSpec(f"lerobot-{rid}"[:128], (FileSpec(str(p), "lerobot", episode=idx),), meta))
                continue
            bag = _ros2_bag_folder(p)
            if bag is not None and len(bag) == 1:
                runs.append(RunSpec(_run_id(p), (FileSpec(str(bag[0]), fmt or "rosbag", mapping),)))
                continue
            subs = sorted(x for x in p.iterdir() if not x.name.startswith("."))
            inner = refused if refused is not None else []
            runs += discover([str(x) for x in subs if x.suffix not in SKIP_SUFFIXES or _is_dir(x)], fmt, mapping, inner)
            if refused is None:
                for name, why in inner:
                    raise IngestError(f"{name}: {why} (inside {p}; remove it or give the other files)")
            continue
        m = mapping or (str(shipped_mapping(p)) if shipped_mapping(p) else None)
        runs.append(RunSpec(_run_id(p), (FileSpec(str(p), fmt, m),)))
    return runs


def read_source(spec: FileSpec, opts: ReadOptions | None = None) -> tuple[Source, str]:
    path = Path(spec.path)
    if spec.format == "lerobot":  # a data set folder and one of its episodes
        return lerobot.read_episode(path, spec.episode or 0), _dir_sha(path)
    problem = path_problem(path)
    if problem is not None:
        raise IngestError(f"{path}: {problem}")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise IngestError(f"{path}: {size} bytes is above the {MAX_FILE_BYTES >> 30} GiB bound for one source")
    mp: Mapping | None = load_mapping(spec.mapping) if spec.mapping else None
    fmt = spec.format or (mp.format if mp and mp.format in FORMATS and mp.format != "csv" else None) or detect(path)
    if fmt not in FORMATS:
        raise IngestError(f"{path}: unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    pieces = []
    for name in spec.files:
        piece = Path(name)
        problem = path_problem(piece)
        if problem is not None:
            raise IngestError(f"{piece}: {problem}")
        pieces.append(FORMATS[fmt].read(piece, mp, opts))
    src = join_sources(pieces) if len(pieces) > 1 else pieces[0]
    if len(pieces) > 1:
        src.notes.append(f"the {len(pieces)} pieces of one split recording, read in order: " + ", ".join(spec.files))
    if mp is not None:
        src.static_tf = mp.static_tf
    if spec.clock_offset_s or spec.clock_drift_ppm:
        shift = int(Decimal(repr(spec.clock_offset_s)) * 10**9)  # exact: a float has 256 ns steps at 1.8e18
        origin = _first_time(src)

        def moved(t: Any) -> np.ndarray:
            t = np.asarray(t, dtype=np.int64)
            drift = np.round((t - origin).astype(np.float64) * spec.clock_drift_ppm * 1e-6).astype(np.int64)
            return t + shift + drift

        for st in src.streams.values():
            st.columns["log_time"] = moved(st.columns["log_time"])
        for raw in src.raw.values():  # the source streams kept as they are move with them
            raw.log_time = moved(raw.log_time)
        drift_txt = f", drift {spec.clock_drift_ppm:+.3f} ppm" if spec.clock_drift_ppm else ""
        src.notes.append(
            f"clock offset {spec.clock_offset_s:+.6f} s{drift_txt} applied (from the manifest or runs file)"
        )
        src.clock_offset_ns = shift
    return src, ",".join(sha256_of(Path(f)) for f in spec.files)


def _first_time(src: Source) -> int:
    firsts = [int(np.min(st.columns["log_time"])) for st in src.streams.values() if st.n]
    firsts += [int(r.log_time.min()) for r in src.raw.values() if r.n]
    return min(firsts) if firsts else 0


def _namespace_repeats(sources: list[tuple[Source, str]]) -> None:
    """In a run planned from a test day, a topic that a later recording has again (a logger's
    /imu beside the robot's) is written under the recording's name (/<file stem>/imu), as a
    source stream: both are kept, the first recording's stays the contract topic."""
    seen: set[str] = set()
    for src, _ in sources:
        stem = "".join(c if c.isalnum() or c in "_-" else "_" for c in src.path.stem) or "file"
        for table in (src.streams, src.raw):
            for topic in [t for t in table if t in seen]:
                item = table.pop(topic)
                new = f"/{stem}{topic}"
                item.topic = new
                if hasattr(item, "kind"):
                    item.kind = "source"
                table[new] = item  # type: ignore[assignment]
                src.notes.append(f"{topic}: another recording of this run has it too; written as {new}")
        seen |= {t for t, st in src.streams.items() if st.n} | {t for t, r in src.raw.items() if r.n}


def add_frames(sources: list[tuple[Source, str]], static_tf: tuple[Transform, ...]) -> None:
    """REP-105 frames for a field run: /tf_static from the manifest (or a file's mapping) unless
    the source has its own, and /tf (odom -> base_link) from /odom where the source has no /tf."""
    have = {t for src, _ in sources for t in (*src.streams, *src.raw)}
    if "/tf_static" not in have:
        transforms = list(static_tf) or [t for src, _ in sources for t in getattr(src, "static_tf", ())]
        if transforms:
            src = sources[0][0]
            t0 = min(
                (int(np.min(st.columns["log_time"])) for s, _ in sources for st in s.streams.values() if st.n),
                default=0,
            )
            src.add(
                "/tf_static",
                {"log_time": np.array([t0], dtype=np.int64), **tf_columns(transforms, t0)},
                read=1,
                source="the rig's sensor layout (manifest or mapping [static_tf])",
            )
    if "/tf" not in have:
        for src, _ in sources:
            od = src.streams.get("/odom")
            if od is None or not od.n:
                continue
            c = od.columns
            parent = c.get("header.frame_id", "odom")
            child = c.get("child_frame_id", "base_link")
            cols: dict[str, Any] = {
                "log_time": c["log_time"],
                "transforms.0.header.stamp": c.get("header.stamp", c["log_time"]),
            }
            cols["transforms.0.header.frame_id"] = parent if isinstance(parent, str) else "odom"
            cols["transforms.0.child_frame_id"] = child if isinstance(child, str) else "base_link"
            for a in "xyz":
                cols[f"transforms.0.transform.translation.{a}"] = c.get(f"pose.pose.position.{a}", 0.0)
            for a in "xyzw":
                cols[f"transforms.0.transform.rotation.{a}"] = c.get(
                    f"pose.pose.orientation.{a}", 1.0 if a == "w" else 0.0
                )
            src.add("/tf", cols, read=od.n, source="/odom (its pose as odom -> base_link)")
            break


@dataclass(frozen=True)
class IngestTask:
    run: RunSpec
    out_name: str  # the run's file name in the campaign's runs/
    options: ReadOptions = field(default_factory=ReadOptions)
    redone: str | None = None
    # The sources' bytes (relative path -> bytes per file spec, and each mapping's), for a worker
    # that cannot see the driver's disk; None: read the paths where they are.
    shipped: tuple[tuple[tuple[tuple[str, bytes], ...], bytes | None], ...] | None = None
    # Where a worker that sees the campaign's disk writes the run (atomically); None: its bytes
    # go back to the driver (an hour's run is 350 MB: read back, hashed twice and copied)
    out_path: str | None = None


def ship(run: RunSpec) -> tuple[tuple[tuple[tuple[str, bytes], ...], bytes | None], ...]:
    """The bytes of every source of a run (a folder: all its files) and of each mapping."""
    out = []
    for f in run.files:
        p = Path(f.path)
        if f.parts:  # the pieces by name, beside each other
            files = tuple((Path(x).name, Path(x).read_bytes()) for x in f.parts)
            out.append((files, Path(f.mapping).read_bytes() if f.mapping else None))
            continue
        files = (
            tuple((str(q.relative_to(p)), q.read_bytes()) for q in sorted(p.rglob("*")) if q.is_file())
            if p.is_dir()
            else (("", p.read_bytes()),)
        )
        out.append((files, Path(f.mapping).read_bytes() if f.mapping else None))
    return tuple(out)


def _materialise(task: IngestTask, tmp: Path) -> tuple[RunSpec, dict[str, str]]:
    """The run's file specs pointing at copies of the shipped bytes under ``tmp`` (same names),
    and how to name a copy's path in messages (copy -> original)."""
    assert task.shipped is not None
    specs, names = [], {}
    for i, (f, (files, mapping)) in enumerate(zip(task.run.files, task.shipped, strict=True)):
        base = tmp / str(i) / Path(f.path).name
        for rel, data in files:
            dest = base / rel if rel else base
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
        mp = None
        if mapping is not None and f.mapping:
            mp_path = tmp / str(i) / "mapping" / Path(f.mapping).name
            mp_path.parent.mkdir(parents=True, exist_ok=True)
            mp_path.write_bytes(mapping)
            mp = str(mp_path)
            names[mp] = f.mapping
        if f.parts:
            parts = tuple(str(base / Path(x).name) for x in f.parts)
            for copy, orig in zip(parts, f.parts, strict=True):
                names[copy] = orig
            specs.append(replace(f, path=parts[0], parts=parts, mapping=mp))
            continue
        specs.append(replace(f, path=str(base), mapping=mp))
        names[str(base)] = f.path
    return replace(task.run, files=tuple(specs)), names


@dataclass(frozen=True)
class IngestedRun:
    """One run of an ingest: ``status`` ingested (written to ``path``), skipped (the campaign
    holds it already, sources and output as recorded) or error (``error`` says why and what to
    do; nothing of the run written). ``reports``: each source's integrity report (what every
    stream came from, read, wrote and quarantined, the damage, the choices); ``meta``: the
    manifest's or the plan's own keys, catalogue columns beside the counts."""

    run_id: str
    status: str  # ingested | skipped | error
    path: str = ""
    error: str | None = None
    sha256: str = ""  # the sources' sha256, comma-joined
    mcap_sha256: str | None = None
    format: str = ""  # the sources' formats, comma-joined
    records_read: int = 0
    records_written: int = 0
    records_quarantined: int = 0
    balanced: bool = False  # every source's read = written + quarantined, per stream
    start_ns: int | None = None
    contract_topics: str = ""
    meta: dict[str, str] = field(default_factory=dict)
    synthetic: bool = False
    reports: tuple[dict[str, Any], ...] = ()
    redone: str | None = None  # why an earlier output of the same sources was not trusted
    id_note: str | None = None  # how the run id came about (suffixed, replacing)
    source: str = "field"

    def catalog_row(self) -> dict[str, Any]:
        """The run's row of the campaign's catalogue."""
        counts = ("format", "records_read", "records_written", "records_quarantined", "balanced", "start_ns")
        return {
            "run_id": self.run_id,
            "source": self.source,
            "sha256": self.sha256,
            "mcap_sha256": self.mcap_sha256,
            "status": self.status,
            **{k: getattr(self, k) for k in counts},
            "contract_topics": self.contract_topics,
            **self.meta,
            "synthetic": self.synthetic,
            "path": self.path,
        }


def _error(run_id: str, error: str, path: str = "", sha256: str = "") -> IngestedRun:
    return IngestedRun(run_id, "error", path, error, sha256)


def ingest_task(task: IngestTask) -> dict[str, Any]:
    """On a worker: ingest one run into its place in the campaign (``out_path``), or into a
    private temporary file whose bytes go back as ``"mcap"``; ``{"row": IngestedRun}``."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run, names = _materialise(task, tmp / "src") if task.shipped is not None else (task.run, {})

        def original(text: str) -> str:
            for copy, orig in names.items():
                text = text.replace(copy, orig)
            return text

        sha = ",".join(_spec_sha(f) for f in run.files)
        out = Path(task.out_path) if task.out_path is not None else tmp / task.out_name
        try:
            sources = [read_source(f, task.options) for f in run.files]
            if run.meta.get("grouped_by"):  # a planned run: one topic from two recordings is kept twice
                _namespace_repeats(sources)
            add_frames(sources, run.static_tf)
            reports = write_run(sources, out, run.run_id, INGESTER_VERSION, run.meta)
        except WorkbenchError as err:  # the ingest errors, and data the contract cannot hold
            msg = original(str(err))
            where = task.run.files[0].path
            return {"row": _error(run.run_id, msg if str(where) in msg else f"{where}: {msg}", sha256=sha)}
        for r in reports:  # the reports name the sources the user gave, not the worker's copies
            for k in ("source_file", "path"):
                if isinstance(r.get(k), str):
                    r[k] = original(r[k])
        data = None if task.out_path is not None else out.read_bytes()
        digest = sha256_of(out) if data is None else sha256_of_bytes(data)
    first = [r["topics"][t]["first_ns"] for r in reports for t in r["topics"] if r["topics"][t]["first_ns"] is not None]
    starts = []
    for r in reports:
        ts = [v["first_ns"] for v in r["topics"].values() if v["first_ns"] is not None]
        starts.append(min(ts) if ts else None)
    if len(reports) > 1 and all(s is not None for s in starts):
        base = starts[0]
        for r, s in zip(reports, starts, strict=True):
            r["start_offset_s"] = (s - base) / 1e9  # type: ignore[operator]
    row = IngestedRun(
        run_id=run.run_id,
        status="ingested",
        sha256=sha,
        mcap_sha256=digest,
        format=",".join(r["format"] for r in reports),
        records_read=sum(r["records_read"] for r in reports),
        records_written=sum(r["records_written"] for r in reports),
        records_quarantined=sum(r["records_quarantined"] for r in reports),
        balanced=all(balanced(r) for r in reports),
        start_ns=min(first) if first else None,
        contract_topics=",".join(sorted({t for r in reports for t in r.get("contract_topics", [])})),
        meta={k: v for k, v in run.meta.items() if k != "synthetic"},
        synthetic=run.meta.get("synthetic") == "true",
        reports=tuple(reports),
        redone=task.redone,
    )
    return {"row": row} if data is None else {"row": row, "mcap": data}


DUPLICATE_ID_RULES = ("refuse", "suffix", "replace")


def _sources_by_id(campaign: Path) -> dict[str, str]:
    """run id -> the sha256 of its sources, of every run the campaign's catalogue holds."""
    if not (campaign / CATALOG).exists():
        return {}
    df = catalog.read(campaign)
    if "sha256" not in df.columns:
        return {}
    return {str(a): str(b or "") for a, b in zip(df["run_id"].to_list(), df["sha256"].to_list(), strict=True)}


def _unique_id(
    r: RunSpec, key: str, taken: dict[str, str], existing: dict[str, str], rule: str
) -> tuple[RunSpec | None, IngestedRun | str | None]:
    """The run under an id no other run has (in this command or in the campaign from other
    sources): refused (an error row), suffixed (``-2``, ``-3``, ...) or, for a campaign's run only,
    replaced, as ``rule`` says. Returns (the run or None, the error row or the warning)."""
    rid = r.run_id
    here = rid in taken and taken[rid] != key
    there = rid in existing and existing[rid] != key and not (rid in taken and taken[rid] == key)
    if not here and not there:
        return r, None
    where = "another run of this ingest" if here else f"a run already in the campaign (sources {existing[rid][:12]}...)"
    if rule == "replace" and not here:
        return r, f"run id {rid} replaces {where} (--on-duplicate-id replace)"
    if rule in ("suffix", "replace"):
        k = 2
        while f"{rid}-{k}" in taken or f"{rid}-{k}" in existing:
            k += 1
        new = f"{rid}-{k}"
        return replace(r, run_id=new), f"run id {rid} is taken by {where}: written as {new}"
    return None, _error(
        rid,
        f"{r.files[0].path}: run id {rid!r} is taken by {where}; nothing of this run was written. Give it "
        "another run_id (its manifest), or --on-duplicate-id suffix (written as ID-2) or replace",
    )


def _spec_sha(f: FileSpec) -> str:
    """The sha256 of a file spec's bytes (a folder: of its files; pieces: each, joined)."""
    return ",".join(sha256_of(Path(x)) if Path(x).is_file() else _dir_sha(Path(x)) for x in f.files)


def _dir_sha(p: Path) -> str:
    h = hashlib.sha256()
    for q in sorted(p.rglob("*")):
        if q.is_file():
            h.update(str(q.relative_to(p)).encode())
            h.update(sha256_of(q).encode())
    return h.hexdigest()


def _known_hashes(campaign: Path) -> frozenset[str]:
    if not (campaign / CATALOG).exists():
        return frozenset()
    df = catalog.read(campaign)
    if "sha256" not in df.columns:
        return frozenset()
    return frozenset(h for v in df["sha256"].drop_nulls().to_list() for h in str(v).split(",") if h)


def update_catalog(campaign: Path, rows: list[IngestedRun]) -> Path:
    """Add the ingested rows to ``campaign/catalog.parquet`` (replacing rows of the same run id)."""
    keep = [r.catalog_row() for r in rows if r.status == "ingested"]
    return Path(catalog.merge(campaign, keep)) if keep else campaign / CATALOG


def ingest(
    paths: list[str],
    campaign: str | Path,
    *,
    fmt: str | None = None,
    mapping: str | None = None,
    workers: int = 1,
    executor: str = "local",
    progress: bool = True,
    topics: dict[str, str] | None = None,
    imu_mount: str | None = None,
    accel_convention: str | None = None,
    address: str | None = None,
    on_duplicate_id: str = "refuse",
    runs: list[RunSpec] | None = None,
    refused: list[tuple[str, str]] | None = None,
) -> list[IngestedRun]:
    """Ingest every run found in ``paths`` (or the ``runs`` given: a test day's plan, a runs
    file) into ``campaign``; returns one row per run; ``refused`` (path, why) become error rows.

    ``topics`` (contract topic -> source stream) overrides the choice of source streams;
    ``imu_mount`` is auto (default), none, or "R,P,Y" in degrees; ``accel_convention`` auto
    (default), specific-force or gravity."""
    local_campaign(campaign)
    if fmt is not None and fmt not in FORMATS:
        raise IngestError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    options = ReadOptions(dict(topics or {}), imu_mount, accel_convention)
    options.check()
    if mapping is not None:
        load_mapping(mapping)  # a bad mapping is one clear error before any work
    if on_duplicate_id not in DUPLICATE_ID_RULES:
        raise IngestError(f" {on_duplicate_id!r}: choose {', '.join(DUPLICATE_ID_RULES)}", param="on_duplicate_id")
    refused = list(refused or [])
    for raw in paths:  # a path the user named must be one: a one-line error
        problem = path_problem(raw, folder_ok=True)
        if problem is not None:
            raise IngestError(f"{raw}: {problem}")
    runs = [*(runs or []), *(discover(paths, fmt, mapping, refused) if paths else [])]
    if not runs and not refused:
        raise IngestError(f"no files to ingest in {', '.join(paths)}")
    root = Path(campaign)
    (root / "runs").mkdir(parents=True, exist_ok=True)
    rows = [_error(Path(name).name, f"{name}: {why}; not read") for name, why in refused]
    plan = _plan(runs, root, options, on_duplicate_id, executor, rows)
    bar = tqdm(total=len(runs), desc="ingest", unit="run", file=sys.stderr, disable=None if progress else True)
    bar.update(len(rows))
    ex = make_executor(executor, workers, address) if plan.tasks else None
    flushes = catalog.Flushes()
    try:
        for res in ex.map_unordered(ingest_task, plan.tasks) if ex is not None else []:
            rows.append(_arrived(res, plan))
            if not res.get("_failed"):
                bar.update(1)
            if flushes.due(len(rows)):  # a killed ingest keeps the runs it wrote: they are skipped when it is redone
                update_catalog(root, [_noted(r, plan) for r in rows[flushes.done :]])
                flushes.wrote(len(rows))
    except BaseException:
        update_catalog(root, [_noted(r, plan) for r in rows[flushes.done :]])  # stopped: the runs done are kept
        raise
    finally:
        bar.close()
        if ex is not None:
            ex.close()
    rows = [_noted(r, plan) for r in rows]
    rows.sort(key=lambda r: r.run_id)
    update_catalog(root, rows)
    return rows


def _noted(row: IngestedRun, plan: _Plan) -> IngestedRun:
    """The row with the note on how its run id came about, where it has one."""
    return replace(row, id_note=plan.id_notes[row.run_id]) if row.run_id in plan.id_notes else row


@dataclass
class _Plan:
    """What an ingest will do: the tasks to run, each run's output and how its id came about."""

    tasks: list[IngestTask] = field(default_factory=list)
    outs: dict[str, Path] = field(default_factory=dict)
    id_notes: dict[str, str] = field(default_factory=dict)


def _plan(
    runs: list[RunSpec],
    root: Path,
    options: ReadOptions,
    on_duplicate_id: str,
    executor: str,
    rows: list[IngestedRun],
) -> _Plan:
    """The tasks for ``runs``: a run whose id clashes, or that this campaign holds already (the
    same sources, the output as recorded), is a row in ``rows`` instead."""
    runs_dir = (root / "runs").resolve()
    known = _known_hashes(root)
    digests = recorded_digests(root)
    existing = _sources_by_id(root)
    plan = _Plan()
    taken: dict[str, str] = {}  # run id -> its sources' sha256 in this command
    for r in runs:
        check_run_id(r.run_id, r.files[0].path)
        shas = [_spec_sha(f) for f in r.files]
        key = ",".join(shas)
        named, clash = _unique_id(r, key, taken, existing, on_duplicate_id)
        if named is None:
            assert isinstance(clash, IngestedRun)
            rows.append(clash)
            continue
        r = named
        taken[r.run_id] = key
        out = runs_dir / f"{check_run_id(r.run_id, r.files[0].path)}.mcap"
        if out.resolve().parent != runs_dir:
            raise IngestError(f"{r.files[0].path}: run id {r.run_id!r} leads outside the campaign")
        if isinstance(clash, str):
            plan.id_notes[r.run_id] = clash
        redone = None
        if all(h in known for h in shas) and out.exists():
            digest = digests.get(r.run_id)
            redone = None if digest is not None and sha256_of(out) == digest else check_run(out)
            if redone is None:
                rows.append(IngestedRun(r.run_id, "skipped", str(out), sha256=key))
                continue
        plan.outs[r.run_id] = out
        remote = executor == "ray"  # a worker elsewhere gets the sources' bytes and gives the run's back
        plan.tasks.append(
            IngestTask(r, out.name, options, redone, ship(r) if remote else None, None if remote else str(out))
        )
    return plan


def _arrived(res: dict[str, Any], plan: _Plan) -> IngestedRun:
    """A task's row: a failed task an error row; a run shipped back as bytes (ray) checked and
    written beside the others."""
    if res.get("_failed"):
        t = plan.tasks[res["_index"]]
        return _error(t.run.run_id, f"the task failed: {res['error']}", str(plan.outs[t.run.run_id]))
    row: IngestedRun = res["row"]
    out = plan.outs[row.run_id]
    row = replace(row, path=str(out))
    data = res.get("mcap")
    if data is not None:
        if sha256_of_bytes(data) != row.mcap_sha256:
            return replace(row, status="error", error=f"{out.name}: the run's bytes arrived damaged; ingest again")
        write_bytes_atomic(out, data)
    return row
