"""``workbench demo``: the main job end to end on the kinematic backend.

A campaign of scripted encounters, one per Table I condition, cycling through the four slope
kinds; every run is written as a contract MCAP, checked with ``doctor``, and catalogued.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from sims.campaign import run_id, simulate, write_catalog
from sims.scenario import encounter
from workbench.cli import table
from workbench.core.config import Config
from workbench.core.doctor import doctor

SLOPES = (("flat", 0.0), ("uphill", 9.0), ("downhill", 7.0), ("cross", 6.0))


def run_demo(out: Path, config: Config, quick: bool = False) -> int:
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    conditions = range(1, 16) if not quick else (1, 4, 8, 14, 15)
    rows = []
    verdicts = []
    for i, cond in enumerate(tqdm(conditions, desc="kinematic runs", unit="run", file=sys.stderr)):
        kind, slope = SLOPES[i % len(SLOPES)]
        sc = encounter(cond, kind, slope, seed=i, config=config)
        path = runs_dir / f"{run_id(sc)}.mcap"
        row = simulate(sc, path, config)
        rep = doctor(path)
        row["doctor"] = "OK" if rep.ok else "FAIL"
        rows.append(row)
        verdicts.append(rep.verdict)
    catalog = write_catalog(rows, out)
    print(f"\nCampaign {out}: {len(rows)} kinematic runs, catalogue {catalog}\n")
    print("doctor:")
    for v in verdicts:
        print(f"  {v}")
    print()
    print(
        table(
            rows,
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
    ok = sum(r["outcome"] == "success" for r in rows)
    print(f"\n{ok}/{len(rows)} runs succeeded; all files sound: {all(r['doctor'] == 'OK' for r in rows)}")
    print(f"Open a run in rerun or Foxglove directly, e.g. {rows[0]['path']}")
    return 0 if all(r["doctor"] == "OK" for r in rows) else 1
