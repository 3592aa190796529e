"""The third hostile-input round (issue 36): inputs an attacker or a careless user gives. Every
case ends in a one-line error or a quarantined record with its reason, never a traceback, a hang
or a lost run. docs/security.md lists what each input can and cannot do."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from ingest.base import IngestError
from ingest.runner import ingest
from workbench.core.config import Config

CSV_MAP = (
    'format = "csv"\n[time]\ncolumn = "t"\nunit = "s"\n[[topic]]\nname = "/imu"\n[topic.fields]\n'
    '"linear_acceleration.z" = "az"\n"angular_velocity.z" = "wz"\n'
)


def _run_folder(root: Path, name: str, run_id: str, rows: int = 200, extra: str = "") -> Path:
    d = root / name
    d.mkdir(parents=True)
    (d / "map.toml").write_text(CSV_MAP)
    seed = sum(map(ord, name))  # different data per folder: different sha256
    (d / "imu.csv").write_text(
        "t,az,wz\n" + "\n".join(f"{i * 0.01:.2f},9.8,{0.001 * ((i + seed) % 11):.3f}" for i in range(rows)) + "\n"
    )
    (d / "manifest.toml").write_text(f'run_id = "{run_id}"\n{extra}[[file]]\npath = "imu.csv"\nmapping = "map.toml"\n')
    return d


def _workbench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "workbench.cli", *args], capture_output=True, text=True, timeout=120, check=False
    )


# ------------------------------------------------------------------ 1. a run id names one run


def test_a_duplicate_run_id_in_one_command_is_refused_and_loses_nothing(tmp_path: Path) -> None:
    a, b = _run_folder(tmp_path, "a", "same"), _run_folder(tmp_path, "b", "same")
    rows = ingest([str(a), str(b)], tmp_path / "camp", progress=False)
    ok = [r for r in rows if r.status == "ingested"]
    bad = [r for r in rows if r.status == "error"]
    assert len(ok) == 1 and len(bad) == 1 and "is taken by another run of this ingest" in bad[0].error
    cat = pl.read_parquet(tmp_path / "camp" / "catalog.parquet")
    assert cat.filter(pl.col("run_id") == "same").height == 1
    both = ingest([str(a), str(b)], tmp_path / "camp2", progress=False, on_duplicate_id="suffix")
    assert sorted(r.run_id for r in both) == ["same", "same-2"] and all(r.status == "ingested" for r in both)
    assert any("written as same-2" in (r.id_note or "") for r in both)
    cat2 = pl.read_parquet(tmp_path / "camp2" / "catalog.parquet")
    assert cat2["run_id"].n_unique() == cat2.height == 2 and cat2["sha256"].n_unique() == 2


def test_a_duplicate_run_id_across_commands_is_refused_unless_asked(tmp_path: Path) -> None:
    a, b = _run_folder(tmp_path, "a", "same"), _run_folder(tmp_path, "b", "same")
    camp = tmp_path / "camp"
    assert ingest([str(a)], camp, progress=False)[0].status == "ingested"
    first = (camp / "runs" / "same.mcap").read_bytes()
    res = _workbench("ingest", str(b), "--campaign", str(camp))
    assert res.returncode == 1 and "Traceback" not in res.stderr and "already in the campaign" in res.stdout
    assert (camp / "runs" / "same.mcap").read_bytes() == first  # the first run's data is still there
    assert ingest([str(a)], camp, progress=False)[0].status == "skipped"  # the same sources: no clash
    rep = ingest([str(b)], camp, progress=False, on_duplicate_id="replace")[0]
    assert rep.status == "ingested" and "replaces" in rep.id_note
    cat = pl.read_parquet(camp / "catalog.parquet")
    assert cat.filter(pl.col("run_id") == "same").height == 1


# ------------------------------------------------------------------ 8-10. paths, files, manifests


def test_a_path_with_a_nul_byte_is_refused_by_the_api(tmp_path: Path) -> None:
    """A shell cannot pass a NUL byte; a script can."""
    from workbench.core.doctor import doctor  # noqa: PLC0415

    p = str(tmp_path / "x.mcap") + "\0evil"
    with pytest.raises(IngestError, match="NUL byte"):
        ingest([p], tmp_path / "camp", progress=False)
    assert "NUL byte" in doctor(p).problems[0]


@pytest.mark.parametrize("kind", ["fifo", "loop"])
def test_non_files_are_refused_before_any_read(tmp_path: Path, kind: str) -> None:
    p = tmp_path / "x.bin"
    if kind == "fifo":
        os.mkfifo(p)
        why = "named pipe"
    else:
        (tmp_path / "l2").symlink_to(tmp_path / "x.bin")
        p.symlink_to(tmp_path / "l2")
        why = "symlink loop"
    for cmd in (
        ["ingest", str(p), "--campaign", str(tmp_path / "c")],
        ["doctor", str(p)],
        ["analyze", "stability", str(p)],
    ):
        res = _workbench(*cmd)  # a FIFO would hang here (timeout 120 s) if anything opened it
        assert res.returncode != 0 and why in res.stderr + res.stdout, (cmd, res.stderr)
        assert "Traceback" not in res.stderr


def test_a_fifo_inside_a_folder_is_listed_not_opened(tmp_path: Path) -> None:
    d = _run_folder(tmp_path, "runs", "r1").parent
    os.mkfifo(d / "pipe.bin")
    rows = ingest([str(d)], tmp_path / "camp", progress=False)
    assert any(r.status == "ingested" for r in rows)
    assert any(r.status == "error" and "named pipe" in r.error for r in rows)


@pytest.mark.parametrize(
    ("extra", "key"),
    [
        ("condition = 99999999999999999\n", "condition"),
        ('condition = "x; DROP TABLE"\n', "condition"),
        ("slope_deg = nan\n", "slope_deg"),
        ('slope_kind = "sideways"\n', "slope_kind"),
        ('synthetic = "yes"\n', "synthetic"),
    ],
)
def test_manifest_metadata_is_checked_by_type_and_range(tmp_path: Path, extra: str, key: str) -> None:
    d = _run_folder(tmp_path, "m", "m1", extra=extra)
    with pytest.raises(IngestError, match=key):
        ingest([str(d)], tmp_path / "camp", progress=False)


@pytest.mark.parametrize("offset", ["1e10", "-9.9e9", "inf"])
def test_a_huge_clock_offset_is_one_line(tmp_path: Path, offset: str) -> None:
    d = _run_folder(tmp_path, "m", "m1")
    text = (d / "manifest.toml").read_text().replace('path = "imu.csv"', f'path = "imu.csv"\nclock_offset_s = {offset}')
    (d / "manifest.toml").write_text(text)
    res = _workbench("ingest", str(d), "--campaign", str(tmp_path / "c"))
    assert res.returncode == 2 and "clock_offset_s" in res.stderr and "Traceback" not in res.stderr


def test_a_manifest_path_with_a_nul_byte_is_one_line(tmp_path: Path) -> None:
    d = _run_folder(tmp_path, "m", "m1")
    (d / "manifest.toml").write_text('run_id = "m1"\n[[file]]\npath = "imu.csv\\u0000x"\nmapping = "map.toml"\n')
    with pytest.raises(IngestError, match="NUL"):
        ingest([str(d)], tmp_path / "camp", progress=False)


@pytest.mark.parametrize(
    ("content", "said"),
    [(b'x = "\xff\xfe"\n', "not UTF-8"), (b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n", "too deep")],
)
def test_a_config_file_that_is_not_toml_text_is_one_line(tmp_path: Path, content: bytes, said: str) -> None:
    p = tmp_path / "c.toml"
    p.write_bytes(content)
    res = _workbench("--config", str(p), "config", "show")
    assert res.returncode == 2 and said in res.stderr and "Traceback" not in res.stderr


# ------------------------------------------------------------------ 2-3. live MAVLink


class _Datagrams:
    """Stands in for a UDP socket: ``poll`` reads the datagrams given, one at a time."""

    def __init__(self, datagrams: list[bytes]) -> None:
        self.left = list(datagrams)

    def close(self) -> None:
        pass


def _udp_source(datagrams: list[bytes]):  # type: ignore[no-untyped-def]
    from workbench.live.sources import MavlinkSource  # noqa: PLC0415

    src = MavlinkSource(Config())
    fake = _Datagrams(datagrams)
    src.sock = fake  # type: ignore[assignment]
    src._read = lambda timeout_s: [(1, fake.left.pop(0))] if fake.left else []  # type: ignore[method-assign]
    return src


def _valid(n: int, seed: int) -> list[tuple[str, bytes]]:
    mav = pytest.importorskip("pymavlink.dialects.v20.ardupilotmega")
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        if k % 3 == 0:
            msg = mav.MAVLink_attitude_message(k, *rng.normal(0, 0.2, 3).tolist(), 0.0, 0.0, 0.0)
            out.append(("ATTITUDE", msg.pack(m)))
        else:
            acc, gyr = rng.normal(0, 1, 3), rng.normal(0, 0.1, 3)
            msg = mav.MAVLink_highres_imu_message(k * 1000, *acc, *gyr, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
            out.append(("HIGHRES_IMU", msg.pack(m)))
    return out


def test_live_udp_fuzz_every_valid_packet_is_written() -> None:
    """Thousands of datagrams: valid ones among random, truncated, byte-flipped ones and garbage
    that starts with a MAVLink magic byte and claims a length. Each bad datagram costs only
    itself: every valid packet comes out, and every bad one is counted as malformed."""
    rng = np.random.default_rng(36)
    valid = _valid(3000, 1)
    datagrams: list[bytes] = []
    bad = 0
    for _, data in valid:
        datagrams.append(data)
        r = rng.random()
        if r < 0.3:
            kind = rng.integers(4)
            if kind == 0:
                junk = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            elif kind == 1:
                junk = data[: int(rng.integers(1, len(data) - 1))]  # truncated
            elif kind == 2:
                b = bytearray(data)
                b[int(rng.integers(1, len(b)))] ^= 1 << int(rng.integers(8))  # one flipped bit
                junk = bytes(b)
            else:
                junk = (
                    bytes([0xFE if rng.random() < 0.5 else 0xFD, 255])
                    + rng.integers(0, 256, int(rng.integers(0, 40)), dtype=np.uint8).tobytes()
                )
            datagrams.append(junk)
            bad += 1
    src = _udp_source(datagrams)
    got: dict[str, int] = {}
    errors = 0
    for _ in range(len(datagrams)):
        for p in src.poll(0.0):
            if p.error is not None:
                errors += 1
            else:
                got[p.kind] = got.get(p.kind, 0) + 1
    want = {k: sum(1 for kk, _ in valid if kk == k) for k in ("ATTITUDE", "HIGHRES_IMU")}
    assert got.get("ATTITUDE", 0) == want["ATTITUDE"] and got.get("HIGHRES_IMU", 0) == want["HIGHRES_IMU"], (got, want)
    assert errors >= bad * 0.9  # nearly every bad datagram is reported (a random one may hold nothing framed)


def test_an_attitude_with_an_infinite_roll_is_quarantined_not_a_crash() -> None:
    mav = pytest.importorskip("pymavlink.dialects.v20.ardupilotmega")
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    good = _valid(6, 2)
    inf = mav.MAVLink_attitude_message(5, float("inf"), 0.0, 0.0, 0.0, 0.0, 0.0).pack(m)
    nan = mav.MAVLink_highres_imu_message(9, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0).pack(m)
    src = _udp_source([good[0][1], inf, nan, *[d for _, d in good[1:]]])
    packets = [p for _ in range(8) for p in src.poll(0.0)]
    errs = [p.error for p in packets if p.error]
    assert any("non-finite roll" in e for e in errs) and any("non-finite xacc" in e for e in errs)
    assert sum(1 for p in packets if p.error is None) == len(good)


# ------------------------------------------------------------------ 7. the filter


def _catalogue() -> pl.DataFrame:
    return pl.DataFrame(
        {
            "run_id": ["a", "b", "c", "d", "e"],
            "condition": [1, 4, None, 15, 4],
            "slope_deg": [0.0, 9.0, -7.5, None, 6.25],
            "start_ns": [1_700_000_000_123_456_789, 5, -(2**63), 2**63 - 1, None],
            "source": ["sim", "field", "sim", "sim", None],
        },
        schema={
            "run_id": pl.String,
            "condition": pl.Int64,
            "slope_deg": pl.Float64,
            "start_ns": pl.Int64,
            "source": pl.String,
        },
    )


def test_integer_literals_stay_integers() -> None:
    from workbench.core import catalog  # noqa: PLC0415

    cat = _catalogue()
    assert catalog.where(cat, "start_ns >= 1700000000123456789")["run_id"].to_list() == ["a", "d"]
    assert catalog.where(cat, "start_ns = 1700000000123456789")["run_id"].to_list() == ["a"]
    assert catalog.where(cat, "abs(-9223372036854775808) > 0").height == 5
    assert catalog.where(cat, "abs(start_ns) > 9223372036854775806")["run_id"].to_list() == ["c", "d"]
    assert catalog.where(cat, "round(slope_deg, -1) = 10")["run_id"].to_list() == ["b", "e"]


@pytest.mark.parametrize(
    "text",
    [
        "round(slope_deg, 99999999999999999999) > 0",
        "round(slope_deg, 'a') > 0",
        "round(slope_deg, 40) > 0",
        "condition IN (1, 'a')",
        "condition = 'x'",
        "source > 3",
        "start_ns = 99999999999999999999",
        "abs(source) > 1",
        "slope_deg = 1e400",
    ],
)
def test_filter_arguments_are_checked_before_polars_sees_them(text: str) -> None:
    from workbench.core import catalog  # noqa: PLC0415

    with pytest.raises(catalog.CatalogError) as err:
        catalog.where(_catalogue(), text)
    assert "\n" not in str(err.value)


def _reference(node: tuple, row: dict):  # type: ignore[type-arg, no-untyped-def]
    """SQL's three-valued evaluation of a generated filter on one row (None is NULL)."""
    op = node[0]
    if op == "col":
        return row[node[1]]
    if op == "lit":
        return node[1]
    if op in ("and", "or"):
        a, b = _reference(node[1], row), _reference(node[2], row)
        if op == "and":
            return False if a is False or b is False else None if a is None or b is None else True
        return True if a is True or b is True else None if a is None or b is None else False
    if op == "not":
        a = _reference(node[1], row)
        return None if a is None else not a
    if op == "isnull":
        return _reference(node[1], row) is None
    if op == "in":
        a = _reference(node[1], row)
        return None if a is None else a in node[2]
    a, b = _reference(node[1], row), _reference(node[2], row)
    if a is None or b is None:
        return None
    ops = {
        "=": lambda: a == b,
        "<>": lambda: a != b,
        "<": lambda: a < b,
        "<=": lambda: a <= b,
        ">": lambda: a > b,
        ">=": lambda: a >= b,
        "+": lambda: a + b,
        "-": lambda: a - b,
        "*": lambda: a * b,
    }
    return ops[op]()


def _sql(node: tuple) -> str:  # type: ignore[type-arg]
    op = node[0]
    if op == "col":
        return node[1]
    if op == "lit":
        v = node[1]
        return "NULL" if v is None else f"'{v}'" if isinstance(v, str) else repr(v)
    if op in ("and", "or"):
        return f"({_sql(node[1])} {op.upper()} {_sql(node[2])})"
    if op == "not":
        return f"NOT ({_sql(node[1])})"
    if op == "isnull":
        return f"{_sql(node[1])} IS NULL"
    if op == "in":
        return f"{_sql(node[1])} IN ({', '.join(repr(v) for v in node[2])})"
    return f"({_sql(node[1])} {op} {_sql(node[2])})"


def test_generated_filters_never_trace_back_and_match_sql() -> None:
    """Filters generated over the catalogue's columns: each is evaluated, or refused with one
    CatalogError line, and what it selects equals SQL's three-valued evaluation row by row."""
    hyp = pytest.importorskip("hypothesis")
    st = hyp.strategies
    from workbench.core import catalog  # noqa: PLC0415

    ints = st.one_of(st.integers(-20, 20), st.sampled_from([2**63 - 1, -(2**63), 1_700_000_000_123_456_789]))
    nums = st.one_of(ints, st.sampled_from([0.0, 9.0, -7.5, 6.25, 2.5]))
    num_term = st.one_of(
        st.sampled_from([("col", "condition"), ("col", "slope_deg"), ("col", "start_ns")]),
        nums.map(lambda v: ("lit", v)),
    )
    num_expr = st.recursive(
        num_term,
        lambda inner: st.tuples(st.sampled_from(["+", "-", "*"]), inner, inner).filter(
            lambda t: not (t[0] == "*" and (t[1][0] in "+-*" or t[2][0] in "+-*"))  # a product of products is a float
        ),
        max_leaves=3,
    )
    str_term = st.one_of(st.just(("col", "source")), st.sampled_from(["sim", "field", "x"]).map(lambda v: ("lit", v)))
    comparison = st.one_of(
        st.tuples(st.sampled_from(["=", "<>", "<", "<=", ">", ">="]), num_expr, num_expr),
        st.tuples(st.sampled_from(["=", "<>"]), str_term, str_term),
        st.tuples(st.just("isnull"), st.sampled_from([("col", "condition"), ("col", "source"), ("col", "slope_deg")])),
        st.tuples(st.just("in"), st.just(("col", "condition")), st.lists(st.integers(0, 16), min_size=1, max_size=4)),
    )
    condition = st.recursive(
        comparison,
        lambda inner: st.one_of(
            st.tuples(st.sampled_from(["and", "or"]), inner, inner), st.tuples(st.just("not"), inner)
        ),
        max_leaves=4,
    )
    cat = _catalogue()
    rows = cat.to_dicts()

    @hyp.settings(max_examples=300, deadline=None, database=None, derandomize=True)
    @hyp.given(condition)
    def check(tree: tuple) -> None:  # type: ignore[type-arg]
        text = _sql(tree)
        try:
            got = catalog.where(cat, text)["run_id"].to_list()
        except catalog.CatalogError as err:
            assert "\n" not in str(err)
            return
        want = [r["run_id"] for r in rows if _reference(tree, r) is True]
        assert got == want, text

    check()


# ------------------------------------------------------------------ 4. recover checks what the summary says


def _imu_log(path: Path, n: int = 600, compression: str | None = None) -> Path:
    from workbench.core.logfile import LogWriter  # noqa: PLC0415

    t = np.arange(n, dtype=np.int64) * 10_000_000
    kw = {"compression": compression} if compression else {}
    with LogWriter(path, **kw) as w:  # type: ignore[arg-type]
        w.write_columns("/imu", t, {"linear_acceleration.z": 9.8 + 0.001 * np.arange(n), "orientation.w": 1.0})
    return path


def test_recover_takes_names_from_the_data_when_the_summary_lies(tmp_path: Path) -> None:
    import struct  # noqa: PLC0415
    import zlib  # noqa: PLC0415

    from workbench.core.doctor import doctor, recover  # noqa: PLC0415
    from workbench.core.logfile import LogReader  # noqa: PLC0415
    from workbench.core.records import read_footer  # noqa: PLC0415

    data = bytearray(_imu_log(tmp_path / "a.mcap").read_bytes())
    footer = read_footer(bytes(data))
    at = data.index(b"\x04\x00\x00\x00/imu", footer.summary_start)
    data[at + 4 : at + 8] = b"/evl"  # the summary renames the topic ...
    struct.pack_into("<I", data, len(data) - 12, zlib.crc32(bytes(data[footer.summary_start : len(data) - 12])))
    lied = tmp_path / "lied.mcap"
    lied.write_bytes(bytes(data))  # ... and its CRC is recomputed: it verifies
    assert not doctor(lied).ok
    rep = recover(lied, tmp_path / "saved.mcap")
    assert any("differs from the data section's" in n and "/evl" in n for n in rep.notes)
    assert doctor(tmp_path / "saved.mcap").ok
    with LogReader(tmp_path / "saved.mcap") as r:
        assert {t: i.count for t, i in r.topics().items()} == {"/imu": 600}


def test_a_chunk_whose_records_length_lies_is_read_by_its_crc(tmp_path: Path) -> None:
    import struct  # noqa: PLC0415

    from workbench.core.doctor import recover  # noqa: PLC0415
    from workbench.core.logfile import LogReader  # noqa: PLC0415
    from workbench.core.records import Op  # noqa: PLC0415

    data = bytearray(_imu_log(tmp_path / "a.mcap", compression="zstd").read_bytes())
    pos = 8
    while data[pos] != Op.CHUNK:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    (n,) = struct.unpack_from("<I", data, pos + 9 + 28)
    struct.pack_into("<Q", data, pos + 9 + 32 + n, 2**60)  # the first chunk's records-length field
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rep = recover(bad, tmp_path / "saved.mcap")
    assert any("records-length field is corrupt" in n for n in rep.notes)
    with LogReader(tmp_path / "saved.mcap") as r:
        assert r.topics()["/imu"].count == 600


# ------------------------------------------------------------------ 5. bombs inside the old bounds

BOMB = """
import resource, sys, time
from workbench.cli import main
t = time.perf_counter()
try:
    rc = main(sys.argv[1:])
except SystemExit as e:
    rc = e.code
# VmHWM: the peak since exec (ru_maxrss carries the test runner's own peak over fork and exec)
try:
    hwm = next(int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM"))
except (OSError, StopIteration):
    hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print("RESULT", rc, hwm // 1024, round(time.perf_counter() - t, 2))
"""


def test_a_bomb_inside_the_size_bounds_stays_inside_the_memory_budget(tmp_path: Path) -> None:
    """One zstd chunk declaring 1 GiB from 1 MiB (exactly the 1024x ratio bound), three times in
    one file: doctor, analyze stability and recover end in seconds, each under the memory budget."""
    import struct  # noqa: PLC0415

    import zstandard  # noqa: PLC0415

    from workbench.core.records import MAGIC, Op  # noqa: PLC0415

    body = zstandard.ZstdCompressor(level=1).compress(np.random.default_rng(0).bytes(1 << 20))
    out = bytearray(MAGIC) + struct.pack("<BQ", Op.HEADER, 8) + struct.pack("<II", 0, 0)
    for _ in range(3):
        head = struct.pack("<QQQI", 0, 0, 1 << 30, 0) + struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", len(body))
        out += struct.pack("<BQ", Op.CHUNK, len(head) + len(body)) + head + body
    out += struct.pack("<BQI", Op.DATA_END, 4, 0) + struct.pack("<BQQQI", Op.FOOTER, 20, 0, 0, 0) + MAGIC
    bomb = tmp_path / "bomb.mcap"
    bomb.write_bytes(bytes(out))
    for args in (
        ["doctor", str(bomb)],
        ["analyze", "stability", str(bomb)],
        ["recover", str(bomb), str(tmp_path / "s.mcap")],
    ):
        res = subprocess.run(
            [sys.executable, "-c", BOMB, *args], capture_output=True, text=True, timeout=120, check=False
        )
        line = next(x for x in res.stdout.splitlines() if x.startswith("RESULT"))
        _, _rc, rss_mb, seconds = line.split()
        assert "Traceback" not in res.stderr, res.stderr
        assert int(rss_mb) < 512 and float(seconds) < 30, (args, line)
        assert "memory budget" in res.stdout + res.stderr, (args, res.stdout[-300:], res.stderr[-300:])


# ------------------------------------------------------------------ 6. Ctrl-C stops long commands


def _interrupt_after(args: list[str], seconds: float, ready: str | None = None) -> tuple[int, str, float]:
    """Start ``workbench ARGS`` in its own session, wait (for ``ready`` on stdout, or ``seconds``),
    send SIGINT as a terminal's Ctrl-C does, and return (exit code, stderr, seconds to stop)."""
    import signal  # noqa: PLC0415
    import time  # noqa: PLC0415

    proc = subprocess.Popen(
        [sys.executable, "-m", "workbench.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        if ready is not None:
            assert proc.stdout is not None
            line = proc.stdout.readline()
            assert ready in line, line + (proc.stderr.read() if proc.stderr and proc.poll() is not None else "")
        time.sleep(seconds)
        assert proc.poll() is None, "the command ended before it was interrupted"
        t = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        took = time.monotonic() - t
        err = proc.stderr.read() if proc.stderr else ""
        return proc.returncode, err, took
    finally:
        if proc.poll() is None:
            proc.kill()


def test_ctrl_c_stops_serve_web_and_frees_its_ports(tmp_path: Path) -> None:
    import socket  # noqa: PLC0415

    pytest.importorskip("rerun")
    from sims.campaign import simulate_encounter  # noqa: PLC0415

    run = tmp_path / "runs" / "r.mcap"
    run.parent.mkdir()
    simulate_encounter(4, "flat", 0.0, 1, run, Config(), backend="kinematic")
    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(int(s.getsockname()[1]))
    rc, err, took = _interrupt_after(
        ["view", str(run), "--serve-web", "--port", str(ports[0]), "--grpc-port", str(ports[1])], 1.0, ready="open http"
    )
    assert rc == 0 and "Traceback" not in err and took < 15, (rc, err, took)
    for port in ports:
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", port)) != 0, f"port {port} is still served"


def test_ctrl_c_stops_a_sweep_and_its_workers(tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    args = ["sim", "sweep", "--preset", "paper-500", "--campaign", str(camp), "--workers", "2", "--backend", "physics"]
    rc, err, took = _interrupt_after(args, 8.0)
    assert rc == 130 and "interrupted" in err and "Traceback" not in err and took < 20, (rc, err[-400:], took)
    done = len(list((camp / "runs").glob("*.mcap"))) if (camp / "runs").is_dir() else 0
    assert done < 500  # it stopped; a resumed sweep completes what is left (tests/sims/test_sweep.py)
