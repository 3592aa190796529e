"""The campaign catalogue: one typed schema for sims and ingest, migration on read, a safe filter."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest

from ingest.runner import ingest
from sims.sweep import sweep
from workbench.core import catalog
from workbench.core.config import Config

ROOT = Path(__file__).resolve().parents[2]


def test_sims_and_ingest_share_one_typed_catalogue_and_the_readme_filter_works(tmp_path: Path) -> None:
    sweep("paper-500", tmp_path, Config(), backend="kinematic", limit=4, progress=False)
    ingest([str(ROOT / "sample_logs" / "field-1")], tmp_path, progress=False)
    cat = catalog.read(tmp_path)
    assert cat.schema["condition"] == pl.Int64 and cat.schema["dse_max"] == pl.Float64
    assert set(cat["source"].to_list()) == {"sim", "field"}
    # The example issue 13 reported failing, verbatim.
    chosen = catalog.where(cat, "condition = 4 AND outcome <> 'success'")
    assert chosen.height == 0
    assert catalog.where(cat, "condition = 4").height == 2  # the simulated run and the rig log of scenario 1
    assert catalog.where(cat, "source = 'field' AND run_id LIKE 'field-1%'").height == 1
    assert catalog.where(cat, "slope_deg BETWEEN 1 AND 10 OR condition IN (1, 2)").height >= 2
    assert catalog.where(cat, "NOT (dse_max IS NULL) AND lower(source) = 'sim'").height == 4


def test_an_older_catalogue_is_migrated_on_read(tmp_path: Path) -> None:
    old = pl.DataFrame({"run_id": ["a", "b"], "condition": ["4", ""], "slope_deg": ["9.0", "x"], "extra": [1, 2]})
    old.write_parquet(tmp_path / "catalog.parquet")
    cat = catalog.read(tmp_path)
    assert cat["condition"].to_list() == [4, None] and cat.schema["condition"] == pl.Int64
    assert cat["slope_deg"].to_list() == [9.0, None] and cat["extra"].to_list() == [1, 2]
    catalog.merge(tmp_path, [{"run_id": "c", "condition": 7}])
    assert pl.read_parquet(tmp_path / "catalog.parquet").schema["condition"] == pl.Int64


@pytest.mark.parametrize(
    "text",
    [
        "read_parquet('/etc/passwd') IS NULL",
        "read_csv('/etc/passwd') = 1",
        "repeat(run_id, 100000000) = 'x'",
        "condition IN (SELECT 1)",
        "(SELECT 1) = 1",
        "1; DROP TABLE x",
        "t.run_id = 'a'",
        "run_id = 'a' UNION SELECT * FROM y",
        "x" * 3000,
    ],
)
def test_a_filter_that_is_not_a_plain_condition_is_refused(text: str) -> None:
    frame = pl.DataFrame({"run_id": ["a"], "condition": [1]})
    with pytest.raises(catalog.CatalogError) as err:
        catalog.where(frame, text)
    msg = str(err.value)
    assert "\n" not in msg and "root:" not in msg  # one line, and no file was opened
