"""The campaign catalogue (``catalog.parquet``): one typed schema for sims and ingest, one locked
read-merge-replace, and a safe filter over it.

Every writer goes through ``merge``: rows are cast to ``SCHEMA`` (integers, floats, booleans;
enumerations such as source, slope_kind and outcome as strings), merged with the rows already
there under a file lock (two writers at once lose nothing), and written atomically. ``read``
migrates an older catalogue on the way in (a condition stored as text becomes an integer again).

``where`` takes a user's filter, a WHERE expression, parses it with sqlglot and turns it into a
polars expression over catalogue columns only: comparisons, AND / OR / NOT, IN, BETWEEN, LIKE,
IS NULL, arithmetic and a few pure functions. Anything else (a table function such as
read_parquet, a subquery, repeat, ...) is refused with one line; no SQL engine ever runs it.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from workbench.core.errors import WorkbenchError
from workbench.core.files import write_parquet_atomic
from workbench.core.store import Store, is_uri

CATALOG = "catalog.parquet"
ENUMS = {
    "source": ("sim", "field"),
    "slope_kind": ("flat", "uphill", "downhill", "cross", ""),
    "outcome": ("success", "collision", "clearance", "rollover", "instability", "stall", "timeout", "off_course"),
}
# column -> polars dtype name; anything else a writer adds is kept with the type it has.
SCHEMA: dict[str, str] = {
    "run_id": "String",
    "source": "String",
    "backend": "String",
    "scenario": "String",
    "condition": "Int64",
    "slope_kind": "String",
    "slope_deg": "Float64",
    "ground": "String",
    "seed": "Int64",
    "outcome": "String",
    "min_clearance_m": "Float64",
    "dse_max": "Float64",
    "time_s": "Float64",
    "path_length_m": "Float64",
    "lateral_m": "Float64",
    "roughness": "String",
    "path": "String",
    "mcap_sha256": "String",
    "sha256": "String",
    "status": "String",
    "format": "String",
    "records_read": "Int64",
    "records_written": "Int64",
    "records_quarantined": "Int64",
    "balanced": "Boolean",
    "start_ns": "Int64",
    "twin": "String",
    "synthetic": "Boolean",  # a field run made by a simulator (the sample rig logs)
    "contract_topics": "String",  # an ingested run's contract topics, comma-separated (what it can be analysed for)
}
MAX_FILTER = 2000  # characters


class CatalogError(WorkbenchError):
    """A catalogue cannot be read, or a filter is not allowed."""


def _typed(frame: Any) -> Any:
    """``frame`` with every known column in the schema's type (values that do not convert: null)."""
    import polars as pl  # noqa: PLC0415

    casts = []
    for name, dtype in SCHEMA.items():
        if name in frame.columns and str(frame.schema[name]) != dtype:
            col = pl.col(name)
            if dtype in ("Int64", "Float64") and frame.schema[name] == pl.String:
                col = pl.when(col.str.strip_chars() == "").then(None).otherwise(col)
            if dtype == "Int64":
                col = col.cast(pl.Float64, strict=False)
            casts.append(col.cast(getattr(pl, dtype), strict=False).alias(name))
    return frame.with_columns(casts) if casts else frame


def read(campaign: str | Path) -> Any:
    """The catalogue of ``campaign`` (a folder, or a URI: ``workbench.core.store``) in the
    schema's types (an older one migrated on read)."""
    import polars as pl  # noqa: PLC0415

    if is_uri(campaign):
        import io  # noqa: PLC0415

        store = Store(str(campaign))
        if not store.exists(CATALOG):
            raise CatalogError(f"{campaign}: no {CATALOG} (run a sweep into it)")
        try:
            return _typed(pl.read_parquet(io.BytesIO(store.read(CATALOG))))
        except pl.exceptions.PolarsError as err:
            raise CatalogError(f"{store.url(CATALOG)}: not a readable catalogue ({err})") from err
    path = Path(campaign) / CATALOG
    if not path.exists():
        raise CatalogError(f"{Path(campaign)}: no {CATALOG} (run a sweep or an ingest into it)")
    try:
        return _typed(pl.read_parquet(path))
    except (OSError, pl.exceptions.PolarsError) as err:
        raise CatalogError(
            f"{path}: not a readable catalogue ({err}); delete it and run the sweep or ingest again"
        ) from err


def _merged(old: Any, frame: Any) -> Any:
    import polars as pl  # noqa: PLC0415

    if old is not None:
        old = _typed(old)
        if "run_id" in old.columns and frame.height:
            old = old.filter(~pl.col("run_id").is_in(frame["run_id"].to_list()))
        frame = pl.concat([old, frame], how="diagonal_relaxed")
    return frame.sort("run_id")


def merge(campaign: str | Path, rows: list[dict[str, Any]]) -> Path | str:
    """Add ``rows`` to ``campaign/catalog.parquet``: rows of the same run id are replaced, other
    rows kept (sweeps and ingests share one catalogue); typed, locked, written atomically.

    On a URI campaign the lock is a file in this machine's temporary folder, named after the
    URI: drivers on one machine never lose each other's rows; the driver is meant to be the
    only writer of a URI campaign's catalogue (workers write runs, never the catalogue)."""
    import polars as pl  # noqa: PLC0415
    from filelock import FileLock  # noqa: PLC0415

    frame = (
        _typed(pl.DataFrame(rows, infer_schema_length=None))
        if rows
        else pl.DataFrame({"run_id": []}, schema={"run_id": pl.String})
    )
    dup = frame.filter(pl.col("run_id").is_duplicated())["run_id"].unique().to_list() if frame.height else []
    if dup:
        raise CatalogError(f"{campaign}: two new rows for run id {dup[0]!r}; a run id names one run (nothing written)")
    if is_uri(campaign):
        import hashlib  # noqa: PLC0415
        import io  # noqa: PLC0415
        import tempfile  # noqa: PLC0415

        store = Store(str(campaign))
        key = hashlib.sha256(store.uri.encode()).hexdigest()[:16]
        with FileLock(str(Path(tempfile.gettempdir()) / f"workbench-catalog-{key}.lock"), timeout=600):
            old = pl.read_parquet(io.BytesIO(store.read(CATALOG))) if store.exists(CATALOG) else None
            buf = io.BytesIO()
            _merged(old, frame).write_parquet(buf)
            return store.put(CATALOG, buf.getvalue())
    path = Path(campaign) / CATALOG
    path.parent.mkdir(parents=True, exist_ok=True)
    # Read, merge and replace under one lock: two writers at once (two ingests, an ingest and a
    # sweep) each see the other's rows.
    with FileLock(str(path.with_name(f".{CATALOG}.lock")), timeout=600):
        old = pl.read_parquet(path) if path.exists() else None
        return write_parquet_atomic(_merged(old, frame), path)


def recorded_digests(campaign: str | Path) -> dict[str, str]:
    """run_id -> the sha256 of its MCAP as the catalogue recorded it when the run was written."""
    try:
        df = read(campaign)
    except CatalogError:
        return {}
    if "mcap_sha256" not in df.columns:
        return {}
    return {r: d for r, d in zip(df["run_id"].to_list(), df["mcap_sha256"].to_list(), strict=True) if d}


def pull(uri: str, dest: str | Path, progress: bool = True) -> dict[str, Any]:
    """Copy a URI campaign's runs and catalogue into the local folder ``dest``: every run is
    checked against the digest its catalogue row recorded; a damaged or missing one is not
    copied and is listed with its reason; runs already in ``dest`` with that digest are kept.
    The local catalogue's ``path`` column names the local files."""
    from tqdm import tqdm  # noqa: PLC0415

    from workbench.core.files import sha256_of, sha256_of_bytes, write_bytes_atomic  # noqa: PLC0415

    store = Store(uri)
    frame = read(uri)
    root = Path(dest)
    rows, problems, copied, kept, nbytes = [], [], 0, 0, 0
    for row in tqdm(frame.to_dicts(), desc="pull", unit="run", disable=None if progress else True):
        path, digest = str(row.get("path") or ""), row.get("mcap_sha256") or row.get("sha256")
        if not path.startswith(store.uri + "/"):
            problems.append({"run_id": row["run_id"], "reason": f"its path {path!r} is not inside {store.uri}"})
            continue
        name = path[len(store.uri) + 1 :]
        local = root / name
        if local.is_file() and digest and sha256_of(local) == digest:
            kept += 1
        elif not store.exists(name):
            problems.append({"run_id": row["run_id"], "reason": f"{path} is missing"})
            continue
        else:
            data = store.read(name)
            if not digest or sha256_of_bytes(data) != digest:
                problems.append({"run_id": row["run_id"], "reason": f"{path} does not match its catalogue digest"})
                continue
            write_bytes_atomic(local, data)
            copied += 1
            nbytes += len(data)
        rows.append({**row, "path": str(local)})
    if rows:
        merge(root, rows)
    return {"uri": store.uri, "dest": str(root), "copied": copied, "kept": kept, "bytes": nbytes, "problems": problems}


# ============================================================================== the filter

FUNCTIONS = ("lower", "upper", "abs", "round", "length")
ALLOWED = (
    "comparisons (= <> != < <= > >=), AND, OR, NOT, IN (...), BETWEEN, LIKE, IS [NOT] NULL, "
    f"+ - * /, and {', '.join(FUNCTIONS)}"
)


def where(frame: Any, text: str) -> Any:
    """The rows of a catalogue ``frame`` that satisfy the filter ``text`` (see the module doc)."""
    return frame.filter(filter_expr(text, list(frame.columns)))


def filter_expr(text: str, columns: list[str]) -> Any:
    """The polars expression of a filter over ``columns``, or one CatalogError line."""
    import sqlglot  # noqa: PLC0415
    from sqlglot import exp  # noqa: PLC0415

    if not isinstance(text, str) or not text.strip():
        raise CatalogError("--filter is empty: give a condition such as \"condition = 4 AND outcome <> 'success'\"")
    if len(text) > MAX_FILTER:
        raise CatalogError(f"--filter is longer than {MAX_FILTER} characters")
    try:
        tree = sqlglot.parse_one(text)
    except (sqlglot.errors.ParseError, sqlglot.errors.TokenError) as err:
        first = str(err).splitlines()[0] if str(err) else "syntax error"
        raise CatalogError(f'--filter does not parse ({first}); write a condition such as "slope_deg > 5"') from err
    if not isinstance(tree, exp.Condition) or isinstance(tree, exp.Query):
        raise CatalogError(
            f"--filter must be a condition over catalogue columns, not a {type(tree).__name__} ({ALLOWED})"
        )
    return _expr(tree, set(columns), 0)


def _like(pattern: str) -> str:
    out = ["^"]
    for ch in pattern:
        out.append(".*" if ch == "%" else "." if ch == "_" else re.escape(ch))
    return "".join(out) + "$"


def _expr(node: Any, columns: set[str], depth: int) -> Any:
    import polars as pl  # noqa: PLC0415
    from sqlglot import exp  # noqa: PLC0415

    if depth > 64:
        raise CatalogError("--filter nests too deep")
    e = lambda n: _expr(n, columns, depth + 1)  # noqa: E731
    binary = {
        exp.EQ: lambda a, b: a == b,
        exp.NEQ: lambda a, b: a != b,
        exp.GT: lambda a, b: a > b,
        exp.GTE: lambda a, b: a >= b,
        exp.LT: lambda a, b: a < b,
        exp.LTE: lambda a, b: a <= b,
        exp.And: lambda a, b: a & b,
        exp.Or: lambda a, b: a | b,
        exp.Add: lambda a, b: a + b,
        exp.Sub: lambda a, b: a - b,
        exp.Mul: lambda a, b: a * b,
        exp.Div: lambda a, b: a / b,
    }
    for kind, fn in binary.items():
        if type(node) is kind:
            return fn(e(node.this), e(node.expression))
    if isinstance(node, exp.Paren):
        return e(node.this)
    if isinstance(node, exp.Not):
        return ~e(node.this)
    if isinstance(node, exp.Neg):
        return -e(node.this)
    if isinstance(node, exp.Column):
        if node.table:
            raise CatalogError(f"--filter: {node.sql()} names a table; name catalogue columns only")
        name = node.name
        if name not in columns:
            raise CatalogError(f"--filter: no catalogue column {name!r} (columns: {', '.join(sorted(columns))})")
        return pl.col(name)
    if isinstance(node, exp.Boolean):
        return pl.lit(bool(node.this))
    if isinstance(node, exp.Null):
        return pl.lit(None)
    if isinstance(node, exp.Literal):
        if node.is_string:
            return pl.lit(str(node.this))
        value = float(node.this)
        return pl.lit(int(value) if value.is_integer() and "." not in str(node.this) else value)
    if isinstance(node, exp.Between):
        v = e(node.this)
        return (v >= e(node.args["low"])) & (v <= e(node.args["high"]))
    if isinstance(node, exp.In):
        if node.args.get("query") or node.args.get("unnest") or node.args.get("field"):
            raise CatalogError("--filter: IN takes a list of values, not a query")
        values = []
        for item in node.expressions:
            if not isinstance(item, exp.Literal | exp.Neg):
                raise CatalogError(f"--filter: IN takes literal values, got {item.sql()}")
            values.append(_literal(item))
        return e(node.this).is_in(values)
    if isinstance(node, exp.Like | exp.ILike):
        pat = node.expression
        if not (isinstance(pat, exp.Literal) and pat.is_string):
            raise CatalogError("--filter: LIKE takes a quoted pattern")
        flags = "(?i)" if isinstance(node, exp.ILike) else ""
        return e(node.this).cast(pl.String).str.contains(flags + _like(str(pat.this)))
    if isinstance(node, exp.Is):
        if not isinstance(node.expression, exp.Null):
            raise CatalogError("--filter: IS takes NULL (IS NULL, IS NOT NULL)")
        return e(node.this).is_null()
    if isinstance(node, exp.Lower):
        return e(node.this).cast(pl.String).str.to_lowercase()
    if isinstance(node, exp.Upper):
        return e(node.this).cast(pl.String).str.to_uppercase()
    if isinstance(node, exp.Abs):
        return e(node.this).abs()
    if isinstance(node, exp.Length):
        return e(node.this).cast(pl.String).str.len_chars()
    if isinstance(node, exp.Round):
        digits = node.args.get("decimals")
        return e(node.this).round(int(_literal(digits)) if digits is not None else 0)
    name = node.sql() if len(node.sql()) < 60 else type(node).__name__
    raise CatalogError(f"--filter: {name} is not allowed (allowed: {ALLOWED})")


def _literal(node: Any) -> Any:
    from sqlglot import exp  # noqa: PLC0415

    if isinstance(node, exp.Neg):
        return -_literal(node.this)
    if isinstance(node, exp.Literal):
        if node.is_string:
            return str(node.this)
        value = float(node.this)
        return int(value) if value.is_integer() and "." not in str(node.this) else value
    raise CatalogError(f"--filter: {node.sql()} is not a literal value")
