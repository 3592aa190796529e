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

import hashlib
import io
import math
import os
import random
import re
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from filelock import FileLock

from workbench.core.errors import WorkbenchError
from workbench.core.files import sha256_of, sha256_of_bytes, write_bytes_atomic, write_parquet_atomic
from workbench.core.store import Store, StoreError, is_uri

CATALOG = "catalog.parquet"
ROWS = "catalog.d"  # a URI campaign's catalogue rows, one object per write (``merge``)
# A long command (a sweep, an ingest) writes the rows of the runs finished since it last wrote
# them every this many runs or seconds, whichever comes first, and when it ends or is stopped: a
# driver killed in between loses the rows of at most that many runs, which a resumed command
# checks (doctor, or reads again) instead of comparing digests.
FLUSH_EVERY_RUNS = 100
FLUSH_EVERY_S = 30.0


class Flushes:
    """When a long command writes its catalogue rows (``FLUSH_EVERY_RUNS``, ``FLUSH_EVERY_S``)."""

    def __init__(self) -> None:
        self.done = 0  # rows written so far
        self._last = time.monotonic()

    def due(self, rows: int) -> bool:
        return rows - self.done >= FLUSH_EVERY_RUNS or time.monotonic() - self._last >= FLUSH_EVERY_S

    def wrote(self, rows: int) -> None:
        self.done, self._last = rows, time.monotonic()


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
    "dse_max": "Float64",  # a simulated run: the larger of the two below, what its outcome was judged on
    "dse_max_logged": "Float64",  # the /stability topic's maximum (what 'analyze stability' reports)
    "dse_max_online": "Float64",  # the on-board estimate's maximum during the run (trailing window)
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
        store = Store(str(campaign))
        names, frames = _uri_rows(store)
        if not names:
            raise CatalogError(f"{campaign}: no {CATALOG} (run a sweep into it)")
        rows = pl.concat(frames, how="diagonal_relaxed")  # a later write of a run replaces an earlier one
        return _typed(rows.unique("run_id", keep="last", maintain_order=True).sort("run_id"))
    path = Path(campaign) / CATALOG
    if not path.exists():
        raise CatalogError(f"{Path(campaign)}: no {CATALOG} (run a sweep or an ingest into it)")
    try:
        return _typed(pl.read_parquet(path))
    except (OSError, pl.exceptions.PolarsError) as err:
        raise CatalogError(
            f"{path}: not a readable catalogue ({err}); delete it and run the sweep or ingest again"
        ) from err


def _catalogue_objects(store: Store) -> list[str]:
    """A URI campaign's catalogue: ``catalog.parquet`` (written by an earlier version, or kept as
    a base) and then every row set written since, in the order they were written."""
    return [*([CATALOG] if store.exists(CATALOG) else []), *store.names(ROWS)]


LIST_TRIES = 12  # listings a catalogue read makes while compactions remove what it listed


def _uri_rows(store: Store, tries: int = LIST_TRIES) -> tuple[list[str], list[Any]]:
    """A URI campaign's catalogue objects and their rows, in order. An object removed between the
    listing and its read was compacted (``compact`` writes the object holding its rows before it
    removes any): the folder is listed again, after a pause that grows with each try and is
    jittered (compactions at once could otherwise remove something from every listing)."""
    import polars as pl  # noqa: PLC0415

    for attempt in range(tries):
        if attempt:
            time.sleep(random.uniform(0.5, 1.0) * min(2.0, 0.01 * 2**attempt))
        names = _catalogue_objects(store)
        frames = []
        try:
            for name in names:
                try:
                    frames.append(_typed(pl.read_parquet(io.BytesIO(store.read(name)))))
                except pl.exceptions.PolarsError as err:
                    raise CatalogError(f"{store.url(name)}: not a readable catalogue ({err})") from err
        except StoreError:
            if attempt == tries - 1 or all(store.exists(n) for n in names):
                raise
            continue
        return names, frames
    raise AssertionError("unreachable")  # pragma: no cover


@dataclass(frozen=True)
class Compacted:
    """What ``compact`` did to a URI campaign's catalogue."""

    uri: str
    merged: int  # objects whose rows went into one
    removed: int  # of those, removed by this call (another compaction may have removed the rest)
    rows: int
    into: str | None  # the object holding them, None where there was nothing to compact


def compact(campaign: str) -> Compacted:
    """Merge a URI campaign's catalogue objects (``catalog.parquet`` and ``catalog.d/``) into one.

    No lock, like every write of a URI catalogue: the merged rows go to a new object first, named
    after the newest object merged (so it sorts where that one did: an object written meanwhile,
    by its later time, still sorts after it), and only then are the merged objects removed. A
    reader that meets a removed object lists again (``read``); two compactions at once each write
    all they listed, the later-named one holding the rows of the other's, so no row is lost.
    """
    import polars as pl  # noqa: PLC0415

    if not is_uri(campaign):
        raise CatalogError(f"{campaign}: not a URI campaign; a local catalogue is one file already")
    store = Store(str(campaign))
    names, frames = _uri_rows(store)
    if len(names) < 2:
        return Compacted(store.uri, 0, 0, sum(f.height for f in frames), names[0] if names else None)
    rows = pl.concat(frames, how="diagonal_relaxed").unique("run_id", keep="last", maintain_order=True)
    rows = _typed(rows.sort("run_id"))
    newest = next((n for n in reversed(names) if n.startswith(ROWS + "/")), None)
    stem = Path(newest).stem if newest else f"{0:020d}"
    into = f"{ROWS}/{stem}c{uuid.uuid4().hex[:8]}.parquet"  # sorts after the newest (a 'c' after its stem, not a '.')
    buf = io.BytesIO()
    rows.write_parquet(buf)
    store.put(into, buf.getvalue())
    removed = sum(store.delete(n) for n in names)
    return Compacted(store.uri, len(names), removed, rows.height, store.url(into))


def has_catalogue(campaign: str | Path) -> bool:
    if is_uri(campaign):
        return bool(_catalogue_objects(Store(str(campaign))))
    return (Path(campaign) / CATALOG).is_file()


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

    On a URI campaign no object is ever rewritten: the rows go to a new object of their own,
    ``catalog.d/<time ns>-<random>.parquet``, and ``read`` takes every such object in order (a
    later row of a run replacing an earlier one). Writers on any machines, at once, lose no row
    and need no lock an object store would have to honour (none is needed: each writes only
    its own new key)."""
    import polars as pl  # noqa: PLC0415

    frame = (
        _typed(pl.DataFrame(rows, infer_schema_length=None))
        if rows
        else pl.DataFrame({"run_id": []}, schema={"run_id": pl.String})
    )
    dup = frame.filter(pl.col("run_id").is_duplicated())["run_id"].unique().to_list() if frame.height else []
    if dup:
        raise CatalogError(f"{campaign}: two new rows for run id {dup[0]!r}; a run id names one run (nothing written)")
    if is_uri(campaign):
        store = Store(str(campaign))
        if not frame.height:
            return store.url(ROWS)
        buf = io.BytesIO()
        frame.sort("run_id").write_parquet(buf)
        return store.put(f"{ROWS}/{time.time_ns():020d}-{uuid.uuid4().hex[:12]}.parquet", buf.getvalue())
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


@dataclass(frozen=True)
class NotPulled:
    run_id: str
    reason: str


@dataclass(frozen=True)
class Pulled:
    """What ``pull`` did: runs copied, runs already there, bytes copied, runs not copied and why."""

    uri: str
    dest: str
    copied: int
    kept: int
    bytes: int
    problems: tuple[NotPulled, ...]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def pull(uri: str, dest: str | Path, progress: bool = True) -> Pulled:
    """Copy a URI campaign's runs and catalogue into the local folder ``dest``: every run is
    checked against the digest its catalogue row recorded; a damaged or missing one is not
    copied and is listed with its reason; runs already in ``dest`` with that digest are kept.
    The local catalogue's ``path`` column names the local files."""
    from tqdm import tqdm  # noqa: PLC0415

    if is_uri(str(dest)):
        raise CatalogError(f"{dest}: pull into a local folder (the source is the URI)")
    store = Store(uri)
    frame = read(uri)
    root = Path(dest)
    rows: list[dict[str, Any]] = []
    problems: list[NotPulled] = []
    copied, kept, nbytes = 0, 0, 0
    for row in tqdm(frame.to_dicts(), desc="pull", unit="run", disable=None if progress else True):
        path, digest = str(row.get("path") or ""), row.get("mcap_sha256") or row.get("sha256")
        if not path.startswith(store.uri + "/"):
            problems.append(NotPulled(row["run_id"], f"its path {path!r} is not inside {store.uri}"))
            continue
        name = path[len(store.uri) + 1 :]
        local = root / name
        if local.is_file() and digest and sha256_of(local) == digest:
            kept += 1
        elif not store.exists(name):
            problems.append(NotPulled(row["run_id"], f"{path} is missing"))
            continue
        else:
            data = store.read(name)
            if not digest or sha256_of_bytes(data) != digest:
                problems.append(NotPulled(row["run_id"], f"{path} does not match its catalogue digest"))
                continue
            write_bytes_atomic(local, data)
            copied += 1
            nbytes += len(data)
        rows.append({**row, "path": str(local)})
    if rows:
        merge(root, rows)
    return Pulled(store.uri, str(root), copied, kept, nbytes, tuple(problems))


def cache_root() -> Path:
    """Where runs read from a URI are kept between commands: ``$WORKBENCH_CACHE``, else
    ``~/.cache/workbench``."""
    return Path(os.environ.get("WORKBENCH_CACHE") or Path.home() / ".cache" / "workbench")


def local_copy(location: str | Path, progress: bool = False, fresh: bool = False) -> tuple[Path, tuple[NotPulled, ...]]:
    """A local path to read ``location`` from, and what could not be copied.

    A local path is itself. A URI campaign (``s3://bucket/camp``) is its copy in the cache, made
    and kept by ``pull``: every run checked against its catalogue digest, runs already there and
    sound not read again. A URI of one run (``.../runs/NAME.mcap``) is that file in the cache,
    checked against its campaign's catalogue row where the campaign has a catalogue (else copied
    as it is: its own CRCs are what a reader checks); ``fresh``: read from the store even where
    the cache holds its catalogued bytes (doctor checks the object itself)."""
    if not is_uri(location):
        return Path(location), ()
    uri = str(location).rstrip("/")
    dest = _cache_folder(uri)
    if not uri.endswith(".mcap"):
        pulled = pull(uri, dest, progress)
        return dest, pulled.problems
    import polars as pl  # noqa: PLC0415

    head, _, name = uri.rpartition("/")
    campaign, runs = (head.rpartition("/")[0], "runs/") if head.endswith("/runs") else (head, "")
    store = Store(campaign)
    if not store.exists(runs + name):
        raise CatalogError(f"{uri}: no such run")
    digest = None
    if _catalogue_objects(store):
        rows = read(campaign).filter(pl.col("path") == uri)
        if rows.height:
            digest = rows["mcap_sha256"][0] if "mcap_sha256" in rows.columns else None
    local = cache_root() / "runs" / hashlib.sha256(uri.encode()).hexdigest()[:16] / name
    if fresh or not (local.is_file() and digest and sha256_of(local) == digest):
        data = store.read(runs + name)
        if digest and sha256_of_bytes(data) != digest:
            raise CatalogError(f"{uri} does not match its catalogue digest: damaged; sweep or ingest it again")
        write_bytes_atomic(local, data)
    return local, ()


@dataclass(frozen=True)
class Staging:
    """Where a command writes a campaign (``local``) and where that lands (``uri``; None: the
    campaign is local, written in place)."""

    local: Path
    uri: str | None = None

    def url(self, path: str | Path) -> str:
        """Where ``path`` (a file or folder inside ``local``) lands."""
        return str(path) if self.uri is None else f"{self.uri}/{Path(path).relative_to(self.local).as_posix()}"


@contextmanager
def staged(campaign: str | Path, progress: bool = False) -> Iterator[Staging]:
    """A local folder to write ``campaign`` through: a local campaign is itself; a URI campaign is
    its checked copy in the cache (``local_copy``; an empty one for a campaign not yet made), and
    when the block ends without an error, every file it added or changed there goes to the URI
    (each written atomically and read back, ``Store.put``) and the catalogue rows of the runs it
    holds join the URI's catalogue (``merge``, paths on the URI). A tool that writes into a
    campaign (ingest, dataset export, report) writes into a URI one this way."""
    if not is_uri(campaign):
        yield Staging(Path(campaign))
        return
    uri = str(campaign).rstrip("/")
    store = Store(uri)
    local = local_copy(uri, progress)[0] if _catalogue_objects(store) else _cache_folder(uri)
    local.mkdir(parents=True, exist_ok=True)
    st = Staging(local, uri)
    before = _file_digests(local)
    try:
        yield st
    except WorkbenchError as err:  # say the campaign as the user gave it, not its copy
        err.args = tuple(str(a).replace(str(local), uri) for a in err.args)
        err.rest = err.rest.replace(str(local), uri)
        raise
    changed = [rel for rel, digest in _file_digests(local).items() if before.get(rel) != digest]
    uploaded = set()
    for rel in sorted(changed):
        if rel == CATALOG or rel.startswith(("cache/", ".")) or rel.endswith((".lock", ".tmp")):
            continue  # the catalogue is merged below; the analysis caches and locks stay here
        store.put(rel, (local / rel).read_bytes())
        uploaded.add(st.url(local / rel))
    if (local / CATALOG).is_file():
        rows = [
            {**r, "path": st.url(r["path"])}
            for r in read(local).to_dicts()
            if r.get("path") and Path(r["path"]).is_relative_to(local) and st.url(r["path"]) in uploaded
        ]
        if rows:
            merge(uri, rows)


def _cache_folder(uri: str) -> Path:
    return cache_root() / "campaigns" / hashlib.sha256(uri.encode()).hexdigest()[:16]


def _file_digests(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``root`` with its size and modification time: what a block changed."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            st = p.stat()
            out[p.relative_to(root).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


# ============================================================================== the filter

FUNCTIONS = ("lower", "upper", "abs", "round", "length")
ALLOWED = (
    "comparisons (= <> != < <= > >=), AND, OR, NOT, IN (...), BETWEEN, LIKE, IS [NOT] NULL, "
    f"+ - * /, and {', '.join(FUNCTIONS)}"
)
INT64 = (-(2**63), 2**63 - 1)
MAX_ROUND_DIGITS = 18  # round(x, d): |d| at most this (a float has about 16 significant digits)


def where(frame: Any, text: str) -> Any:
    """The rows of a catalogue ``frame`` that satisfy the filter ``text`` (see the module doc);
    anything polars cannot evaluate is one CatalogError line."""
    import polars as pl  # noqa: PLC0415

    expr = filter_expr(text, dict(frame.schema))
    try:
        return frame.filter(expr)
    except (pl.exceptions.PolarsError, OverflowError, TypeError, ValueError) as err:
        first = (str(err).splitlines() or [type(err).__name__])[0][:200]
        raise CatalogError(f" {text[:80]!r} cannot be evaluated on the catalogue ({first})", param="filter") from err


def filter_expr(text: str, columns: list[str] | dict[str, Any]) -> Any:
    """The polars expression of a filter over ``columns`` (names, or names and dtypes: with dtypes,
    every argument's kind is checked before polars sees it), or one CatalogError line."""
    import sqlglot  # noqa: PLC0415
    from sqlglot import exp  # noqa: PLC0415

    if not isinstance(text, str) or not text.strip():
        raise CatalogError(
            " is empty: give a condition such as \"condition = 4 AND outcome <> 'success'\"", param="filter"
        )
    if len(text) > MAX_FILTER:
        raise CatalogError(f" is longer than {MAX_FILTER} characters", param="filter")
    try:
        tree = sqlglot.parse_one(text)
    except (sqlglot.errors.ParseError, sqlglot.errors.TokenError) as err:
        first = str(err).splitlines()[0] if str(err) else "syntax error"
        raise CatalogError(
            f' does not parse ({first}); write a condition such as "slope_deg > 5"', param="filter"
        ) from err
    except RecursionError as err:
        raise CatalogError(" nests too deep", param="filter") from err
    if not isinstance(tree, exp.Condition) or isinstance(tree, exp.Query):
        raise CatalogError(
            f" must be a condition over catalogue columns, not a {type(tree).__name__} ({ALLOWED})", param="filter"
        )
    schema = columns if isinstance(columns, dict) else dict.fromkeys(columns)
    return _expr(tree, schema, 0)[0]


def _like(pattern: str) -> str:
    out = ["^"]
    for ch in pattern:
        out.append(".*" if ch == "%" else "." if ch == "_" else re.escape(ch))
    return "".join(out) + "$"


def _kind(dtype: Any) -> str:
    """int, float, str, bool or any (unknown) for a polars dtype."""
    if dtype is None:
        return "any"
    if dtype.is_integer():
        return "int"
    if dtype.is_float():
        return "float"
    name = str(dtype)
    return "str" if name in ("String", "Utf8") else "bool" if name == "Boolean" else "any"


def _expr(node: Any, schema: dict[str, Any], depth: int) -> tuple[Any, str]:  # noqa: C901, PLR0912, PLR0915 - a dispatch table: one branch per SQL node kind the filter allows
    """(polars expression, kind: int | float | str | bool | null | any) of one filter node."""
    import polars as pl  # noqa: PLC0415
    from sqlglot import exp  # noqa: PLC0415

    if depth > 64:
        raise CatalogError(" nests too deep", param="filter")

    def e(n: Any) -> tuple[Any, str]:
        return _expr(n, schema, depth + 1)

    compare = {
        exp.EQ: lambda a, b: a == b,
        exp.NEQ: lambda a, b: a != b,
        exp.GT: lambda a, b: a > b,
        exp.GTE: lambda a, b: a >= b,
        exp.LT: lambda a, b: a < b,
        exp.LTE: lambda a, b: a <= b,
    }
    arith = {
        exp.Add: lambda a, b: a + b,
        exp.Sub: lambda a, b: a - b,
        exp.Mul: lambda a, b: a * b,
        exp.Div: lambda a, b: a / b,
    }
    for kind, fn in compare.items():
        if type(node) is kind:
            (a, ka), (b, kb) = e(node.this), e(node.expression)
            _comparable(ka, kb, node)
            return fn(a, b), "bool"
    for kind, fn in arith.items():
        if type(node) is kind:
            (a, ka), (b, kb) = e(node.this), e(node.expression)
            for k in (ka, kb):
                if k in ("str", "bool"):
                    raise CatalogError(f": {node.sql()[:60]}: arithmetic takes numbers, not {k} values", param="filter")
            if kind is exp.Div:
                return a.cast(pl.Float64) / b.cast(pl.Float64), "float"
            if ka == "int" and kb == "int":
                # exact in 128 bits (no silent 64-bit wrap-around); a product of products as floats
                nested = any(isinstance(x, exp.Mul) for x in (node.this, node.expression)) and kind is exp.Mul
                if not nested:
                    return fn(a.cast(pl.Int128), b.cast(pl.Int128)), "int"
                return fn(a.cast(pl.Float64), b.cast(pl.Float64)), "float"
            return fn(a, b), "float" if "float" in (ka, kb) else "any"
    if type(node) is exp.And or type(node) is exp.Or:
        (a, _), (b, _) = e(node.this), e(node.expression)
        return (a & b if type(node) is exp.And else a | b), "bool"
    if isinstance(node, exp.Paren):
        return e(node.this)
    if isinstance(node, exp.Not):
        return ~e(node.this)[0], "bool"
    if isinstance(node, exp.Neg):
        if isinstance(node.this, exp.Literal) and not node.this.is_string:
            value = _literal(node)
            return pl.lit(value, dtype=pl.Int64 if isinstance(value, int) else pl.Float64), _lit_kind(value)
        a, ka = e(node.this)
        if ka == "int":
            return pl.lit(0, dtype=pl.Int128) - a.cast(pl.Int128), "int"
        return -a, ka
    if isinstance(node, exp.Column):
        if node.table:
            raise CatalogError(f": {node.sql()} names a table; name catalogue columns only", param="filter")
        name = node.name
        if name not in schema:
            raise CatalogError(f": no catalogue column {name!r} (columns: {', '.join(sorted(schema))})", param="filter")
        return pl.col(name), _kind(schema[name])
    if isinstance(node, exp.Boolean):
        return pl.lit(bool(node.this)), "bool"
    if isinstance(node, exp.Null):
        return pl.lit(None), "null"
    if isinstance(node, exp.Literal):
        value = _literal(node)
        if isinstance(value, str):
            return pl.lit(value), "str"
        return pl.lit(value, dtype=pl.Int64 if isinstance(value, int) else pl.Float64), _lit_kind(value)
    if isinstance(node, exp.Between):
        v, kv = e(node.this)
        (lo, kl), (hi, kh) = e(node.args["low"]), e(node.args["high"])
        _comparable(kv, kl, node)
        _comparable(kv, kh, node)
        return (v >= lo) & (v <= hi), "bool"
    if isinstance(node, exp.In):
        if node.args.get("query") or node.args.get("unnest") or node.args.get("field"):
            raise CatalogError(": IN takes a list of values, not a query", param="filter")
        values = []
        for item in node.expressions:
            if not isinstance(item, exp.Literal | exp.Neg):
                raise CatalogError(f": IN takes literal values, got {item.sql()}", param="filter")
            values.append(_literal(item))
        v, kv = e(node.this)
        kinds = {_lit_kind(x) if not isinstance(x, str) else "str" for x in values}
        if "str" in kinds and len(kinds) > 1:
            raise CatalogError(
                f": IN mixes text and numbers ({node.sql()[:60]}); give one kind of value", param="filter"
            )
        for k in kinds:
            _comparable(kv, k, node)

        def among(expr: Any, items: list[Any], dtype: Any) -> Any:
            return expr.cast(dtype).is_in(pl.lit(pl.Series(items, dtype=dtype)).implode())

        if kinds == {"int"}:
            return among(v, values, pl.Int128), "bool"
        if kinds <= {"int", "float"}:
            return among(v, [float(x) for x in values], pl.Float64), "bool"
        return among(v, values, pl.String), "bool"
    if isinstance(node, exp.Like | exp.ILike):
        pat = node.expression
        if not (isinstance(pat, exp.Literal) and pat.is_string):
            raise CatalogError(": LIKE takes a quoted pattern", param="filter")
        flags = "(?i)" if isinstance(node, exp.ILike) else ""
        return e(node.this)[0].cast(pl.String).str.contains(flags + _like(str(pat.this))), "bool"
    if isinstance(node, exp.Is):
        if not isinstance(node.expression, exp.Null):
            raise CatalogError(": IS takes NULL (IS NULL, IS NOT NULL)", param="filter")
        return e(node.this)[0].is_null(), "bool"
    if isinstance(node, exp.Lower):
        return e(node.this)[0].cast(pl.String).str.to_lowercase(), "str"
    if isinstance(node, exp.Upper):
        return e(node.this)[0].cast(pl.String).str.to_uppercase(), "str"
    if isinstance(node, exp.Length):
        return e(node.this)[0].cast(pl.String).str.len_chars().cast(pl.Int64), "int"
    if isinstance(node, exp.Abs):
        a, ka = e(node.this)
        _numeric(ka, "abs", node)
        return (a.cast(pl.Int128).abs(), "int") if ka == "int" else (a.abs(), ka)
    if isinstance(node, exp.Round):
        a, ka = e(node.this)
        _numeric(ka, "round", node)
        digits = node.args.get("decimals")
        d = 0
        if digits is not None:
            if not isinstance(digits, exp.Literal | exp.Neg) or isinstance(_literal(digits), str | float):
                raise CatalogError(
                    f": round's second argument is a whole number of decimals, got {digits.sql()[:40]}", param="filter"
                )
            d = int(_literal(digits))
            if abs(d) > MAX_ROUND_DIGITS:
                raise CatalogError(
                    f": round to {d} decimals: give -{MAX_ROUND_DIGITS}..{MAX_ROUND_DIGITS}", param="filter"
                )
        x = a.cast(pl.Float64)  # SQL's rounding: halves away from zero
        if d >= 0:
            return x.round(d, mode="half_away_from_zero"), "float"
        scale = float(10 ** (-d))
        return (x / scale).round(0, mode="half_away_from_zero") * scale, "float"
    name = node.sql() if len(node.sql()) < 60 else type(node).__name__
    raise CatalogError(f": {name} is not allowed (allowed: {ALLOWED})", param="filter")


def _lit_kind(value: Any) -> str:
    return "int" if isinstance(value, int) and not isinstance(value, bool) else "float"


def _numeric(kind: str, fn: str, node: Any) -> None:
    if kind in ("str", "bool"):
        raise CatalogError(f": {fn}() takes a number, not a {kind} value ({node.sql()[:60]})", param="filter")


def _comparable(a: str, b: str, node: Any) -> None:
    """Numbers compare with numbers and text with text (NULL and unknown with anything)."""
    num = {"int", "float"}
    if {a, b} & {"null", "any"}:
        return
    if (a in num) != (b in num) or (a == "str") != (b == "str"):
        raise CatalogError(f": {node.sql()[:60]} compares a {a} with a {b} value", param="filter")


def _literal(node: Any) -> Any:
    """The value of a literal: text, an exact integer (64-bit, refused beyond) or a finite float."""
    from sqlglot import exp  # noqa: PLC0415

    if isinstance(node, exp.Neg):
        inner = node.this
        if isinstance(inner, exp.Literal) and not inner.is_string:
            text = str(inner.this).strip()
            if re.fullmatch(r"[0-9]+", text):
                return _int64(-int(text), node)
        value = _literal(inner)
        if isinstance(value, str):
            raise CatalogError(f": -{node.this.sql()} negates text", param="filter")
        return -value
    if isinstance(node, exp.Literal):
        if node.is_string:
            return str(node.this)
        text = str(node.this).strip()
        if re.fullmatch(r"[0-9]+", text):
            return _int64(int(text), node)
        try:
            value = float(text)
        except ValueError as err:
            raise CatalogError(f": {text[:40]!r} is not a number", param="filter") from err
        if not math.isfinite(value):
            raise CatalogError(f": {text[:40]!r} is not a finite number", param="filter")
        return value
    raise CatalogError(f": {node.sql()[:60]} is not a literal value", param="filter")


def _int64(value: int, node: Any) -> int:
    lo, hi = INT64
    if not lo <= value <= hi:
        raise CatalogError(f": {node.sql()[:40]} is outside the 64-bit integers the catalogue holds", param="filter")
    return value
