"""The text table the model and viz benchmarks print (their --json rows are the same dicts)."""

from __future__ import annotations

from typing import Any


def print_rows(rows: list[dict[str, Any]], digits: int = 3) -> None:
    width = max(len(r["metric"]) for r in rows)
    print(f"{'metric':{width}} {'ours':>10} {'peer':>10} {'ratio':>8}  unit")
    for r in rows:
        peer = "" if r["peer"] is None else f"{r['peer']:.{digits}f}"
        ratio = "" if r["ratio"] is None else f"{r['ratio']:.1f}x"
        print(f"{r['metric']:{width}} {r['ours']:>10.{digits}f} {peer:>10} {ratio:>8}  {r['unit']}")
