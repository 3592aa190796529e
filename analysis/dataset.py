"""Training data sets from any campaign, simulated or real, as a data set spec says (``analysis.dataspec``).

Per run (read once: every topic from one pass over the file), the spec's observations and actions
on a grid at its rate (``analysis.steps``), cut into episodes (one per run, or at stops or gaps);
steps where a stream is missing are dropped or masked, and counted per stream. The default spec
(``analysis/specs/expert.toml``) is the paper's: the 12 inputs (ranges of /sonar/a..e, the slope
the vehicle estimates from its attitude, roll, pitch, yaw relative to the run's first heading, the
specific force) and the expert's drive-wheel speeds of /tracks/cmd, on each simulated run's /imu
clock at 20 Hz; its runs are split train/val/test by run id, stratified by condition and slope
class, one data set per slope class (``updown``: flat, uphill, downhill; ``cross``) and one
``pooled``. Any other spec gives one ``pooled`` set, split by run, episode, day or vehicle.
Normalisation statistics come from the training split only. Steps are stored (parquet); a window
is cut only when the loader asks for it, and never across an episode, a dropped step or a masked one.

A data set is self-describing: ``info.json`` (every column's dtype, unit, description and source,
the spec, where every file is, what was missing), ``episodes.parquet`` (one row per episode: the
run, source file, sha256, time range, real or synthetic, the vehicle, steps masked or dropped,
records quarantined at ingest, split), ``stats.json`` per set (min, max, mean, std, count,
percentiles of the training split) and a data card (``README.md``); ``--format lerobot`` writes
the same steps as a LeRobot v3.0 data set beside it.
"""

from __future__ import annotations

import datetime as dt
import fnmatch
import json
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from analysis.dataspec import SPECS_DIR, DatasetSpec, expert_spec, load_spec
from analysis.frames import AnalysisError
from analysis.steps import TRIGGER_DISTANCE_M, episodes, run_steps, spec_steps
from workbench import __version__
from workbench.core.config import signed_slope
from workbench.core.contract import ATTACHMENT_INTEGRITY
from workbench.core.doctor import integrity_reports
from workbench.core.features import EXTRAS, FEATURES, TARGETS, UNITS
from workbench.core.files import atomic_folder, sha256_of
from workbench.core.logfile import LogReader
from workbench.core.stats import summary_stats
from workbench.core.store import local_campaign

__all__ = ["FEATURES", "TARGETS", "UNITS", "Windows", "export", "read_info", "run_steps"]
SLOPE_CLASSES = {
    "updown": ("flat", "uphill", "downhill"),
    "cross": ("cross",),
    "pooled": ("flat", "uphill", "downhill", "cross"),
}
SPLITS = ("train", "val", "test")
TRUE = ("1", "true", "yes")


def signed_slope_deg(meta: dict[str, str]) -> float:
    """The run's slope from its metadata, signed as Table VI signs it (downhill and cross negative)."""
    return signed_slope(meta.get("slope_kind", "flat") or "flat", float(meta.get("slope_deg") or 0.0))


_VAL = (4, 11, 17)  # positions in each block of 20 runs: 14 train, 3 val, 3 test
_TEST = (8, 14, 19)


def _split(runs: list[dict[str, Any]], seed: int) -> dict[str, str]:
    """Run id -> split, stratified by slope class, slope kind and condition.

    Runs are ordered by stratum (seeded order within one) and dealt into the splits in blocks of
    20 (14 / 3 / 3), so every stratum spreads over the splits even when it holds one run.
    """
    rng = np.random.default_rng(seed)
    order: list[str] = []
    strata: dict[tuple[str, str, str], list[str]] = {}
    for r in runs:
        cls = "cross" if r["slope_kind"] == "cross" else "updown"
        strata.setdefault((cls, str(r["slope_kind"]), str(r["condition"]).zfill(2)), []).append(r["run_id"])
    for key in sorted(strata):
        ids = sorted(strata[key])
        rng.shuffle(ids)
        order += ids
    out: dict[str, str] = {}
    per_class: dict[str, int] = {}
    kinds = {r["run_id"]: ("cross" if r["slope_kind"] == "cross" else "updown") for r in runs}
    for rid in order:
        i = per_class.get(kinds[rid], 0)
        per_class[kinds[rid]] = i + 1
        pos = i % 20
        out[rid] = "val" if pos in _VAL else "test" if pos in _TEST else "train"
    return out


def _split_groups(rows: list[dict[str, Any]], spec: DatasetSpec, seed: int) -> dict[str, str]:
    """Episode id -> split, whole groups (runs, episodes, days or vehicles) at a time: the groups in
    a seeded order, the first ``test`` share to test, the next ``val`` share to val (each at least
    one group where the share is above zero), the rest to train."""
    by = spec.splits.by
    key = {"run": "run_id", "episode": "episode_id", "day": "day", "vehicle": "vehicle"}[by]
    groups = sorted({str(r[key]) for r in rows})
    rng = np.random.default_rng(seed)
    rng.shuffle(groups)
    n = len(groups)
    n_test = max(1, round(spec.splits.test * n)) if spec.splits.test > 0 else 0
    n_val = max(1, round(spec.splits.val * n)) if spec.splits.val > 0 else 0
    if n_test + n_val >= n:
        raise AnalysisError(
            f" {n} {by}(s) cannot give a train split beside {n_val} val and {n_test} test; split by episode "
            '(a spec\'s [splits] by = "episode"), cut episodes at stops or gaps, or record more',
            param="spec",
        )
    of = {g: "test" if i < n_test else "val" if i < n_test + n_val else "train" for i, g in enumerate(groups)}
    return {str(r["episode_id"]): of[str(r[key])] for r in rows}


def _integrity(reader: LogReader) -> tuple[dict[str, int], dict[str, str]]:
    """Per topic, the records ingest quarantined; and what the logs say of the vehicle."""
    quarantined: dict[str, int] = {}
    vehicle: dict[str, str] = {}
    for rep in integrity_reports(reader.attachments().get(ATTACHMENT_INTEGRITY, b"")):
        for topic, v in rep.get("topics", {}).items():
            quarantined[topic] = quarantined.get(topic, 0) + int(v.get("quarantined", 0))
        vehicle |= {str(k): str(v) for k, v in rep.get("vehicle", {}).items()}
    return quarantined, vehicle


def _run_steps(
    f: Path, spec: DatasetSpec, window: int, seen: dict[str, str]
) -> tuple[list[dict[str, Any]], list[pl.DataFrame], dict[str, Any]]:
    """The episode rows and steps of one run (empty, with the reason in ``seen``, when it gives none)."""
    digest = sha256_of(f)
    with LogReader(f) as r:
        meta = r.metadata().get("run", {})
        ingest = r.metadata().get("ingest", {})
        source = meta.get("source", "")
        if spec.runs not in ("all", source):
            seen[f.name] = f"{source or 'unlabelled'} run: the spec takes {spec.runs} runs only"
            return [], [], {}
        if not fnmatch.fnmatchcase(meta.get("run_id", f.stem), spec.match):
            seen[f.name] = f"its run id does not match the spec's {spec.match!r}"
            return [], [], {}
        try:
            rs = spec_steps(f, spec, r, digest)
        except AnalysisError as err:
            seen[f.name] = str(err).removeprefix(f"{f}: ")
            return [], [], {}
        quarantined, vehicle = _integrity(r)
    eps, between = episodes(rs.frame, spec, rs.events_ns)
    rid = meta.get("run_id", f.stem)
    topics = sorted({s.topic for s in (*spec.observations, *spec.actions)})
    synthetic = source == "sim" or str(meta.get("synthetic", "")).lower() in TRUE
    if source == "sim":
        vehicle = {
            "model": "tracked transport vehicle, virtual prototype",
            "config": meta.get("vehicle_config_hash", ""),
        }
    rows, steps = [], []
    split_eps = not spec.episodes.one_per_run
    for ep in eps:
        part = rs.frame.slice(ep.start, ep.end - ep.start)
        masked = int((~part["valid"]).sum())
        if spec.missing == "drop":
            part = part.filter(pl.col("valid"))
        eid = f"{rid}-e{ep.index:02d}" if split_eps else rid
        if part.height < window:
            seen[eid if split_eps else f.name] = (
                f"{part.height} control steps at {spec.rate_hz:g} Hz, fewer than the {window}-step window"
            )
            continue
        t0, t1 = int(part["log_time"][0]), int(part["log_time"][-1])
        rows.append(
            {
                "run_id": rid,
                "episode_id": eid,
                "condition": int(meta["condition"]) if str(meta.get("condition", "")).isdigit() else None,
                "slope_kind": meta.get("slope_kind", ""),
                "slope_deg": signed_slope_deg(meta) if source == "sim" or meta.get("slope_kind") else None,
                "steps": part.height,
                "outcome": meta.get("outcome", ""),
                "source": source,
                "sha256": digest,
                "source_file": f.name if source == "sim" else ingest.get("source_file", f.name),
                "synthetic": synthetic,
                "start_ns": t0,
                "end_ns": t1,
                "day": dt.datetime.fromtimestamp(t0 / 1e9, dt.UTC).date().isoformat(),
                "vehicle": json.dumps(vehicle, sort_keys=True) if vehicle else "",
                "masked_steps": masked if spec.missing == "mask" else 0,
                "dropped_steps": masked if spec.missing == "drop" else 0,
                "quarantined_records": sum(quarantined.get(t, 0) for t in topics),
            }
        )
        steps.append(part.with_columns(pl.lit(rid).alias("run_id"), pl.lit(eid).alias("episode_id")))
    info = {
        "sha256": digest,
        "missing": rs.missing,
        "outside_valid": rs.outside_valid,
        "between_episodes": between,
    }
    if not rows and f.name not in seen:
        seen[f.name] = f"no episode of at least {window} steps"
    return rows, steps, info


def window_ends(frame: pl.DataFrame, window: int) -> np.ndarray:
    """Row index of the last step of every window: within one episode, over consecutive grid
    steps, every step valid."""
    if frame.height == 0:
        return np.zeros(0, dtype=np.int64)
    key = frame["episode_id" if "episode_id" in frame.columns else "run_id"].to_numpy()
    step = frame["step"].to_numpy()
    ok = frame["valid"].to_numpy() if "valid" in frame.columns else np.ones(frame.height, dtype=bool)
    brk = np.r_[True, (key[1:] != key[:-1]) | (np.diff(step) != 1)]
    seg = np.cumsum(brk)  # segment number of each row
    starts = np.nonzero(brk)[0]
    pos = np.arange(frame.height) - starts[seg - 1]  # position within the segment
    bad = np.cumsum(~ok)  # a window ending at e is clean when no invalid row lies in (e - window, e]
    prior = np.where(np.arange(frame.height) >= window, bad[np.maximum(np.arange(frame.height) - window, 0)], 0)
    clean = (bad - prior) == 0
    return np.nonzero((pos >= window - 1) & clean)[0].astype(np.int64)


def export(
    campaign: str | Path,
    name: str,
    window: int = 10,
    rate_hz: float | None = None,
    seed: int = 0,
    fmt: str = "native",
    progress: bool = False,
    extras: tuple[str, ...] = (),
    spec: DatasetSpec | str | Path | None = None,
    lerobot_file_mb: float = 100.0,
) -> Path:
    """Write ``campaign/datasets/<name>/`` (and, with ``fmt="lerobot"``, a LeRobot v3.0 data set
    in its ``lerobot/`` folder); return the folder. ``spec``: a spec or its TOML file (default: the
    paper's expert spec); ``rate_hz``: the grid's rate (default: the spec's); ``extras``: the
    echo-memory inputs (``workbench.core.features.EXTRAS``) after the spec's observations;
    ``lerobot_file_mb``: the most one LeRobot data file holds (LeRobot's default, 100 MB)."""
    root = Path(local_campaign(campaign))
    if fmt not in ("native", "lerobot"):
        raise AnalysisError(f" must be native or lerobot, got {fmt!r}", param="format")
    if not name or name != Path(name).name or name.startswith("."):
        raise AnalysisError(f" {name!r}: give a plain folder name (no '/' or leading '.')", param="name")
    bad = [e for e in extras if e not in EXTRAS]
    if bad or len(set(extras)) != len(extras):
        raise AnalysisError(f" {','.join(extras)}: choose each at most once from {', '.join(EXTRAS)}", param="extras")
    base = expert_spec() if spec is None else spec if isinstance(spec, DatasetSpec) else load_spec(spec)
    sp = base.with_extras(tuple(e for e in EXTRAS if e in extras), rate_hz)
    files = sorted((root / "runs").glob("*.mcap"))
    if not files:
        raise AnalysisError(f"{root}: the campaign has no runs (nothing in {root / 'runs'})")
    if window < 1 or not 0 < sp.rate_hz <= 1000:
        raise AnalysisError(
            f" must be >= 1 step and --rate in (0, 1000] Hz, got {window} and {sp.rate_hz}", param="window"
        )
    if fmt == "lerobot" and sp.rate_hz != round(sp.rate_hz):
        raise AnalysisError(
            f" {sp.rate_hz:g}: LeRobot data sets need a whole number of frames per second", param="rate"
        )
    rows: list[dict[str, Any]] = []
    steps: list[pl.DataFrame] = []
    skipped: dict[str, str] = {}
    per_run: dict[str, dict[str, Any]] = {}
    bar = None
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=len(files), desc="dataset", unit="run", leave=False)
    for f in files:  # one hash and one open per run: metadata, then every topic in one pass
        r_rows, r_steps, r_info = _run_steps(f, sp, window, skipped)
        rows += r_rows
        steps += r_steps
        if r_rows:
            per_run[r_rows[0]["run_id"]] = r_info
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    if not rows:
        why = "; ".join(f"{k}: {v}" for k, v in list(skipped.items())[:3])
        hint = (
            "; for ingested field runs give a spec (--spec FILE.toml; examples/datasets/ has some)"
            if sp.runs == "sim"
            else ""
        )
        raise AnalysisError(f"{root}: no episode to learn from under the {sp.name} spec ({why}){hint}")
    return _write(root, name, sp, window, seed, fmt, rows, steps, skipped, per_run, lerobot_file_mb)


def read_info(folder: str | Path) -> dict[str, Any]:
    """A data set's ``info.json``, or one line saying what the folder is missing."""
    path = Path(folder) / "info.json"
    if not path.is_file():
        raise AnalysisError(f"{folder}: no info.json; give a folder written by 'workbench dataset export'")
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise AnalysisError(f"{path}: not readable as JSON ({err}); export the data set again") from None
    if info.get("format") != FORMAT:
        raise AnalysisError(f"{path}: not a {FORMAT} data set (format {info.get('format')!r}); export it again")
    return info


FORMAT = "tracked-workbench-dataset/2"


def norm(stats: dict[str, dict[str, Any]], cols: tuple[str, ...] | list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of ``cols`` from a set's stats (float32; a constant column
    gets a deviation of 1, so normalising leaves it at 0)."""
    mu = np.array([stats[c]["mean"] for c in cols], dtype=np.float32)
    sd = np.array([stats[c]["std"] for c in cols], dtype=np.float32)
    return mu, np.where(sd > 0, sd, np.float32(1.0)).astype(np.float32)


def _columns(sp: DatasetSpec, split_eps: bool, masked: bool) -> dict[str, dict[str, Any]]:
    key: dict[str, Any] = {"dtype": "string", "shape": [], "unit": None, "role": "key"}
    cols: dict[str, dict[str, Any]] = {
        "run_id": {**key, "description": "run the step belongs to (episodes.parquet)"},
        **(
            {"episode_id": {**key, "description": "episode the step belongs to (episodes.parquet)"}}
            if split_eps
            else {}
        ),
        "step": {
            "dtype": "int64",
            "shape": [],
            "unit": None,
            "role": "key",
            "description": "control step within the run, from 0"
            + (" (a gap: steps dropped)" if sp.missing == "drop" else ""),
        },
        "log_time": {
            "dtype": "int64",
            "shape": [],
            "unit": "ns",
            "role": "key",
            "description": "grid time of the step (log time of the run, ns)",
        },
        "split": {**key, "description": "train, val or test (by " + sp.splits.by + ")"},
    }
    if masked:
        cols["valid"] = {
            "dtype": "bool",
            "shape": [],
            "unit": None,
            "role": "mask",
            "description": "every stream had a usable sample at this step (masked steps hold NaN where one had none)",
        }
    for role, streams in (("feature", sp.observations), ("target", sp.actions)):
        for s in streams:
            for c in s.columns:
                cols[c] = {
                    "dtype": "float64",
                    "shape": [],
                    "unit": s.unit or None,
                    "role": role,
                    "description": s.description,
                    "source": s.source,
                    "align": s.align,
                    "max_age_s": s.max_age_s,
                }
    return cols


def _spec_info(sp: DatasetSpec) -> dict[str, Any]:
    return {
        "name": sp.name,
        "file": f"shipped: {Path(sp.path).name}" if Path(sp.path).parent == SPECS_DIR else sp.path,
        "description": sp.description,
        "runs": sp.runs,
        "missing": sp.missing,
        "episodes": sp.episodes.__dict__,
        "splits": sp.splits.__dict__,
    }


def _info(
    sp: DatasetSpec,
    name: str,
    window: int,
    seed: int,
    rows: list[dict[str, Any]],
    episodes_df: pl.DataFrame,
    skipped: dict[str, str],
    per_run: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """info.json before its sets and files are added: what the data set is and how it was made."""
    expert = sp.splits.stratify == "slope"
    cols = _columns(sp, not sp.episodes.one_per_run, sp.missing == "mask")
    feats, targets = sp.features, sp.targets
    synthetic = sum(1 for r in rows if r["synthetic"])
    streams = (*sp.observations, *sp.actions)
    return {
        "format": FORMAT,
        "name": name,
        "synthetic": synthetic == len(rows),
        "source": _source_text(sp, rows),
        "workbench_version": __version__,
        "features": list(feats),
        "units": [cols[f]["unit"] for f in feats],
        **({"trigger_distance_m": TRIGGER_DISTANCE_M} if any(f in EXTRAS for f in feats) else {}),
        "targets": list(targets),
        "target_units": [cols[f]["unit"] for f in targets],
        "columns": cols,
        "window": window,
        "rate_hz": sp.rate_hz,
        "alignment": "hold (last sample at or before each grid time), no tolerance"
        if expert
        else "per stream (columns: align, max_age_s)",
        "seed": seed,
        "files": {"episodes": "episodes.parquet", "card": "README.md", "sets": {}},
        "sources": {rid: v["sha256"] for rid, v in per_run.items()},
        "not_used": skipped,
        "sets": {},
        "spec": _spec_info(sp),
        "episodes": {"total": len(rows), "real": len(rows) - synthetic, "synthetic": synthetic},
        "missing": {
            "rule": sp.missing,
            "steps": {s.name: sum(v["missing"].get(s.name, 0) for v in per_run.values()) for s in streams},
            "outside_valid": {
                s.name: sum(v["outside_valid"].get(s.name, 0) for v in per_run.values()) for s in streams if s.valid
            },
            "between_episodes": sum(v["between_episodes"] for v in per_run.values()),
            "masked": int(episodes_df["masked_steps"].sum()),
            "dropped": int(episodes_df["dropped_steps"].sum()),
        },
    }


def _write_set(
    folder: Path, cls: str, part: pl.DataFrame, sp: DatasetSpec, window: int, sort_by: list[str]
) -> tuple[dict[str, str], dict[str, int]]:
    """One set's train/val/test Parquet and its stats.json (from the training split's complete
    steps); its files and windows per split."""
    train = part.filter(pl.col("split") == "train")
    if "valid" in part.columns:
        train = train.filter(pl.col("valid"))
    stats = {c: summary_stats(train[c].to_numpy()) for c in (*sp.features, *sp.targets)}
    (folder / cls).mkdir()
    paths, windows = {}, {}
    for s in SPLITS:
        frame = part.filter(pl.col("split") == s).sort(*sort_by)
        frame.write_parquet(folder / cls / f"{s}.parquet")
        paths[s] = f"{cls}/{s}.parquet"
        windows[s] = int(window_ends(frame, window).size)
    (folder / cls / "stats.json").write_text(json.dumps(stats, indent=1))
    return {**paths, "stats": f"{cls}/stats.json"}, windows


def _write(
    root: Path,
    name: str,
    sp: DatasetSpec,
    window: int,
    seed: int,
    fmt: str,
    rows: list[dict[str, Any]],
    steps: list[pl.DataFrame],
    skipped: dict[str, str],
    per_run: dict[str, dict[str, Any]],
    lerobot_file_mb: float = 100.0,
) -> Path:
    """The data set's files from its episodes' rows and steps."""
    expert = sp.splits.stratify == "slope"
    split_eps = not sp.episodes.one_per_run
    key = "episode_id"
    split = _split(rows, seed) if expert else _split_groups(rows, sp, seed)
    episodes_df = pl.DataFrame(rows).with_columns(pl.col(key).replace_strict(split).alias("split"))
    order = ["run_id", *(["episode_id"] if split_eps else []), "step", "log_time", "split"]
    all_steps = pl.concat(steps).with_columns(pl.col(key).replace_strict(split).alias("split"))
    all_steps = all_steps.select(*order, *(["valid"] if sp.missing == "mask" else []), *sp.features, *sp.targets)
    sets: dict[str, tuple[str, ...] | None] = dict(SLOPE_CLASSES) if expert else {"pooled": None}
    kinds = {r[key]: r["slope_kind"] for r in rows}
    asked = {"train": 1.0, "val": 1.0 if expert else sp.splits.val, "test": 1.0 if expert else sp.splits.test}
    out = root / "datasets" / name
    with atomic_folder(out) as tmp:
        info = _info(sp, name, window, seed, rows, episodes_df, skipped, per_run)
        episodes_df.write_parquet(tmp / "episodes.parquet")
        for cls, allowed in sets.items():
            chosen = [e for e in split if allowed is None or kinds[e] in allowed]
            ids = {s: sorted(e for e in chosen if split[e] == s) for s in SPLITS}
            if not any(ids.values()):
                continue
            empty = [s for s in SPLITS if not ids[s] and asked[s] > 0]
            if empty:
                unit = (
                    "runs); simulate more runs" if expert else "episodes); record more, or change the spec's [splits]"
                )
                raise AnalysisError(
                    f"{root}: the {cls} data set's {empty[0]} split would be empty "
                    f"({sum(len(v) for v in ids.values())} {unit}"
                )
            part = all_steps.filter(pl.col(key if split_eps else "run_id").is_in(chosen))
            info["files"]["sets"][cls], windows = _write_set(tmp, cls, part, sp, window, order[: 3 if split_eps else 2])
            lens = episodes_df.filter(pl.col(key).is_in(chosen))
            info["sets"][cls] = {
                "runs": ids,
                "steps": {s: int(lens.filter(pl.col("split") == s)["steps"].sum()) for s in SPLITS},
                "windows": windows,
            }
        if fmt == "lerobot":
            from analysis.lerobot import write_lerobot  # noqa: PLC0415

            pooled = info["sets"]["pooled"]["runs"]
            ordered = [e for s in SPLITS for e in pooled[s]]
            task = sp.task or sp.description or sp.name
            write_lerobot(
                tmp / "lerobot",
                all_steps,
                episodes_df,
                ordered,
                int(sp.rate_hz),
                sp.features,
                sp.targets,
                None if expert else {e: task for e in ordered},  # the expert's tasks: by slope kind
                "tracked_transport_vehicle" if expert else sp.robot or "unknown",
                file_mb=lerobot_file_mb,
            )
            info["files"]["lerobot"] = "lerobot/"
        (tmp / "info.json").write_text(json.dumps(info, indent=1))
        (tmp / "README.md").write_text(data_card(info, episodes_df))
    return out


def _source_text(sp: DatasetSpec, rows: list[dict[str, Any]]) -> str:
    if sp.splits.stratify == "slope":
        return "simulated runs of the tracked-vehicle virtual prototype (sims/), driven by the expert controller"
    real = sorted({r["source_file"] for r in rows if not r["synthetic"]})
    syn = sorted({r["run_id"] for r in rows if r["synthetic"]})
    parts = []
    if real:
        parts.append(f"real logs ({', '.join(real)})")
    if syn:
        parts.append(f"{len(syn)} synthetic runs ({', '.join(syn[:3])}{', ...' if len(syn) > 3 else ''})")
    return " and ".join(parts) + f", under the spec {sp.name}"


def _card_what(info: dict[str, Any], episodes: pl.DataFrame) -> list[str]:
    """The card's opening: real or synthetic, and from what."""
    if "spec" not in info or info["spec"]["splits"].get("stratify") == "slope":
        return [
            "**Synthetic.** Every step comes from a simulated run of the tracked transport vehicle's virtual prototype",
            "(pybullet, soil forces of the paper's Table IV), driven by the expert controller (Table I, Algorithm I).",
            "No field data is in it.",
        ]
    ep = info["episodes"]
    label = "Real" if not ep["synthetic"] else "Synthetic" if not ep["real"] else "Real and synthetic"
    what = [
        f"**{label}.** {ep['real']} episodes from real logs, {ep['synthetic']} from synthetic runs: {info['source']}."
    ]
    return what + ([info["spec"]["description"]] if info["spec"]["description"] else [])


def _card_made(info: dict[str, Any], episodes: pl.DataFrame) -> list[str]:
    """How the data set was made: grid, alignment, spec, what was missing, masked and dropped."""
    lines = [
        f"- {episodes.height} episodes of {episodes['run_id'].n_unique()} runs, control grid {info['rate_hz']:g} Hz, "
        f"window {info['window']} steps, split seed {info['seed']}",
        f"- alignment: {info['alignment']}",
        f"- written by tracked-workbench {info['workbench_version']}; source files and their sha256 in `info.json`",
    ]
    if "spec" in info:
        sp, miss = info["spec"], info["missing"]
        lines.append(f"- spec: {sp['name']} ({sp['file'] or 'given in code'}); episodes: {sp['episodes']['split_at']}")
        counts = ", ".join(f"{k} {v}" for k, v in miss["steps"].items() if v) or "none"
        lines.append(
            f"- steps without a usable sample per stream (before {miss['rule']}): {counts}; {miss['masked']} steps "
            f"masked, {miss['dropped']} dropped, {miss['between_episodes']} in stops or gaps between episodes"
        )
        if miss.get("outside_valid"):
            lines.append(
                "- source samples outside the stream's valid range (never used): "
                + ", ".join(f"{k} {v}" for k, v in miss["outside_valid"].items())
            )
        q = int(episodes["quarantined_records"].sum()) if "quarantined_records" in episodes.columns else 0
        lines.append(f"- records quarantined at ingest on the spec's topics, in these episodes' runs: {q}")
    if info["not_used"]:
        lines.append(f"- not used: {len(info['not_used'])} (reasons in `info.json` not_used)")
    return lines


def _card_splits(info: dict[str, Any], episodes: pl.DataFrame) -> list[str]:
    """The sets and splits table, and what a split keeps together."""
    unit = "runs" if "episode_id" not in info["columns"] else "episodes"
    lines = [f"## Sets and splits ({unit} / steps / windows)", "", "| set | train | val | test |", "|---|---|---|---|"]
    for cls, v in info["sets"].items():
        cells = [f"{len(v['runs'][s])} / {v['steps'][s]} / {v['windows'][s]}" for s in SPLITS]
        lines.append(f"| {cls} | {' | '.join(cells)} |")
    by = info.get("spec", {}).get("splits", {}).get("by", "run")
    stratified = "spec" not in info or bool(info["spec"]["splits"].get("stratify"))
    if "slope_kind" in episodes.columns and episodes["slope_kind"].str.len_chars().max():
        grouped = episodes.group_by("slope_kind", "split").len().sort("slope_kind", "split")
        lines += [
            "",
            "Runs by slope kind: "
            + ", ".join(f"{r['slope_kind']} {r['split']} {r['len']}" for r in grouped.iter_rows(named=True)),
        ]
    lines += [
        "",
        f"Splits are by {by} (no {by} is in two splits)"
        + (", stratified by slope kind and condition" if stratified else "")
        + ". Normalisation statistics (`<set>/stats.json`) come from the training split only.",
    ]
    if by == "episode":
        lines.append(
            "Episodes of one run can lie in different splits: they are separate stretches of one drive, so a held-out "
            "episode is held out in time, not in place or vehicle."
        )
    return lines


def data_card(info: dict[str, Any], episodes: pl.DataFrame) -> str:
    """A short data card: what the data is, how it was made, its columns and splits, how to load it."""
    lines = [f"# Data set `{info['name']}`", "", *_card_what(info, episodes), "", *_card_made(info, episodes)]
    lines += ["", "## Columns", "", "| column | role | unit | source | description |", "|---|---|---|---|---|"]
    for name, c in info["columns"].items():
        lines.append(f"| `{name}` | {c['role']} | {c['unit'] or ''} | {c.get('source', '')} | {c['description']} |")
    lines += ["", *_card_splits(info, episodes)]
    lines += [
        "",
        "## Loading",
        "",
        "```python",
        "import json, polars as pl",
        'info = json.load(open("info.json"))',
        'train = pl.read_parquet(info["files"]["sets"]["pooled"]["train"])',
        'x, y = train.select(info["features"]).to_numpy(), train.select(info["targets"]).to_numpy()',
        "```",
        "",
    ]
    if "lerobot" in info["files"]:
        lines += [
            "`lerobot/` holds the pooled episodes as a LeRobot v3.0 data set (`observation.state`: the features above,",
            f"`action`: the {len(info['targets'])} targets, splits as episode ranges):",
            "`LeRobotDataset('local/<name>', root='lerobot')`.",
            "",
        ]
    return "\n".join(lines)


class Windows:
    """Windows of one split of one data set, cut on demand: ``(T, features)`` inputs, ``(targets,)`` targets.

    Indexing returns numpy arrays (``workbench.model.train.torch_windows`` wraps them for torch).
    """

    def __init__(
        self, folder: str | Path, slope_class: str = "pooled", split: str = "train", normalise: bool = False
    ) -> None:
        base = Path(folder)
        self.info = read_info(base)
        if slope_class not in self.info["sets"]:
            raise AnalysisError(f"{base}: no {slope_class} data set (have: {', '.join(self.info['sets'])})")
        if split not in SPLITS:
            raise AnalysisError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        self.window = int(self.info["window"])
        files = self.info["files"]["sets"][slope_class]
        self.stats: dict[str, dict[str, Any]] = json.loads((base / files["stats"]).read_text())
        stats = self.stats
        frame = pl.read_parquet(base / files[split])
        feats = list(self.info["features"])
        x = frame.select(*feats).cast(pl.Float32).to_numpy(order="c")
        targets = list(self.info["targets"])
        y = (
            frame.select(*targets).cast(pl.Float32).to_numpy(order="c")
            if targets
            else np.zeros((frame.height, 0), dtype=np.float32)  # a data set without actions
        )
        if normalise:
            mu, sd = norm(stats, feats)
            x = (x - mu) / sd
        self.x, self.y = x, y
        # Window k ends at step ends[k]; a window never spans two episodes, a dropped step or a masked one.
        self.ends = window_ends(frame, self.window)
        key = frame["episode_id" if "episode_id" in frame.columns else "run_id"].to_numpy()
        self.runs = key[self.ends] if key.size else np.zeros(0, dtype=object)  # episode (run) id of each window

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Every window at once: inputs ``(N, T, features)`` and targets ``(N, targets)`` (float32)."""
        idx = self.ends[:, None] + np.arange(1 - self.window, 1)[None, :]
        return self.x[idx], self.y[self.ends]

    def __len__(self) -> int:
        return int(self.ends.size)

    def __getitem__(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        e = int(self.ends[k])
        return self.x[e - self.window + 1 : e + 1], self.y[e]
