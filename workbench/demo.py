"""``workbench demo``: the main job end to end.

1. A small sweep on the physics prototype: the first 60 runs of ``paper-500``, which hold every
   Table I condition on every slope kind once, with seeded slopes and obstacles.
2. The paper's three field scenarios (``field-1``..``field-3``) on the test ramp.
3. A campaign of kinematic runs (one per condition), the fast backend.
4. The synthetic field-rig logs of ``sample_logs/`` ingested beside their twins, with their
   integrity reports.
5. Analysis: Table VI of the rig logs, each compared with its simulated twin, a data set, and
   the field campaign's report.
6. The Attention-LSTM and two baselines trained briefly on that data set, compared as Table V.
7. Rerun recordings: each rig log laid over its simulated twin, and the physics sweep.
Every file is checked with ``doctor``; outcomes are printed as tables.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from analysis.dataset import export
from analysis.peaks import peaks, table_md
from analysis.report import write_report
from ingest.runner import IngestedRun, ingest
from sims.campaign import run_id, simulate, write_catalog
from sims.scenario import FIELD_PRESETS, encounter
from sims.sweep import success_table, sweep
from workbench.core.config import Config, load_config
from workbench.core.doctor import doctor
from workbench.core.text import table
from workbench.viz.data import ViewError

SLOPES = (("flat", 0.0), ("uphill", 9.0), ("downhill", 7.0), ("cross", 6.0))
SAMPLE_LOGS = Path(__file__).resolve().parents[1] / "sample_logs"


RIG_GROUND = SAMPLE_LOGS / "rig-ground.toml"  # the soil (and smooth belts) the rig logs were made on
# What the self-consistency check allows: the rig logs differ from a twin on their own ground by
# their sensor noise only (sample_logs/README.md): speed within 1%, no lag beyond one 20 Hz grid
# step, and a heading error within what the rig gyro's bias integrates to over the run plus 1 deg.
RIG_GYRO_BIAS = 0.002  # rad/s, as sample_logs/make_sample_logs.py gives the rig's IMU
MAX_SPEED_ARE_PCT, MAX_LAG_S, HEADING_SLACK_DEG = 1.0, 0.05, 1.0


@dataclass(frozen=True)
class Consistency:
    """One rig log against its twin (its own commands replayed on its own ground), and against the
    nominal twin (Table IV soil) for scale."""

    scenario: str
    speed_are_pct: float
    heading_max_error_deg: float
    lag_s: float
    allowed_heading_deg: float
    nominal_heading_max_error_deg: float | None
    twin: str

    @property
    def agrees(self) -> bool:
        return (
            self.speed_are_pct <= MAX_SPEED_ARE_PCT
            and abs(self.lag_s) <= MAX_LAG_S
            and self.heading_max_error_deg <= self.allowed_heading_deg
        )

    def row(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "speed ARE %": round(self.speed_are_pct, 3),
            "heading max error deg": round(self.heading_max_error_deg, 2),
            "allowed deg": round(self.allowed_heading_deg, 2),
            "lag s": self.lag_s,
            "on Table IV soil: heading deg": "-"
            if self.nominal_heading_max_error_deg is None
            else round(self.nominal_heading_max_error_deg, 1),
            "agrees": "yes" if self.agrees else "NO",
        }


def self_consistency(rig: dict[str, str], out: Path, config: Config) -> list[Consistency]:
    """Each rig log against a twin that replays its commands on the rig's ground (physics): the
    self-consistency check of the demo, with its tolerances."""
    from sims.replay import write_twin  # noqa: PLC0415
    from workbench.twin import compare_twin  # noqa: PLC0415

    ground = load_config(str(RIG_GROUND), config)
    rows = []
    for name in sorted(rig):
        twin = out / f"{name}-rig-twin.mcap"
        write_twin(rig[name], ground, twin, "physics")
        both = compare_twin(str(twin), rig[name], ground)
        c, nominal = both.twin, both.nominal
        allowed = math.degrees(RIG_GYRO_BIAS * c.overlap_s) + HEADING_SLACK_DEG
        rows.append(
            Consistency(
                name,
                float("nan") if c.speed_are_pct is None else c.speed_are_pct,
                c.heading_max_error_deg,
                c.lag_s,
                allowed,
                None if nominal is None else nominal.heading_max_error_deg,
                str(twin),
            )
        )
    return rows


def _check(rows: list[dict[str, Any]]) -> list[str]:
    bad = []
    for r in rows:
        rep = doctor(r["path"])
        r["doctor"] = "OK" if rep.ok else "FAIL"
        if not rep.ok:
            bad.append(rep.verdict)
    return bad


def _train_models(ds: Path, config: Config, quick: bool) -> list[dict[str, Any]]:
    from workbench.model.train import TrainOptions, train  # noqa: PLC0415 - torch only when asked

    opts = TrainOptions(slope_class="pooled", epochs=3 if quick else 25, patience=5, stride=5)
    rows = []
    for name in ("attention_lstm", "lstm", "ridge"):
        m = train(ds, name, opts, config=config, progress=True)
        rows.append(
            {
                "model": m.label,
                "test ARE %": m.test["are_pct"],
                "test loss": m.test["loss"],
                "test MAE rad/s": m.test["mae"],
                "test RMSE rad/s": m.test["rmse"],
                "epochs": m.epochs_run,
                "train s": m.train_seconds,
                "checkpoint": m.checkpoint,
            }
        )
    return sorted(rows, key=lambda r: r["test ARE %"])


def _recordings(out: Path, config: Config, twins: dict[str, str], rig: dict[str, str]) -> list[Path]:
    from workbench.viz.recording import build_campaign, build_run, save  # noqa: PLC0415

    made = []
    for name in sorted(set(rig) & set(twins)):
        rec, bp, _, _ = build_run(twins[name], config, compare=rig[name])
        made.append(save(rec, bp, out / "recordings" / f"{name}-sim-vs-rig.rrd"))
    rec, bp, _, _ = build_campaign(out / "physics", config)
    made.append(save(rec, bp, out / "recordings" / "physics-sweep.rrd"))
    return made


def _kinematic_runs(out: Path, config: Config, quick: bool) -> list[dict[str, Any]]:
    """Step 3: one kinematic run per expert condition, catalogued and shown."""
    print(f"\n3/7 kinematic runs, one per condition -> {out / 'kinematic'}")
    runs_dir = out / "kinematic" / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    conditions = (1, 4, 8, 14, 15) if quick else range(1, 16)
    kin_rows = []
    for i, cond in enumerate(tqdm(conditions, desc="kinematic runs", unit="run", file=sys.stderr)):
        kind, slope = SLOPES[i % len(SLOPES)]
        sc = encounter(cond, kind, slope, seed=i, config=config)
        kin_rows.append(simulate(sc, runs_dir / f"{run_id(sc, 'kinematic')}.mcap", config, "kinematic"))
    write_catalog(kin_rows, out / "kinematic")
    print(
        table(
            kin_rows,
            [
                "run_id",
                "condition",
                "slope_kind",
                "slope_deg",
                "outcome",
                "min_clearance_m",
                "dse_max",
                "time_s",
                "doctor",
            ],
        )
    )
    return kin_rows


def _ingest_samples(out: Path) -> list[IngestedRun]:
    """Step 4: the sample rig logs ingested beside their twins, what each kept shown."""
    print(f"\n4/7 ingest sample_logs/ (synthetic field-rig logs, beside their twins) -> {out / 'field'}")
    ingested = ingest([str(SAMPLE_LOGS)], out / "field", progress=False)
    for r in ingested:
        if r.status != "ingested":
            print(f"  {r.run_id}: {r.status} {r.error or ''}")
            continue
        print(
            f"  {r.run_id} -> {r.path}: {r.records_read} records read, {r.records_written} written, "
            f"{r.records_quarantined} quarantined; balanced: {r.balanced}"
        )
        for rep in r.reports:
            topics = ", ".join(f"{t} {v['written']}" for t, v in rep["topics"].items())
            offset = "" if rep.get("clock_offset_s") is None else f", clock offset {rep['clock_offset_s']:+.3f} s"
            print(f"    {rep['source_file']} ({rep['format']}{offset}): {topics}")
    return ingested


def run_demo(out: Path, config: Config, quick: bool = False) -> int:
    workers = os.cpu_count() or 1
    n_physics = 15 if quick else 60
    print(f"1/7 physics sweep: the first {n_physics} runs of paper-500 on {workers} workers -> {out / 'physics'}")
    physics = sweep("paper-500", out / "physics", config, backend="physics", workers=workers, limit=n_physics).rows
    bad = _check(physics)
    print(table(success_table(physics)))

    print(f"\n2/7 field scenarios on the test ramp -> {out / 'field'}")
    field_rows = []
    for name in FIELD_PRESETS:
        field_rows += sweep(name, out / "field", config, backend="physics", workers=1, progress=False).rows
    bad += _check(field_rows)
    for r in field_rows:
        r["scenario_text"] = FIELD_PRESETS[r["scenario"].rsplit("-s", 1)[0]][3]
    print(table(field_rows, ["run_id", "scenario_text", "outcome", "min_clearance_m", "dse_max", "time_s", "doctor"]))

    kin_rows = _kinematic_runs(out, config, quick)
    bad += _check(kin_rows)
    ingested = _ingest_samples(out)
    ingest_rows = [{"path": r.path} for r in ingested if r.status == "ingested"]
    bad += _check(ingest_rows)

    print(
        "\n5/7 analysis: Table VI of the rig logs; each rig log against its simulated twin (a self-consistency "
        "check: the rig logs are made by this simulator, so agreement is expected, not a validation); a data set"
    )
    rig = {r.run_id.removesuffix("-rig"): r.path for r in ingested if r.status == "ingested"}
    cols = [peaks(rig[name], config) for name in sorted(rig)]
    if cols:
        print(table_md(cols))
    consistency = self_consistency(rig, out / "field" / "twins", config)
    print(
        f"  each rig log's commands replayed on its own ground ({RIG_GROUND.name}); allowed: speed ARE <= "
        f"{MAX_SPEED_ARE_PCT:g}%, |lag| <= {MAX_LAG_S:g} s, heading error <= the rig gyro's bias over the run + "
        f"{HEADING_SLACK_DEG:g} deg; the last column is the nominal twin (Table IV soil), for scale"
    )
    print(table([c.row() for c in consistency]))
    twins = {c.scenario: c.twin for c in consistency}
    ds = export(out / "physics", "demo")
    print(f"data set: {ds} (see its README.md and info.json)")
    rep = write_report(out / "field", config)
    print(f"report: {rep / 'report.md'} and {rep / 'report.html'}")

    print(f"\n6/7 learned controller: the Attention-LSTM and two baselines on {ds.name} (brief training)")
    try:
        print(table(_train_models(ds, config, quick)))
    except ImportError as err:
        print(f"  skipped: {err.name} is not installed (pip install 'tracked-workbench[model]')")

    print(f"\n7/7 rerun recordings -> {out / 'recordings'}")
    try:
        recordings = _recordings(out, config, twins, rig)
    except ViewError as err:
        print(f"  skipped: {err}")
        recordings = []
    for path in recordings:
        print(f"  {path}")
    if recordings:
        print(f"open one with: rerun {recordings[0]}  (pip install rerun-sdk brings the viewer)")

    every = physics + field_rows + kin_rows + ingest_rows
    sims = physics + field_rows + kin_rows
    ok = sum(r["outcome"] == "success" for r in sims)
    print(f"\n{ok}/{len(sims)} simulated runs succeeded; doctor: {len(every) - len(bad)}/{len(every)} files sound")
    for verdict in bad:
        print(f"  {verdict}")
    disagree = [c.scenario for c in consistency if not c.agrees]
    if disagree:
        print(
            f"self-consistency: {', '.join(disagree)} disagree with their twins beyond the rig's noise (table in 5/7)"
        )
    print(f"Catalogues: {out}/*/catalog.parquet. Open any run in rerun or Foxglove, e.g. {field_rows[0]['path']}")
    return 0 if not bad and not disagree else 1
