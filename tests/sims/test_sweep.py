"""Sweeps: presets, idempotent resumable tasks, the catalogue, and the Ray executor."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest

from sims.scenario import FIELD_PRESETS, preset_scenario, preset_size
from sims.sweep import success_table, sweep
from workbench.core.config import Config
from workbench.core.errors import ScenarioError


def test_paper_500_covers_every_condition_and_slope_kind(config: Config) -> None:
    assert preset_size("paper-500") == 500
    runs = [preset_scenario("paper-500", i, config) for i in range(500)]
    combos = {(s.condition, s.slope_kind) for s in runs}
    assert len(combos) == 60
    assert all(0 <= s.slope_deg <= 20 for s in runs)
    assert len({s.name for s in runs}) == 500


def test_field_presets_are_the_papers_scenarios(config: Config) -> None:
    for name, (cond, kind, slope, _) in FIELD_PRESETS.items():
        sc = preset_scenario(name, 0, config)
        assert (sc.condition, sc.slope_kind, sc.slope_deg, sc.ground) == (cond, kind, slope, "ramp")
    with pytest.raises(ScenarioError, match="known presets"):
        preset_size("paper-5000")


def test_sweep_resumes_and_skips_finished_runs(tmp_path: Path, config: Config) -> None:
    rows = sweep("paper-500", tmp_path, config, backend="kinematic", workers=1, limit=3, progress=False).rows
    assert [r["skipped"] for r in rows] == [False] * 3
    first = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").iterdir()}
    rows = sweep("paper-500", tmp_path, config, backend="kinematic", workers=2, limit=5, progress=False).rows
    assert sum(r["skipped"] for r in rows) == 3
    assert all((tmp_path / "runs" / n).stat().st_mtime_ns == t for n, t in first.items())
    cat = pl.read_parquet(tmp_path / "catalog.parquet")
    assert cat.height == 5
    assert set(cat.columns) >= {
        "run_id",
        "condition",
        "slope_kind",
        "slope_deg",
        "seed",
        "outcome",
        "dse_max",
        "min_clearance_m",
    }
    assert not list(tmp_path.glob("**/*.tmp"))
    table = success_table(rows)
    assert table[-1]["condition"] == "all"


def test_a_killed_sweep_leaves_nothing_partial(tmp_path: Path) -> None:
    root = str(Path(__file__).resolve().parents[2])
    code = (
        f"import sys; sys.path.insert(0, {root!r})\n"
        "from sims.sweep import sweep\nfrom workbench.core.config import Config\n"
        f"sweep('paper-500', {str(tmp_path)!r}, Config(), backend='physics', workers=1, limit=50, progress=False)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        proc.wait(timeout=2.5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    runs = list((tmp_path / "runs").glob("*.mcap")) if (tmp_path / "runs").exists() else []
    for p in runs:  # every file that exists is complete
        from workbench.core.doctor import doctor  # noqa: PLC0415

        assert doctor(p).ok, p
    rows = sweep(
        "paper-500", tmp_path, Config(), backend="physics", workers=1, limit=len(runs) + 1, progress=False
    ).rows
    assert sum(r["skipped"] for r in rows) == len(runs)


def test_sweep_cli_json(tmp_path: Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "sim",
            "sweep",
            "--preset",
            "field-2",
            "--campaign",
            str(tmp_path),
            "--workers",
            "1",
            "--json",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["runs"] == 1 and out["rows"][0]["condition"] == 14


def test_a_uri_campaign_takes_runs_from_the_workers_and_pulls_back(tmp_path: Path, config: Config) -> None:
    """``--campaign file://...`` (a shared mount): the workers write the runs, the driver the
    catalogue; the bytes equal a local sweep's; a resume skips; pull checks every digest."""
    from workbench.core import catalog  # noqa: PLC0415
    from workbench.core.doctor import doctor  # noqa: PLC0415
    from workbench.core.store import Store, StoreError  # noqa: PLC0415

    uri = (tmp_path / "shared" / "camp").as_uri()
    rows = sweep("paper-500", uri, config, backend="kinematic", workers=2, limit=3, progress=False).rows
    assert [r["path"].startswith(uri + "/runs/") for r in rows] == [True] * 3
    local = sweep("paper-500", tmp_path / "local", config, backend="kinematic", workers=1, limit=3, progress=False).rows
    shared = tmp_path / "shared" / "camp"
    for r in local:
        assert (shared / "runs" / Path(r["path"]).name).read_bytes() == Path(r["path"]).read_bytes()
    assert not list(shared.rglob("*.tmp"))
    cat = catalog.read(uri)
    assert sorted(cat["run_id"].to_list()) == sorted(r["run_id"] for r in rows)
    again = sweep("paper-500", uri, config, backend="kinematic", workers=2, limit=4, progress=False).rows
    assert sum(bool(r.get("skipped")) for r in again) == 3 and len(catalog.read(uri)) == 4

    dest = tmp_path / "here"
    got = catalog.pull(uri, dest, progress=False)
    assert (got.copied, got.kept, got.problems) == (4, 0, ())
    assert all(doctor(f).ok for f in (dest / "runs").glob("*.mcap"))
    assert all(Path(p).is_relative_to(dest) for p in catalog.read(dest)["path"].to_list())
    victim = sorted((shared / "runs").glob("*.mcap"))[0]
    victim.write_bytes(victim.read_bytes()[:-100])  # damaged on the share after the sweep
    (dest / "runs" / victim.name).unlink()
    got = catalog.pull(uri, dest, progress=False)
    assert (got.copied, got.kept) == (0, 3)
    assert [p.run_id for p in got.problems] == [victim.stem] and "digest" in got.problems[0].reason
    assert not (dest / "runs" / victim.name).exists()
    redo = sweep("paper-500", uri, config, backend="kinematic", workers=1, limit=4, progress=False).rows
    assert [r["run_id"] for r in redo if r.get("redone")] == [victim.stem]  # the sweep redoes it

    store = Store(uri)
    for bad in ("../escape.mcap", "runs/../../x", "/etc/passwd", ""):
        with pytest.raises(StoreError, match="not a name inside"):
            store.put(bad, b"x")
    with pytest.raises(StoreError, match="campaign URIs may be"):
        Store("ftp://host/camp")


def test_uri_campaigns_in_the_cli(tmp_path: Path) -> None:
    uri = (tmp_path / "camp").as_uri()
    wb = [sys.executable, "-m", "workbench.cli"]
    run = subprocess.run(
        [*wb, "sim", "sweep", "--preset", "paper-500", "--campaign", uri, "--limit", "2", "--backend", "kinematic"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert f"catalogue: {uri}/catalog.d/" in run.stdout and "campaign pull" in run.stdout
    env = {**os.environ, "WORKBENCH_CACHE": str(tmp_path / "cache")}
    other = subprocess.run(
        [*wb, "dataset", "export", "--campaign", uri, "--name", "x"],
        capture_output=True,
        text=True,
        check=False,
        env=env,
    )  # two runs: too few for a test split; nothing of it reaches the store
    last = other.stderr.strip().splitlines()[-1]  # after the progress bars: one line naming the URI
    assert other.returncode == 2 and last.startswith(f"workbench: error: {uri}: ") and "Traceback" not in other.stderr
    assert not (tmp_path / "camp" / "datasets").exists()
    field = Path(__file__).resolve().parents[2] / "sample_logs" / "field-1"
    ing = subprocess.run(
        [*wb, "ingest", str(field), "--campaign", uri, "--json"], capture_output=True, text=True, check=False, env=env
    )
    assert ing.returncode == 0, ing.stderr
    assert json.loads(ing.stdout)["runs"][0]["output"] == f"{uri}/runs/field-1-rig.mcap"
    assert (tmp_path / "camp" / "runs" / "field-1-rig.mcap").is_file()
    from workbench.core import catalog  # noqa: PLC0415

    cat = catalog.read(uri)
    assert sorted(cat["run_id"].to_list())[0] == "field-1-rig" and cat.height == 3
    assert set(cat["path"].to_list()) == {f"{uri}/runs/{r}.mcap" for r in cat["run_id"].to_list()}
    again = subprocess.run(
        [*wb, "ingest", str(field), "--campaign", uri], capture_output=True, text=True, check=False, env=env
    )
    assert again.returncode == 0 and "skipped" in again.stdout, again.stderr  # the store's catalogue knows it
    rep = subprocess.run([*wb, "report", "--campaign", uri], capture_output=True, text=True, check=False, env=env)
    assert rep.returncode == 0 and f"written to {uri}/reports/" in rep.stdout, rep.stderr
    assert list((tmp_path / "camp" / "reports").glob("*/report.md"))
    pulled = subprocess.run(
        [*wb, "campaign", "pull", uri, str(tmp_path / "here")], capture_output=True, text=True, check=False
    )
    assert pulled.returncode == 0 and "3 runs copied" in pulled.stdout, pulled.stderr  # the ingested one too


def test_the_reading_tools_take_a_uri_campaign_as_it_is(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """doctor, analyze and view read a URI campaign (or one of its runs) without a pull: from a
    copy in the cache, each run checked against its catalogue digest; a damaged one is named."""
    from analysis.frames import each_run  # noqa: PLC0415
    from workbench.core import catalog  # noqa: PLC0415
    from workbench.core.doctor import doctor  # noqa: PLC0415

    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path / "cache"))
    uri = (tmp_path / "share" / "camp").as_uri()
    rows = sweep("paper-500", uri, Config(), backend="kinematic", workers=1, limit=3, progress=False).rows
    first = sorted(r["path"] for r in rows)[0]
    env = {**os.environ, "WORKBENCH_CACHE": str(tmp_path / "cache")}
    wb = [sys.executable, "-m", "workbench.cli"]
    doc = subprocess.run([*wb, "doctor", first, "--json"], capture_output=True, text=True, check=False, env=env)
    assert doc.returncode == 0, doc.stderr
    assert json.loads(doc.stdout)["path"] == first
    peaks = subprocess.run(
        [*wb, "analyze", "peaks", uri, "--json"], capture_output=True, text=True, check=False, env=env
    )
    assert peaks.returncode == 0, peaks.stderr
    stab = subprocess.run([*wb, "analyze", "stability", first], capture_output=True, text=True, check=False, env=env)
    assert stab.returncode == 0 and "Traceback" not in stab.stderr, stab.stderr
    copy, missing = catalog.local_copy(uri)
    assert missing == () and sorted(p.name for p in (copy / "runs").glob("*.mcap")) == sorted(
        Path(r["path"]).name for r in rows
    )
    victim = tmp_path / "share" / "camp" / "runs" / Path(first).name
    victim.write_bytes(victim.read_bytes()[:-100])  # damaged on the share after the sweep
    (copy / "runs" / victim.name).unlink()
    done, passed = each_run([uri], lambda run: run.name)
    assert len(done) == 2 and len(passed) == 1 and victim.stem in passed[0] and "digest" in passed[0]
    rep = doctor(first)  # the object itself, not the cache's sound copy of it
    assert not rep.ok and "does not match its catalogue digest" in rep.problems[0]
    bad = subprocess.run([*wb, "doctor", first], capture_output=True, text=True, check=False, env=env)
    assert bad.returncode == 1 and "digest" in bad.stdout and "Traceback" not in bad.stderr
    with pytest.raises(catalog.CatalogError, match="no such run"):
        catalog.local_copy(uri + "/runs/nothing.mcap")


def test_the_catalogue_is_written_as_runs_finish_and_when_a_sweep_is_stopped(
    tmp_path: Path, config: Config, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every FLUSH_EVERY_RUNS finished runs, and on Ctrl-C: a stopped (or killed) driver's
    runs are in the catalogue, so the resumed sweep compares digests instead of re-checking."""
    import sims.sweep as sw  # noqa: PLC0415
    from workbench.core import catalog  # noqa: PLC0415

    writes: list[int] = []
    real_write, real_task = sw.write_catalog, sw.simulate_task

    def counting(rows: list[dict], root: object) -> object:
        writes.append(len(rows))
        return real_write(rows, root)

    def stops_at_the_fourth(task: sw.Task) -> dict:
        if task.index == 3:
            raise KeyboardInterrupt
        return real_task(task)

    monkeypatch.setattr(catalog, "FLUSH_EVERY_RUNS", 2)
    monkeypatch.setattr(sw, "write_catalog", counting)
    monkeypatch.setattr(sw, "simulate_task", stops_at_the_fourth)
    with pytest.raises(KeyboardInterrupt):
        sweep("paper-500", tmp_path / "camp", config, backend="kinematic", workers=1, limit=6, progress=False)
    assert writes == [2, 1]  # the first two runs, then the third when stopped
    assert catalog.read(tmp_path / "camp")["run_id"].to_list() == [f"paper-500-00{i}-s{i}-kinematic" for i in range(3)]
    monkeypatch.setattr(sw, "simulate_task", real_task)
    res = sweep("paper-500", tmp_path / "camp", config, backend="kinematic", workers=1, limit=6, progress=False)
    assert res.skipped == 3 and len(res.runs) == 6 and not any(r.get("redone") for r in res.runs)


def test_writers_at_once_lose_no_row_of_a_uri_catalogue(tmp_path: Path) -> None:
    """Each write of a URI campaign's catalogue is an object of its own (no read-modify-write,
    so no lock an object store must honour): eight writers at once, every row kept; a later row
    of a run replaces an earlier one; a catalogue.parquet of an earlier version is its base."""
    from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

    from workbench.core import catalog  # noqa: PLC0415
    from workbench.core.store import Store  # noqa: PLC0415

    uri = (tmp_path / "camp").as_uri()
    base = pl.DataFrame({"run_id": ["old-0"], "source": ["sim"], "outcome": ["success"]})
    (tmp_path / "camp").mkdir()
    base.write_parquet(tmp_path / "camp" / "catalog.parquet")

    def write(k: int) -> None:
        catalog.merge(uri, [{"run_id": f"w{k}-{i}", "source": "sim", "outcome": "success"} for i in range(5)])

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(write, range(8)))
    got = catalog.read(uri)
    assert got.height == 41 and got["run_id"].to_list() == sorted(got["run_id"].to_list())
    catalog.merge(uri, [{"run_id": "w3-1", "source": "sim", "outcome": "collision"}])
    again = catalog.read(uri)
    assert again.height == 41 and again.filter(pl.col("run_id") == "w3-1")["outcome"].to_list() == ["collision"]
    assert len(Store(uri).names(catalog.ROWS)) == 9 and catalog.has_catalogue(uri)


def test_compacting_a_uri_catalogue_while_writers_write_loses_no_row(tmp_path: Path) -> None:
    """``campaign compact`` merges the catalogue objects into one without a lock: writers,
    readers and other compactions at once keep every row, and a later row of a run still wins."""
    from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

    from workbench.core import catalog  # noqa: PLC0415
    from workbench.core.store import Store  # noqa: PLC0415

    uri = (tmp_path / "camp").as_uri()
    (tmp_path / "camp").mkdir()
    pl.DataFrame({"run_id": ["old-0"], "source": ["sim"], "outcome": ["success"]}).write_parquet(
        tmp_path / "camp" / "catalog.parquet"
    )
    for k in range(6):
        catalog.merge(uri, [{"run_id": f"a{k}", "source": "sim", "outcome": "success"}])
    catalog.merge(uri, [{"run_id": "a2", "source": "sim", "outcome": "collision"}])
    before = catalog.read(uri)
    res = catalog.compact(uri)
    assert (res.merged, res.removed, res.rows) == (8, 8, 7)
    assert Store(uri).names(catalog.ROWS) == [res.into.removeprefix(uri + "/")]
    assert not Store(uri).exists(catalog.CATALOG)
    assert catalog.read(uri).equals(before)
    assert catalog.compact(uri).merged == 0  # one object: nothing to do

    def write(k: int) -> None:
        for i in range(10):
            catalog.merge(uri, [{"run_id": f"w{k}-{i}", "source": "sim", "outcome": "success"}])

    def squash(_: int) -> None:
        for _ in range(10):
            catalog.compact(uri)
            catalog.read(uri)

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda j: write(j) if j < 5 else squash(j), range(8)))
    got = catalog.read(uri)
    assert got.height == 7 + 50 and got.filter(pl.col("run_id") == "a2")["outcome"].to_list() == ["collision"]
    out = subprocess.run(
        [sys.executable, "-m", "workbench", "campaign", "compact", uri, "--json"],
        check=False,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["rows"] == 57 and len(Store(uri).names(catalog.ROWS)) == 1
    assert catalog.read(uri).equals(got)
