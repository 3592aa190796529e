"""Every ingester against damaged input: no traceback, and either a sound, balanced MCAP or one
clear error with nothing at the destination (hypothesis draws the damage)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ingest.runner import ingest
from ingest.witmotion import encode
from workbench.core.doctor import doctor

ROOT = Path(__file__).resolve().parents[2]
FIELD = ROOT.parent / "shared" / "field_logs"
CASES: dict[str, int] = {}

CSV_MAP = 'format = "csv"\n[time]\ncolumn = "t"\nunit = "s"\n[[topic]]\nname = "/imu"\n[topic.fields]\n"linear_acceleration.z" = "az"\n"angular_velocity.z" = { column = "wz", unit = "deg/s" }\n'
WIT_MAP = 'format = "witmotion"\n'


def _csv() -> bytes:
    rows = ["t,az,wz"] + [f"{i * 0.01:.2f},9.8,{i % 7}" for i in range(300)]
    return ("\n".join(rows) + "\n").encode()


def _wit() -> bytes:
    n = 300
    t = 1_780_308_000 * 10**9 + np.arange(n, dtype=np.int64) * 10_000_000
    return encode(t, np.tile([0.0, 0.0, 9.8], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)))


def _prefix(name: str, size: int) -> bytes | None:
    p = FIELD / name
    return p.read_bytes()[:size] if p.exists() else None


BASES = {
    "csv": (_csv, CSV_MAP),
    "witmotion": (_wit, WIT_MAP),
    "ulog": (lambda: _prefix("ulog_px4_auav_x21__pyulog_sample.ulg", 300_000), None),
    "dataflash": (lambda: _prefix("dataflash_ardurover_erle_pxf_25-8-2014_61.BIN", 200_000), None),
}


def check(tmp: Path, kind: str, data: bytes, mapping: str | None) -> None:
    CASES[kind] = CASES.get(kind, 0) + 1
    src = tmp / f"in.{ {'csv': 'csv', 'witmotion': 'bin', 'ulog': 'ulg', 'dataflash': 'BIN'}[kind] }"
    src.write_bytes(data)
    mp = None
    if mapping:
        mp = tmp / "map.toml"
        mp.write_text(mapping)
    camp = tmp / "camp"
    fmt = None if kind in ("ulog", "dataflash") else kind
    rows = ingest([str(src)], camp, fmt=fmt, mapping=str(mp) if mp else None, progress=False)
    row = rows[0]
    out = Path(row.path)
    if row.status == "ingested":
        assert row.balanced, row
        assert doctor(out).ok
        out.unlink()
        (camp / "catalog.parquet").unlink()
    else:
        assert row.status == "error"
        assert "\n" not in row.error and str(src) in row.error
        assert not out.exists()
    assert not list(camp.glob("runs/.*tmp"))


damage = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("flip"), st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 7)), min_size=1, max_size=20)),
    st.tuples(st.just("garbage"), st.tuples(st.floats(0.0, 1.0), st.binary(min_size=1, max_size=200))),
)


def apply(data: bytes, dmg: tuple) -> bytes:  # type: ignore[type-arg]
    kind, arg = dmg
    if kind == "truncate":
        return data[: int(len(data) * arg)]
    if kind == "flip":
        b = bytearray(data)
        for frac, bit in arg:
            if b:
                b[min(len(b) - 1, int(len(b) * frac))] ^= 1 << bit
        return bytes(b)
    frac, junk = arg
    i = int(len(data) * frac)
    return data[:i] + junk + data[i:]


@pytest.mark.parametrize("kind", sorted(BASES))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(dmg=damage)
def test_damaged_input_never_breaks_an_ingester(tmp_path: Path, kind: str, dmg: tuple) -> None:  # type: ignore[type-arg]
    make, mapping = BASES[kind]
    data = make()
    if data is None:
        pytest.skip("../shared/field_logs is not in this checkout")
    check(tmp_path, kind, apply(data, dmg), mapping)


@pytest.mark.parametrize("kind", sorted(BASES))
def test_special_inputs(tmp_path: Path, kind: str) -> None:
    make, mapping = BASES[kind]
    data = make()
    if data is None:
        pytest.skip("../shared/field_logs is not in this checkout")
    for special in (b"", data[:1], data[:20], b"\xff" * 64 + data[64:], data[:8] + b"\xff\xff\xff\x7f" * 8 + data[40:]):
        check(tmp_path, kind, special, mapping)


def test_csv_specific_damage(tmp_path: Path) -> None:
    base = _csv().decode().splitlines()
    variants = [
        [*base[:1], "x" * 5000, *base[1:]],  # a garbage line
        base[:1] + [r.replace("9.8", "inf") for r in base[1:50]] + base[50:],  # inf values
        base[:1] + base[1:100] + base[1:100],  # duplicated block: repeated and backwards times
        ["t,az"] + [",".join(r.split(",")[:2]) for r in base[1:]],  # a mapped column missing
        base[:1] + [r + ",extra" for r in base[1:]],  # every line too wide
    ]
    for v in variants:
        check(tmp_path, "csv", ("\n".join(v) + "\n").encode(), CSV_MAP)


def test_report_case_count() -> None:
    print(f"robustness cases run: {CASES} (total {sum(CASES.values())})")
    assert sum(CASES.values()) >= 20
