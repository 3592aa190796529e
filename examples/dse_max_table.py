"""The DSE maximum of every run in a campaign, as a table (and a CSV with --csv).

python examples/dse_max_table.py CAMPAIGN [--csv OUT.csv]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import polars as pl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.api import open_campaign


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign")
    ap.add_argument("--csv", help="also write the table here")
    args = ap.parse_args()
    rows = []
    for run in open_campaign(args.campaign).runs():
        dse = run.dse()
        meta = run.metadata().get("run", {})
        rows.append(
            {
                "run_id": run.run_id,
                "slope_kind": meta.get("slope_kind", ""),
                "dse_max": dse["dse"].max(),
                "limit crossings": run.events().height,
            }
        )
    table = pl.DataFrame(rows).sort("dse_max", descending=True)
    with pl.Config(tbl_rows=100):
        print(table)
    if args.csv:
        table.write_csv(args.csv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
