"""Text output shared by the command line and the demo: aligned tables and JSON that never
carries NaN or infinity (JSON has neither)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, is_dataclass
from typing import Any


def cell(v: Any) -> str:
    """One value as a table shows it: 4 significant digits, never "-0", inf spelled out."""
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        text = f"{v:.4g}"
        return "0" if float(text) == 0 else text
    return "" if v is None else str(v)


def table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """A plain aligned text table of ``rows`` (the first row's keys, or ``columns``)."""
    if not rows:
        return "(none)"
    cols = list(columns or rows[0].keys())
    cells = [[cell(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    line = "  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join([line, sep, *body])


def to_json(obj: Any) -> str:
    """``obj`` as indented JSON: a typed result as its ``to_json()`` (another dataclass as its
    fields), numpy values as lists, NaN as null, infinities as "inf"/"-inf"."""

    def default(o: Any) -> Any:
        if hasattr(o, "tolist"):
            return o.tolist()
        return str(o)

    def clean(o: Any) -> Any:
        if isinstance(o, float) and not math.isfinite(o):
            return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
        if callable(getattr(o, "to_json", None)) and not isinstance(o, type):
            return clean(o.to_json())
        if is_dataclass(o) and not isinstance(o, type):
            return clean(asdict(o))
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        return o

    return json.dumps(clean(obj), indent=2, default=default)
