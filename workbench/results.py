"""Results that rerun themselves: each document in ``docs/results/`` made from a spec.

A spec, ``docs/results/specs/NAME.toml``, lists the workbench commands that produce a document's
numbers (each run with ``--json``; ``{work}`` (this spec's folder), ``{root}`` (the folder every spec
shares), ``{workers}``, ``{executor}`` and ``{address}`` are filled in), and ``docs/results/specs/NAME.md`` is the document's text with ``{{ path }}``
placeholders into what the commands printed (``{{ path:.3f }}`` formats a number, ``{{ path |
table }}`` writes a list of rows as a markdown table, ``{{ path | count key=value }}`` counts
rows). Derived summaries (``[derive]``) add what a document needs beyond the commands' own JSON
(success counts with their Wilson interval, tables by condition and slope kind).

``workbench results run NAME`` runs the commands (resumable: a step already done with the same
command and fingerprint is kept) and writes ``docs/results/NAME.json`` with the commit, the
fingerprint, date, machine and wall time; ``workbench results render`` writes the documents from
their JSON; ``workbench results check`` fails when a document is not what its JSON renders to,
when its fingerprint is not today's (unless it is marked historical), or when the README's
results block is not the one the current JSON renders. A template with no spec (``specs/NAME.md``
alone) is *gathered*: rendered from the JSON of the documents it quotes, current while each of
them is (``closed-loop.md`` gathers every closed-loop test-set result).

The fingerprint is a digest of what determines a simulated number: the simulator's code (``sims/``
and the core modules it runs: expert, drive, controller, stability, kinematics, configuration, the
run writer) and the effective vehicle, drive, soil, sensor, stability and expert configuration. A
spec may name input files (field logs) whose bytes join it, and more code (its analyses) that
joins it: such a document also keeps the simulator's own fingerprint and its code's digest, and
stays current across a simulator change that runs the same while its code is as it was.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from workbench import simd_pinned
from workbench.core.config import Config, load_config
from workbench.core.errors import WorkbenchError
from workbench.core.files import read_toml, sha256_of, write_text_atomic
from workbench.core.stats import wilson

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
SPECS = RESULTS / "specs"
README = ROOT / "README.md"
README_BEGIN, README_END = "<!-- results:begin -->", "<!-- results:end -->"
EQUIVALENCE = RESULTS / "equivalence.json"  # simulator fingerprints whose runs are the same (workbench/behaviour.py)

# What determines a simulated number (docs/results/README.md says so too).
SIMULATOR_CODE = (
    "sims/*.py",
    "workbench/core/config.py",
    "workbench/core/controller.py",
    "workbench/core/drive.py",
    "workbench/core/expert.py",
    "workbench/core/features.py",
    "workbench/core/kinematics.py",
    "workbench/core/motor.py",
    "workbench/core/stability.py",
    "ingest/simrun.py",
)
CONFIG_SECTIONS = ("vehicle", "drive", "motor", "soil", "sensors", "stability", "expert")
HEADER = re.compile(r"<!-- results: (?P<kind>current|historical|gathered)(?P<rest>[^>]*)-->")
PLACEHOLDER = re.compile(
    r"\{\{\s*(?P<path>(?:[\w.\-]|\[[^\]]*\])+)\s*(?::(?P<fmt>[^|}]+))?\s*(?:\|\s*(?P<filter>[^}]+))?\}\}"
)


class ResultsError(WorkbenchError):
    """A spec that does not parse, a step that failed, a document that is not current."""


@dataclass(frozen=True)
class Step:
    name: str
    argv: tuple[str, ...]


@dataclass(frozen=True)
class Spec:
    name: str
    title: str
    steps: tuple[Step, ...]
    derive: dict[str, str]  # summary name -> "deriver step"
    inputs: tuple[str, ...] = ()  # input files (their digest is checked where they are present)
    config: str | None = None  # a --config file every step runs with
    code: tuple[str, ...] = ()  # more code (globs) whose text joins the fingerprint


@dataclass(frozen=True)
class Finding:
    document: str
    problem: str


@dataclass
class CheckReport:
    current: list[str] = field(default_factory=list)
    historical: list[str] = field(default_factory=list)
    problems: list[Finding] = field(default_factory=list)
    notes: list[Finding] = field(default_factory=list)  # what could not be checked here, and why

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_json(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "current": self.current,
            "historical": self.historical,
            "problems": [{"document": p.document, "problem": p.problem} for p in self.problems],
            "notes": [{"document": p.document, "note": p.problem} for p in self.notes],
        }


# ------------------------------------------------------------------------------ fingerprint


def _rel(path: Path) -> str:
    """A path as the repository names it (relative to its root where it lies inside)."""
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def code_files(patterns: tuple[str, ...] = SIMULATOR_CODE) -> list[Path]:
    return sorted({p for pat in patterns for p in ROOT.glob(pat) if p.is_file()})


def fingerprint(config: Config, code: tuple[str, ...] = ()) -> str:
    """The digest (16 hex digits) of the simulator's code (and ``code``) and its configuration."""
    h = hashlib.sha256()
    for p in code_files((*SIMULATOR_CODE, *code)):
        h.update(p.relative_to(ROOT).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    conf = config.to_dict()
    h.update(json.dumps({k: conf.get(k) for k in CONFIG_SECTIONS}, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def inputs_digest(inputs: tuple[str, ...]) -> str | None:
    """The digest of a spec's input files (paths as the spec names them, relative to the
    repository), or None where one is absent (a checkout without ../shared/field_logs)."""
    h = hashlib.sha256()
    for name in inputs:
        path = ROOT / name
        if not path.is_file():
            return None
        h.update(name.encode() + b"\0" + sha256_of(path).encode() + b"\0")
    return h.hexdigest()[:16]


# ------------------------------------------------------------------------------ equivalence


def _canon_id() -> str:
    """Which fixed runs the digests are of (an entry made with another list is not comparable)."""
    from workbench.behaviour import canon_id  # noqa: PLC0415 - DEFERRED: the fixed runs only when asked

    return canon_id()


def equivalences() -> dict[str, str]:
    """Simulator fingerprint -> behaviour digest, as ``results equivalence`` recorded them over
    today's list of fixed runs."""
    if not EQUIVALENCE.is_file():
        return {}
    try:
        data = json.loads(EQUIVALENCE.read_text())
        entries = data.get("entries", [])
        known = {str(e["fingerprint"]): str(e["digest"]) for e in entries if e.get("canon") == data.get("canon")}
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError) as err:
        raise ResultsError(f"{_rel(EQUIVALENCE)}: not an equivalence record ({err}); restore it from git") from None
    return known if data.get("canon") == _canon_id() else {}


def same_behaviour(made: str | None, today: str) -> str | None:
    """The behaviour digest both fingerprints share (None where either is unrecorded or they differ)."""
    known = equivalences()
    if made is None or made not in known or known.get(today) != known[made]:
        return None
    return known[made]


_PROBE = """
import json, sys
from workbench._behaviour_probe import behaviour_digest
from workbench.core.config import Config
from workbench.results import fingerprint
d = behaviour_digest(int(sys.argv[1]))
print(json.dumps({"fingerprint": fingerprint(Config()), "digest": d.digest}))
"""


def _digest_at(commit: str, workers: int) -> tuple[str, str, str]:
    """(fingerprint, digest, commit) of the simulator at ``commit``: today's fixed runs on that
    commit's code, in a temporary git worktree."""
    try:
        full = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--verify", f"{commit}^{{commit}}"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        raise ResultsError(
            f"{commit}: not a commit of this repository (give a hash from git log)", param="at"
        ) from None
    tmp = Path(tempfile.mkdtemp(prefix="workbench-at-"))
    tree = tmp / "tree"
    try:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), full], capture_output=True, check=True
        )
        if not (tree / "workbench" / "results.py").is_file():
            raise ResultsError(
                f"{commit}: has no workbench/results.py, so its documents carry no fingerprint", param="at"
            )
        shutil.copy(ROOT / "workbench" / "behaviour.py", tree / "workbench" / "_behaviour_probe.py")
        env = {**os.environ, "PYTHONPATH": str(tree)}
        p = subprocess.run(
            [sys.executable, "-c", _PROBE, str(workers)], cwd=tree, env=env, capture_output=True, text=True, check=False
        )
        if p.returncode != 0:
            last = (p.stderr.strip().splitlines() or ["no output"])[-1]
            raise ResultsError(f"{commit}: its simulator could not run the fixed runs ({last})", param="at")
        out = json.loads(p.stdout.strip().splitlines()[-1])
        return str(out["fingerprint"]), str(out["digest"]), full[:12]
    finally:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True, check=False
        )
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass(frozen=True)
class Equivalence:
    """One entry of the equivalence record: the simulator's fingerprint and the behaviour digest
    of the fixed runs on that code, and the other fingerprints that run the same."""

    fingerprint: str
    digest: str
    canon: str
    commit: str
    date: str
    wall_s: float
    runs: int
    same_as: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "same_as": list(self.same_as)}


def record_equivalence(workers: int = 2, progress: bool = True, at: str | None = None) -> Equivalence:
    """Digest the simulator (workbench/behaviour.py's fixed runs) and record it under its
    fingerprint: today's code, or the code at commit ``at`` (the commit a document was made at)."""
    from workbench.behaviour import CANON, behaviour_digest  # noqa: PLC0415 - DEFERRED: runs the simulator

    t0 = time.perf_counter()
    last: dict[str, Any] | None = None
    if at is None:
        fp = fingerprint(Config())
        bd = behaviour_digest(workers, (lambda line: print(line, file=sys.stderr)) if progress else None)
        digest, commit, last = bd.digest, _commit(), bd.to_json()
    else:
        fp, digest, commit = _digest_at(at, workers)
    known = equivalences()
    if fp in known and known[fp] != digest:
        raise ResultsError(
            f"{_rel(EQUIVALENCE)} records digest {known[fp]} for fingerprint {fp}, the runs give "
            f"{digest}: the simulator is not deterministic, or the record was edited by hand"
        )
    data = json.loads(EQUIVALENCE.read_text()) if EQUIVALENCE.is_file() else {}
    canon = _canon_id()
    entries = [e for e in data.get("entries", []) if e.get("canon") == canon and e.get("fingerprint") != fp]
    date, wall = datetime.now(UTC).strftime("%Y-%m-%d"), round(time.perf_counter() - t0, 1)
    entry = {"fingerprint": fp, "digest": digest, "canon": canon, "commit": commit, "date": date, "wall_s": wall}
    entries.append(entry)
    body = {
        "about": "simulator fingerprints (workbench/results.py) with the behaviour digest of the runs "
        "workbench/behaviour.py lists; equal digests: the code changed, no run did ('workbench results equivalence')",
        "canon": canon,
        "runs": [c.name for c in CANON],
        "entries": entries,
        "last": last if last is not None else data.get("last"),
    }
    write_text_atomic(EQUIVALENCE, json.dumps(body, indent=1) + "\n")
    shares = sorted(f for f, d in equivalences().items() if d == digest and f != fp)
    return Equivalence(fp, digest, canon, commit, date, wall, len(CANON), tuple(shares))


# ------------------------------------------------------------------------------ specs


def spec_names() -> list[str]:
    return sorted(p.stem for p in SPECS.glob("*.toml"))


def gathered_names() -> list[str]:
    """Documents gathered from others' JSON: a template ``specs/NAME.md`` with no ``NAME.toml``
    (the README's results block is one too, kept in the README)."""
    return sorted(p.stem for p in SPECS.glob("*.md") if p.stem != "README" and not (SPECS / f"{p.stem}.toml").is_file())


def quoted(template: str) -> list[str]:
    """The documents a template quotes: the first name of each placeholder's path."""
    return sorted({re.split(r"[.\[]", m["path"], maxsplit=1)[0] for m in PLACEHOLDER.finditer(template)})


def load_spec(name: str) -> Spec:
    path = SPECS / f"{name}.toml"
    if not path.is_file() and name in gathered_names():
        sources = ", ".join(quoted((SPECS / f"{name}.md").read_text()))
        raise ResultsError(
            f"{name} is gathered from other documents ({sources}): run those, then 'workbench results render'"
        )
    if not path.is_file():
        known = ", ".join(spec_names()) or "none"
        raise ResultsError(f"no results spec {_rel(path)} (specs: {known})")
    raw = read_toml(path, "results spec", ResultsError)
    steps = []
    for i, s in enumerate(raw.get("step", [])):
        if not isinstance(s, dict) or not isinstance(s.get("name"), str) or not isinstance(s.get("run"), str):
            raise ResultsError(f"{path}: step {i + 1} needs a name and a run command (a string)")
        steps.append(Step(s["name"], tuple(shlex.split(s["run"]))))
    if not steps:
        raise ResultsError(f"{path}: a spec needs at least one [[step]]")
    derive = raw.get("derive", {})
    if not isinstance(derive, dict) or not all(isinstance(v, str) for v in derive.values()):
        raise ResultsError(f'{path}: [derive] maps a summary name to "DERIVER STEP"')
    for key, value in derive.items():
        kind, _, step = value.partition(" ")
        if kind not in DERIVERS or step not in {s.name for s in steps}:
            raise ResultsError(
                f"{path}: [derive] {key} = {value!r}: derivers are {', '.join(DERIVERS)}, steps "
                f"{', '.join(s.name for s in steps)}"
            )
    return Spec(
        name,
        str(raw.get("title", name)),
        tuple(steps),
        dict(derive),
        tuple(str(x) for x in raw.get("inputs", [])),
        raw.get("config"),
        tuple(str(x) for x in raw.get("code", [])),
    )


def spec_fingerprint(spec: Spec) -> str:
    return fingerprint(spec_config(spec), spec.code)


def made_with(spec: Spec) -> dict[str, str]:
    """What a document or a step records of the code that made it: the fingerprint, and for a
    spec with code of its own the simulator's fingerprint and that code's digest."""
    fp = spec_fingerprint(spec)
    if spec.code and not spec.config:
        return {"fingerprint": fp, "simulator": fingerprint(spec_config(spec)), "code": code_digest(spec) or ""}
    return {"fingerprint": fp}


def runs_the_same(spec: Spec, made: dict[str, Any], today: dict[str, str]) -> str | None:
    """The behaviour digest that today's code (``today``: ``made_with(spec)``) shares with the
    code ``made`` records, or None: the simulator's change runs the same (``results
    equivalence``), and a spec's own code, where it has some, is unchanged. A spec with its own
    configuration: None."""
    if spec.config is not None or made.get("code") != today.get("code"):
        return None
    key = "simulator" if spec.code else "fingerprint"
    return same_behaviour(made.get(key), today[key])


def code_digest(spec: Spec) -> str | None:
    """The digest of a spec's own code (``code``: its analyses, ingest) apart from the simulator's,
    or None where it names none. A document keeps it beside its fingerprint, so that a change to
    the simulator that leaves every run as it was (``results equivalence``) keeps it current
    while its own code is the same."""
    if not spec.code:
        return None
    h = hashlib.sha256()
    simulator = set(code_files())
    for p in code_files(spec.code):
        if p not in simulator:
            h.update(p.relative_to(ROOT).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def spec_config(spec: Spec) -> Config:
    return load_config(str(ROOT / spec.config)) if spec.config else Config()


# ------------------------------------------------------------------------------ derived summaries


def sweep_summary(out: dict[str, Any]) -> dict[str, Any]:
    """A sweep's success with its interval, by condition and slope kind, per slope kind, and its
    failures (from ``sim sweep --json``)."""
    from sims.sweep import success_table  # noqa: PLC0415

    rows = out["rows"]
    n, ok = len(rows), sum(r["outcome"] == "success" for r in rows)
    lo, hi = wilson(ok, n)
    kinds = []
    for kind in ("flat", "uphill", "downhill", "cross"):
        sel = [r for r in rows if r["slope_kind"] == kind]
        if not sel:
            continue
        clear = sorted(float(r["min_clearance_m"]) for r in sel)
        dse = sorted(float(r["dse_max"]) for r in sel)
        slopes = [abs(float(r["slope_deg"])) for r in sel]
        kinds.append(
            {
                "slope kind": kind,
                "runs": len(sel),
                "success": f"{sum(r['outcome'] == 'success' for r in sel)}/{len(sel)}",
                "slopes (deg)": f"{min(slopes):.1f}-{max(slopes):.1f}",
                "min clearance worst / median (m)": f"{clear[0]:.3f} / {clear[len(clear) // 2]:.3f}",
                "DSE max worst / median": f"{dse[-1]:.2f} / {dse[len(dse) // 2]:.2f}",
            }
        )
    failures = [
        {
            "run": r["run_id"],
            "outcome": r["outcome"],
            "condition": r["condition"],
            "slope kind": r["slope_kind"],
            "slope (deg)": round(abs(float(r["slope_deg"])), 1),
            "min clearance (m)": round(float(r["min_clearance_m"]), 3),
        }
        for r in sorted(rows, key=lambda r: r["run_id"])
        if r["outcome"] != "success"
    ]
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    return {
        "runs": n,
        "success": ok,
        "outcomes": [{"outcome": k, "runs": v} for k, v in sorted(outcomes.items(), key=lambda kv: -kv[1])],
        "success_pct": round(100 * ok / max(1, n), 1),
        "wilson_lo_pct": round(100 * lo, 1),
        "wilson_hi_pct": round(100 * hi, 1),
        "by_condition": success_table(rows),
        "by_kind": kinds,
        "failures": failures,
        "dse_max": round(max((float(r["dse_max"]) for r in rows), default=0.0), 3),
        "simulated_s": round(sum(float(r["time_s"]) for r in rows)),
    }


def closed_loop_summary(out: dict[str, Any]) -> dict[str, Any]:
    """The model's and the expert's rows of ``evaluate closed-loop --json`` as one table."""
    rows = []
    for driver in ("model", "expert"):
        s = out.get(driver)
        if not s:
            continue
        lo, hi = s["wilson95"]
        rows.append(
            {
                "driver": driver,
                "success": f"{s['successes']}/{s['runs']}",
                "Wilson 95%": f"{100 * lo:.1f}-{100 * hi:.1f}%",
                "collisions": s["collisions"],
                "other failures": s["runs"] - s["successes"] - s["collisions"],
                "DSE margin max": f"{s['dse_margin']['max']:.3f}" if s.get("dse_margin") else "-",
            }
        )
    goal = "-"
    m, e = out.get("model"), out.get("expert")
    if m and e:
        n = int(out["runs"])
        gap = 100.0 * (e["successes"] - m["successes"]) / max(1, n)
        allowed = math.ceil(wilson(int(e["collisions"]), n)[1] * n)
        met = gap <= 2.0 and m["collisions"] <= allowed
        goal = (
            f"{'met' if met else 'missed'}: success {gap:+.1f} points from the expert's (at most 2), "
            f"{m['collisions']} collisions against at most {allowed} (the expert's {e['collisions']} and its "
            "Wilson interval's upper end)"
        )
    return {
        "table": rows,
        "above_critical_where_expert_below": out.get("model_above_critical_where_expert_below"),
        "goal": goal,
    }


def dagger_summary(out: dict[str, Any]) -> dict[str, Any]:
    """DAgger's rounds (``dagger --json``) as a table, and the round it handed out."""
    rows = [
        {
            "round": r["round"],
            "beta": r.get("beta"),
            "train windows": r.get("train_windows"),
            "epochs run (best)": f"{r.get('epochs_run')} ({r.get('best_epoch')})",
            "validation loss": f"{r['val']['loss']:.4f}" if r.get("val") else "-",
            "selection success": f"{r['select']['successes']}/{r['select']['runs']}" if r.get("select") else "-",
        }
        for r in out.get("rounds", [])
    ]
    first = (out.get("rounds") or [{}])[0]
    return {
        "table": rows,
        "chosen_round": out.get("chosen_round"),
        "first_epochs": first.get("epochs_run"),
        "first_best_epoch": first.get("best_epoch"),
    }


def table_v_summary(out: dict[str, Any]) -> dict[str, Any]:
    """``evaluate table-v --json`` as tables: per slope class every model by test ARE with its
    interval and the paper's value; what tuning tried and chose; how the fits stopped."""
    from workbench.model.registry import NETWORKS, SPECS  # noqa: PLC0415 - the models' names (torch) only when a run is summarised

    def fmt(e: dict[str, Any], digits: int) -> str:
        lo, hi = e["ci95"]
        return f"{e['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"

    tuning = out.get("tuning") or {}
    tables = {}
    for cls, rows in out["table"].items():
        tables[cls] = [
            {
                "model": SPECS[m].label,
                "ARE % [95% CI]": fmt(e["are_pct"], 2),
                "loss": fmt(e["loss"], 3),
                "paper ARE %": out["paper"].get(m, {}).get("are_pct", "-"),
                "paper loss": out["paper"].get(m, {}).get("loss", "-"),
                "chosen setting": tuning[m]["set"].split(":", 1)[1] if m in tuning else "-",
            }
            for m, e in sorted(rows.items(), key=lambda kv: kv[1]["are_pct"]["mean"])
        ]
    tried = [
        {
            "network": SPECS[m].label,
            **{
                ", ".join(f"{k}={v}" for k, v in tr["settings"].items()): f"{tr['val_are_pct']:.2f}"
                for tr in t["trials"]
            },
            "chosen": t["set"].split(":", 1)[1],
        }
        for m, t in tuning.items()
    ]
    nets = [f for f in out["fits"] if f["model"] in NETWORKS]
    epochs = [f["epochs_run"] for f in nets]
    pooled = out["table"].get("all") or next(iter(out["table"].values()))
    order = [m for m, _ in sorted(pooled.items(), key=lambda kv: kv[1]["are_pct"]["mean"]) if m in NETWORKS]
    return {
        "tables": tables,
        "best": SPECS[order[0]].label if order else "-",
        "best_are_pct": fmt(pooled[order[0]]["are_pct"], 2) if order else "-",
        "attention_are_pct": fmt(pooled["attention_lstm"]["are_pct"], 2) if "attention_lstm" in pooled else "-",
        "attention_rank": order.index("attention_lstm") + 1 if "attention_lstm" in order else "-",
        "networks": len(order),
        "tuning": tried,
        "fits": len(nets),  # the networks' fits (ridge and the lookup have no epochs)
        "capped": out.get("capped", 0),
        "epochs_min": min(epochs) if epochs else 0,
        "epochs_max": max(epochs) if epochs else 0,
        "wall_s": out["wall_s"],
        "tuning_wall_s": round(sum(t["wall_s"] for t in tuning.values()), 1),
    }


def table_vi_summary(out: dict[str, Any]) -> dict[str, Any]:
    """``analyze peaks --paper --json`` as tables: the pooled band, each experiment against its
    own Table VI value (medians, ratios, signs), the counts and the DSE trend."""
    from analysis.peaks import PaperComparison, experiment_rows, paper_rows, paper_summary  # noqa: PLC0415

    cmp = PaperComparison.from_json(out["paper"])
    own = cmp.own
    judged = [r for e in own.experiments for r in e.rows if r.judged]
    return {
        "runs": cmp.runs,
        "band": paper_rows(cmp),
        "per_experiment": experiment_rows(cmp),
        "within_own": own.within_own,
        "judged_own": own.judged_own,
        "all_judged_inside": cmp.all_judged_inside,
        "dse_medians": ", ".join(f"{v:.2f}" for v in own.dse_medians),
        "dse_trend": "rising" if own.dse_rises else "not rising",
        "dse_rise_pct": "-" if own.dse_rise_pct is None else f"{own.dse_rise_pct:+.0f}",
        "paper_dse_rise_pct": f"{own.paper_dse_rise_pct:+.0f}",
        "same_sign_majority": sum(
            2 * r.same_sign > e.runs for e in own.experiments for r in e.rows if r.judged and r.channel != "dse_max"
        ),
        "signed_judged": sum(r.channel != "dse_max" for r in judged),
        "summary": paper_summary(cmp),
        "warnings": sum(len(c["warnings"]) for c in out["runs"]),
    }


def vibration_summary(out: dict[str, Any]) -> dict[str, Any]:
    """``analyze vibration --json`` as a table, one row per run (``analysis.vibration.spectrum_rows``)."""
    from analysis.vibration import Spectrum, spectrum_rows  # noqa: PLC0415

    return {
        "table": spectrum_rows([Spectrum(**r) for r in out["runs"]]),
        "runs": {Path(r["run"]).stem: r for r in out["runs"]},
    }


DERIVERS = {
    "sweep": sweep_summary,
    "closed_loop": closed_loop_summary,
    "dagger": dagger_summary,
    "table_v": table_v_summary,
    "table_vi": table_vi_summary,
    "vibration": vibration_summary,
}


# ------------------------------------------------------------------------------ run


def _commit() -> str:
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
        )
        # the documents a run writes are not the code that made them: a change there leaves it clean
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)docs/results"],
            cwd=ROOT,
            capture_output=True,
            check=False,
        )
    except OSError:
        return "unknown (no git)"
    sha = head.stdout.strip() or "unknown"
    return sha + (" with uncommitted changes" if dirty.stdout.strip() else "")


def _machine() -> str:
    kernels = "numpy/torch kernels pinned at AVX2" if simd_pinned() else "the CPU's own numpy/torch kernels"
    return (
        f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}, Python {platform.python_version()}, "
        + kernels
    )


def _argv(step: Step, spec: Spec, work: Path, workers: int, executor: str, address: str | None) -> list[str]:
    fill = {
        "work": str(work),
        "root": str(work.parent),  # shared by every spec: campaigns two documents use are made once
        "workers": str(workers),
        "executor": executor,
        "address": address or "",
    }
    argv = [a.format(**fill) for a in step.argv]
    if spec.config and argv[:1] != ["python"]:  # a workbench command takes the spec's configuration
        argv = ["--config", str(ROOT / spec.config), *argv]
    return argv


def run(
    name: str,
    work: str | Path,
    *,
    workers: int = 2,
    executor: str = "local",
    address: str | None = None,
    fresh: bool = False,
    progress: bool = True,
) -> Path:
    """Run a spec's steps (each step's JSON kept in ``work/NAME/``, so a run resumes) and write
    ``docs/results/NAME.json``; returns its path."""
    spec = load_spec(name)
    made = made_with(spec)
    ins = inputs_digest(spec.inputs) if spec.inputs else None
    if spec.inputs and ins is None:
        missing = [i for i in spec.inputs if not (ROOT / i).is_file()]
        raise ResultsError(f"{name}: its inputs are not here ({', '.join(missing)}); run it where they are")
    folder = Path(work).expanduser() / name
    folder.mkdir(parents=True, exist_ok=True)
    steps: dict[str, Any] = {}
    timing: list[dict[str, Any]] = []
    for step in spec.steps:
        argv = _argv(step, spec, folder, workers, executor, address)
        output, wall = _step(name, spec, step.name, argv, folder / f"{step.name}.json", made, fresh, progress)
        steps[step.name] = output
        timing.append({"step": step.name, "command": _shown(argv), "wall_s": wall})
    derived = {}
    for key, value in spec.derive.items():
        kind, _, step_name = value.partition(" ")
        derived[key] = DERIVERS[kind](steps[step_name])
    result = {
        "name": name,
        "title": spec.title,
        "meta": {
            "commit": _commit(),
            **made,
            "inputs": ins,
            "date": datetime.now(UTC).strftime("%Y-%m-%d"),
            "machine": _machine(),
            "wall_s": round(sum(t["wall_s"] for t in timing), 1),  # every step's, resumed ones included
            "steps": timing,
        },
        **derived,
        "steps": steps,
    }
    return write_text_atomic(RESULTS / f"{name}.json", json.dumps(result, indent=1, sort_keys=False) + "\n")


def _step(
    name: str,
    spec: Spec,
    step_name: str,
    argv: list[str],
    done: Path,
    made: dict[str, str],
    fresh: bool,
    progress: bool,
) -> tuple[Any, float]:
    """One step's JSON output and wall time: kept from ``done`` when the same command ran there
    on this fingerprint (or code that runs the same), else run now and kept there."""
    if done.is_file() and not fresh:
        kept = json.loads(done.read_text())
        same = kept.get("fingerprint") == made["fingerprint"] or runs_the_same(spec, kept, made) is not None
        if kept.get("argv") == argv and same:
            if progress:
                how = "" if kept.get("fingerprint") == made["fingerprint"] else " (by code that runs the same)"
                print(f"{name}/{step_name}: already done ({kept['wall_s']:.0f} s), kept{how}", file=sys.stderr)
            return kept["output"], kept["wall_s"]
    if progress:
        print(f"{name}/{step_name}: {_shown(argv)}", file=sys.stderr)
    t0 = time.monotonic()
    # stdout is the step's JSON; its messages and progress (stderr) reach the user as they come
    # a step is a workbench command, or "python SCRIPT ..." (a script of this repository)
    cmd = [sys.executable, *argv[1:]] if argv[0] == "python" else [sys.executable, "-m", "workbench", *argv]
    proc = subprocess.run(
        cmd,
        stdout=subprocess.PIPE,
        stderr=None if progress else subprocess.PIPE,
        text=True,
        cwd=ROOT,
        check=False,
    )
    wall = round(time.monotonic() - t0, 1)
    try:
        output = json.loads(proc.stdout)
    except json.JSONDecodeError:
        said = (proc.stderr or "").strip().splitlines()
        raise ResultsError(
            f"{name}/{step_name}: 'workbench {_shown(argv)}' exited {proc.returncode} without JSON"
            f" ({said[-1] if said else 'its messages are above'}); fix it and run 'workbench results run "
            f"{name}' again (finished steps are kept)"
        ) from None
    write_text_atomic(done, json.dumps({"argv": argv, **made, "wall_s": wall, "output": output}))
    return output, wall


def _shown(argv: list[str]) -> str:
    return " ".join(shlex.quote(a) for a in argv)


# ------------------------------------------------------------------------------ render


def _lookup(data: Any, path: str) -> Any:
    cur = data
    for part in re.findall(r"[^.\[\]]+", path):
        if isinstance(cur, list):
            cur = cur[int(part)]
        elif isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            raise KeyError(path)
    return cur


def _table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "(none)"
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def fill(template: str, data: dict[str, Any], where: str) -> str:
    """The template with every placeholder replaced from ``data``."""

    def one(m: re.Match[str]) -> str:
        try:
            value = _lookup(data, m["path"])
        except (KeyError, IndexError, ValueError):
            raise ResultsError(f"{where}: {{{{ {m['path']} }}}} is not in the results JSON") from None
        filt = (m["filter"] or "").strip()
        if filt == "table":
            return _table(value)
        if filt.startswith("count"):
            key, _, want = filt.removeprefix("count").strip().partition("=")
            return str(sum(str(r.get(key)) == want for r in value))
        if m["fmt"]:
            return format(value, m["fmt"].strip())
        return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)

    return PLACEHOLDER.sub(one, template)


def _duration(s: float) -> str:
    m, sec = divmod(round(s), 60)
    h, m = divmod(m, 60)
    return f"{h} h {m} min" if h else (f"{m} min {sec} s" if m else f"{sec} s")


def _typed(command: str) -> str:
    """A step's command as a user types it (a workbench command, or a script run with python)."""
    return command if command.startswith("python ") else f"workbench {command}"


def render_text(name: str) -> str:
    """What ``docs/results/NAME.md`` must say, from its template and JSON (a gathered document:
    from the JSON of the documents it quotes)."""
    if name in gathered_names():
        return _gathered_text(name)
    data_path, template = RESULTS / f"{name}.json", SPECS / f"{name}.md"
    if not data_path.is_file():
        raise ResultsError(f"no {_rel(data_path)}: run 'workbench results run {name}' first")
    data = json.loads(data_path.read_text())
    meta = data["meta"]
    body = fill(template.read_text(), data, _rel(template))
    head = (
        f"<!-- results: current {name} fingerprint={meta['fingerprint']}"
        + "".join(f" {k}={meta[k]}" for k in ("simulator", "code", "inputs") if meta.get(k))
        + " -->\n"
        f"<!-- made by 'workbench results run {name}' and 'workbench results render'; edit "
        f"docs/results/specs/{name}.md, not this file -->\n"
    )
    made = (
        f"> **Current.** Made by `workbench results run {name}` on commit {meta['commit']}, simulator "
        f"fingerprint `{meta['fingerprint']}`, {meta['date']}, {meta['machine']}, wall time "
        f"{_duration(meta['wall_s'])}. Commands:\n>\n"
        + "\n".join(f"> - `{_typed(s['command'])}` ({_duration(s['wall_s'])})" for s in meta["steps"])
        + "\n"
    )
    first, _, rest = body.partition("\n")
    return f"{head}{first}\n\n{made}{rest}"


def _gathered_text(name: str) -> str:
    template = (SPECS / f"{name}.md").read_text()
    rel = f"docs/results/specs/{name}.md"
    data, sources = _made_data(), quoted(template)
    missing = [n for n in sources if n not in data]
    if missing:
        raise ResultsError(f"{rel} quotes {', '.join(missing)}, which has no JSON: 'workbench results run NAME' first")
    body = fill(template, data, rel)
    head = (
        f"<!-- results: gathered {name} from={','.join(sources)} -->\n"
        f"<!-- made by 'workbench results render' from the documents it quotes; edit {rel}, not this file -->\n"
    )
    made = (
        "> **Gathered.** Every number below is quoted from a current document of this folder, as its "
        "JSON has it: "
        + "; ".join(
            f"`{n}.md` (commit {data[n]['meta']['commit']}, fingerprint `{data[n]['meta']['fingerprint']}`, "
            f"{data[n]['meta']['date']})"
            for n in sources
        )
        + ". `workbench results check` fails when one of them is no longer current.\n"
    )
    first, _, rest = body.partition("\n")
    return f"{head}{first}\n\n{made}{rest}"


def _made_data() -> dict[str, Any]:
    """Every spec's results JSON, by name."""
    return {p.stem: json.loads(p.read_text()) for p in RESULTS.glob("*.json") if (SPECS / f"{p.stem}.toml").is_file()}


def _historical(name: str) -> bool:
    doc = RESULTS / f"{name}.md"
    m = HEADER.search(doc.read_text()) if doc.is_file() else None
    return m is not None and m["kind"] == "historical"


def render(names: list[str] | None = None) -> list[Path]:
    """Write each named document (default: every spec's but those marked historical, which keep
    their text until named or re-run) and the README's results block."""
    out = []
    for name in names or [n for n in (*spec_names(), *gathered_names()) if not _historical(n)]:
        try:
            text = render_text(name)
        except ResultsError as err:
            if names:
                raise
            print(f"docs/results/{name}.md not rendered: {err}", file=sys.stderr)  # not run yet
            continue
        out.append(write_text_atomic(RESULTS / f"{name}.md", text))
    readme = README.read_text()
    try:
        block = readme_block()
    except ResultsError as err:  # a document it quotes is not made yet: the README stays as it is
        print(f"README.md not rendered: {err}", file=sys.stderr)
        block = None
    if block is not None:
        new = _replace_block(readme, block)
        if new != readme:
            out.append(write_text_atomic(README, new))
    return out


def readme_block() -> str | None:
    """The README's results block as the current JSON renders it (``specs/README.md``)."""
    template = SPECS / "README.md"
    if not template.is_file():
        return None
    return fill(template.read_text(), _made_data(), "docs/results/specs/README.md").strip()


def _replace_block(readme: str, block: str) -> str:
    a, b = readme.find(README_BEGIN), readme.find(README_END)
    if a < 0 or b < a:
        raise ResultsError(f"README.md has no {README_BEGIN} ... {README_END} block for the results")
    return readme[: a + len(README_BEGIN)] + "\n" + block + "\n" + readme[b:]


# ------------------------------------------------------------------------------ check


def check() -> CheckReport:
    """Every document in docs/results/ current (its JSON renders to it, its fingerprint today's)
    or marked historical; the README's results block what the current JSON renders."""
    rep = CheckReport()
    for doc in sorted(RESULTS.glob("*.md")):
        if doc.name != "README.md":  # the folder's README says what it is, it is not a result
            _check_document(doc, rep)
    sample = _sample_logs_problem()
    if sample:
        rep.problems.append(Finding("sample_logs/fingerprint.json", sample))
    _check_readme(rep)
    return rep


def _check_document(doc: Path, rep: CheckReport) -> None:
    """One document: historical, or current with today's inputs, fingerprint (or the same
    behaviour) and exactly what its JSON renders."""
    text = doc.read_text()
    m = HEADER.search(text.split("\n", 3)[0] if text else "")
    rel = _rel(doc)
    if m is None:
        rep.problems.append(Finding(rel, "no '<!-- results: current|historical -->' header on its first line"))
        return
    if m["kind"] == "historical":
        rep.historical.append(rel)
        return
    if m["kind"] == "gathered":
        _check_gathered(doc, text, rep)
        return
    parts = dict(re.findall(r"(\w+)=(\S+)", m["rest"]))
    name = m["rest"].split()[0] if m["rest"].split() else ""
    if not (SPECS / f"{name}.toml").is_file():
        rep.problems.append(Finding(rel, f"marked current but there is no spec docs/results/specs/{name}.toml"))
        return
    spec = load_spec(name)
    problem = _inputs_problem(spec, parts, rel, rep) or _fingerprint_problem(spec, parts, rel, rep)
    if problem is None:
        try:
            problem = (
                None
                if render_text(name) == text
                else "differs from what its JSON renders: edit its template and run 'workbench results render'"
            )
        except ResultsError as err:
            problem = str(err)
    if problem is not None:
        rep.problems.append(Finding(rel, problem))
    else:
        rep.current.append(rel)


def _check_gathered(doc: Path, text: str, rep: CheckReport) -> None:
    """A gathered document: what the JSON of the documents it quotes renders, each of them current."""
    rel, name = _rel(doc), doc.stem
    if name not in gathered_names():
        rep.problems.append(
            Finding(rel, f"marked gathered but docs/results/specs/{name}.md is not a gathered template")
        )
        return
    stale = [n for n in quoted((SPECS / f"{name}.md").read_text()) if _doc_kind(n) != "current"]
    problem = None
    if stale:
        problem = f"quotes {', '.join(f'docs/results/{n}.md' for n in stale)}, which is not current"
    else:
        try:
            if _gathered_text(name) != text:
                problem = "differs from what the documents it quotes render: edit its template and run 'workbench results render'"
        except ResultsError as err:
            problem = str(err)
    if problem is None:
        rep.current.append(rel)
    else:
        rep.problems.append(Finding(rel, problem))


def _inputs_problem(spec: Spec, parts: dict[str, str], rel: str, rep: CheckReport) -> str | None:
    if not spec.inputs:
        return None
    have = inputs_digest(spec.inputs)
    if have is None:
        rep.notes.append(Finding(rel, "its input files are not here: their digest is not checked"))
        return None
    if parts.get("inputs") != have:
        return f"made from inputs {parts.get('inputs')}, these are {have}: run 'workbench results run {spec.name}'"
    return None


def _fingerprint_problem(spec: Spec, parts: dict[str, str], rel: str, rep: CheckReport) -> str | None:
    """None when the document was made with today's fingerprint, or with one whose runs today's
    code gives the same (a note says so); else what to do."""
    now = made_with(spec)
    today, made = now["fingerprint"], parts.get("fingerprint")
    own_code = bool(spec.code or spec.config)
    shared = None if made == today else runs_the_same(spec, parts, now)
    if shared:
        rep.notes.append(
            Finding(
                rel,
                f"made with fingerprint {made}; today's code ({today}) runs the same "
                f"(behaviour digest {shared}, {_rel(EQUIVALENCE)})",
            )
        )
        return None
    if made == today:
        return None
    return (
        f"made with fingerprint {made}, today's is {today}: run 'workbench results run {spec.name}' and "
        "'workbench results render', or mark it historical"
        + ("" if own_code else " (a change that leaves every run as it was: 'workbench results equivalence')")
    )


def _check_readme(rep: CheckReport) -> None:
    """The README's results block is what the current JSON renders, and quotes current documents only."""
    readme = README.read_text()
    if README_BEGIN not in readme:
        return
    block = readme_block()
    a, b = readme.find(README_BEGIN) + len(README_BEGIN), readme.find(README_END)
    if block is None or readme[a:b].strip() != block:
        rep.problems.append(
            Finding("README.md", "its results block is not what the current JSON renders: 'workbench results render'")
        )
    quoted_docs = re.findall(r"docs/results/([\w\-]+)\.md", readme[a:b])
    stale = [n for n in quoted_docs if _doc_kind(n) not in ("current", "gathered")]
    for n in sorted(set(stale)):
        rep.problems.append(Finding("README.md", f"its results block quotes docs/results/{n}.md, which is not current"))


def _sample_logs_problem() -> str | None:
    """Why the sample rig logs no longer match today's simulator (None when they do)."""
    path = ROOT / "sample_logs" / "fingerprint.json"
    if not (ROOT / "sample_logs").is_dir():
        return None
    try:
        made = json.loads(path.read_text()).get("fingerprint") if path.is_file() else None
    except (json.JSONDecodeError, AttributeError):
        made = None
    today = fingerprint(Config())
    if made != today and not same_behaviour(made, today):
        return (
            f"the sample rig logs were made with simulator fingerprint {made}, today's is {today}: "
            "run 'python sample_logs/make_sample_logs.py' and commit the logs"
        )
    return None


def _doc_kind(name: str) -> str | None:
    path = RESULTS / f"{name}.md"
    if not path.is_file():
        return None
    m = HEADER.search(path.read_text().split("\n", 1)[0])
    return m["kind"] if m else None


__all__ = [
    "CheckReport",
    "ResultsError",
    "check",
    "equivalences",
    "fingerprint",
    "gathered_names",
    "load_spec",
    "record_equivalence",
    "render",
    "run",
    "same_behaviour",
    "spec_names",
]
