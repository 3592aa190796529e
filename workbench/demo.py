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

import os
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from analysis.compare import compare
from analysis.dataset import export
from analysis.peaks import peaks, table_md
from analysis.report import write_report
from ingest.runner import ingest
from sims.campaign import run_id, simulate, write_catalog
from sims.scenario import FIELD_PRESETS, encounter
from sims.sweep import summary, sweep
from workbench.core.config import Config
from workbench.core.doctor import doctor
from workbench.core.text import table
from workbench.viz.data import ViewError

SLOPES = (("flat", 0.0), ("uphill", 9.0), ("downhill", 7.0), ("cross", 6.0))
SAMPLE_LOGS = Path(__file__).resolve().parents[1] / "sample_logs"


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
                "model": m["label"],
                "test ARE %": m["test"]["are_pct"],
                "test loss": m["test"]["loss"],
                "test MAE rad/s": m["test"]["mae"],
                "test RMSE rad/s": m["test"]["rmse"],
                "epochs": m["epochs_run"],
                "train s": m["train_seconds"],
                "checkpoint": m["checkpoint"],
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


def run_demo(out: Path, config: Config, quick: bool = False) -> int:
    workers = os.cpu_count() or 1
    n_physics = 15 if quick else 60
    print(f"1/7 physics sweep: the first {n_physics} runs of paper-500 on {workers} workers -> {out / 'physics'}")
    physics = sweep("paper-500", out / "physics", config, backend="physics", workers=workers, limit=n_physics)
    bad = _check(physics)
    print(table(summary(physics)))

    print(f"\n2/7 field scenarios on the test ramp -> {out / 'field'}")
    field_rows = []
    for name in FIELD_PRESETS:
        field_rows += sweep(name, out / "field", config, backend="physics", workers=1, progress=False)
    bad += _check(field_rows)
    for r in field_rows:
        r["scenario_text"] = FIELD_PRESETS[r["scenario"].rsplit("-s", 1)[0]][3]
    print(table(field_rows, ["run_id", "scenario_text", "outcome", "min_clearance_m", "dse_max", "time_s", "doctor"]))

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
    bad += _check(kin_rows)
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

    print(f"\n4/7 ingest sample_logs/ (synthetic field-rig logs, beside their twins) -> {out / 'field'}")
    ingested = ingest([str(SAMPLE_LOGS)], out / "field", progress=False)
    for r in ingested:
        if r["status"] != "ingested":
            print(f"  {r['run_id']}: {r['status']} {r.get('error', '')}")
            continue
        print(
            f"  {r['run_id']} -> {r['path']}: {r['records_read']} records read, {r['records_written']} written, {r['records_quarantined']} quarantined; balanced: {r['balanced']}"
        )
        for rep in r["reports"]:
            topics = ", ".join(f"{t} {v['written']}" for t, v in rep["topics"].items())
            offset = "" if rep.get("clock_offset_s") is None else f", clock offset {rep['clock_offset_s']:+.3f} s"
            print(f"    {rep['source_file']} ({rep['format']}{offset}): {topics}")
    ingest_rows = [{"path": r["path"]} for r in ingested if r["status"] == "ingested"]
    bad += _check(ingest_rows)

    print(
        "\n5/7 analysis: Table VI of the rig logs; each rig log against its simulated twin (a self-consistency "
        "check: the rig logs are made by this simulator, so agreement is expected, not a validation); a data set"
    )
    rig = {r["run_id"].removesuffix("-rig"): r["path"] for r in ingested if r["status"] == "ingested"}
    twins = {r["scenario"].rsplit("-s", 1)[0]: r["path"] for r in field_rows}
    cols = [peaks(rig[name], config) for name in sorted(rig)]
    if cols:
        print(table_md(cols))
    comp = []
    for name in sorted(set(rig) & set(twins)):
        c = compare(twins[name], rig[name], config)
        comp.append(
            {
                "scenario": name,
                "check": "self-consistency" if not c["real_reference"] else "virtual vs real",
                "speed ARE %": c["speed_are_pct"],
                "heading max error deg": c["heading_max_error_deg"],
                "lag s": c["lag_s"],
            }
        )
    print(table(comp))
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
    print(f"Catalogues: {out}/*/catalog.parquet. Open any run in rerun or Foxglove, e.g. {field_rows[0]['path']}")
    return 0 if not bad else 1
