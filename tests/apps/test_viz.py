"""Playback recordings, read back with rerun's own reader: entities, timelines, counts, values."""

# ruff: noqa: E402 - rerun is optional: the module skips before importing what needs it

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from analysis.frames import topic_frame
from analysis.stability import stability_series
from ingest.runner import ingest
from sims.campaign import simulate_encounter
from workbench.core.config import Config
from workbench.viz.data import ViewError, dse_max, load
from workbench.viz.recording import build_campaign, build_run, save

ROOT = Path(__file__).resolve().parents[2]
# rerun warns (and ignores the setting) on a blueprint it cannot apply: that is a failure here
pytestmark = pytest.mark.filterwarnings("error::rerun.error_utils.RerunWarning")


def read_back(path: Path) -> tuple[dict[str, list[Any]], Any]:
    """entity -> record batches of a saved recording, and the reader."""
    import warnings  # noqa: PLC0415

    from rerun.chunk import RrdReader  # noqa: PLC0415

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a recording without its footer would warn here
        reader = RrdReader(path)
        out: dict[str, list[Any]] = {}
        for chunk in reader.store().stream().to_chunks():
            out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out, reader


def scalars(batches: list[Any]) -> np.ndarray:
    vals = [b.column("Scalars:scalars").to_pylist() for b in batches if "Scalars:scalars" in b.schema.names]
    return np.array([v[0] for part in vals for v in part], dtype=np.float64)


def rows_with(batches: list[Any], column: str) -> int:
    return sum(b.num_rows for b in batches if column in b.schema.names)


@pytest.fixture(scope="module")
def physics_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("view") / "runs" / "r.mcap"
    out.parent.mkdir(parents=True)
    simulate_encounter(4, "uphill", 9.0, 1, out, Config(), backend="physics")
    return out


def test_run_recording_holds_scene_plots_and_blueprint(physics_run: Path, tmp_path: Path) -> None:
    cfg = Config()
    rec, bp, notes, runs = build_run(physics_run, cfg)
    assert notes == []
    out = save(rec, bp, tmp_path / "r.rrd")
    ents, reader = read_back(out)
    assert reader.blueprints(), "the default blueprint is stored in the file"
    lab = runs[0].run_id
    for e in (
        "/world/terrain",
        f"/world/{lab}/obstacles/0",
        f"/world/{lab}/vehicle",
        f"/world/{lab}/vehicle/body",
        f"/world/{lab}/trajectory",
        *[f"/world/{lab}/vehicle/sonar/{g}" for g in "abcde"],
        f"/plots/attitude/roll/{lab}",
        f"/plots/dse/index/{lab}",
        "/plots/dse/critical",
        f"/plots/tracks/cmd_left/{lab}",
        f"/plots/tracks/measured_right/{lab}",
        f"/expert/{lab}",
    ):
        assert e in ents, e
    imu = topic_frame(physics_run, "/imu")
    odom = topic_frame(physics_run, "/odom")
    sonar = topic_frame(physics_run, "/sonar/c")
    assert len(scalars(ents[f"/plots/attitude/pitch/{lab}"])) == imu.height
    assert rows_with(ents[f"/world/{lab}/vehicle"], "Transform3D:translation") == odom.height
    assert rows_with(ents[f"/world/{lab}/vehicle/sonar/c"], "Arrows3D:vectors") == sonar.height
    # values: the DSE curve's maximum is the analysis' DSE max; the critical line is 7.26
    dse = scalars(ents[f"/plots/dse/index/{lab}"])
    assert dse.max() == pytest.approx(float(stability_series(physics_run, cfg)[0]["dse"].max()))
    assert dse.max() == pytest.approx(dse_max(runs[0]))
    assert scalars(ents["/plots/dse/critical"]).tolist() == pytest.approx([7.26, 7.26])
    pitch = scalars(ents[f"/plots/attitude/pitch/{lab}"])
    assert np.median(pitch[len(pitch) // 3 :]) < -5.0  # nose up on a 9 deg climb (REP-103: pitch < 0)
    # both timelines, run time from zero, source time = the file's own log times
    b = next(b for b in ents[f"/plots/attitude/roll/{lab}"] if "Scalars:scalars" in b.schema.names)
    assert {"run_time", "source_time"} <= set(b.schema.names)
    rt = b.column("run_time").cast("int64").to_numpy()
    st = b.column("source_time").cast("int64").to_numpy()
    assert rt[0] == int(imu["log_time"][0]) - runs[0].t0 and (st == imu["log_time"].to_numpy()).all()


def test_compare_overlays_two_runs_and_logs_the_errors(physics_run: Path, tmp_path: Path) -> None:
    field = tmp_path / "field"
    ingest([str(ROOT / "sample_logs" / "field-1")], field, progress=False)
    rig = next((field / "runs").glob("*.mcap"))
    rec, bp, notes, runs = build_run(physics_run, Config(), compare=rig)
    assert any("no /odom, /tf or /gps" in n for n in notes)
    ents, _ = read_back(save(rec, bp, tmp_path / "c.rrd"))
    a, b = runs[0].run_id, runs[1].run_id
    assert f"/plots/dse/index/{a}" in ents and f"/plots/dse/index/{b}" in ents
    assert f"/world/{a}/trajectory" in ents and f"/world/{b}/vehicle" not in ents
    doc = ents["/comparison"][0].column("TextDocument:text").to_pylist()[0][0]
    assert "steady-state centre speed ARE" in doc and "max heading error" in doc


def test_campaign_recording_one_subtree_per_run(tmp_path: Path) -> None:
    from sims.sweep import sweep  # noqa: PLC0415

    sweep("paper-500", tmp_path, Config(), backend="kinematic", workers=1, limit=4, progress=False)
    rec, bp, _, runs = build_campaign(tmp_path, Config(), "condition <= 2")
    assert len(runs) == 2
    ents, reader = read_back(save(rec, bp, tmp_path / "camp.rrd"))
    assert reader.blueprints()
    for r in runs:
        assert f"/runs/{r.run_id}/plots/dse/index/{r.run_id}" in ents
    with pytest.raises(ViewError, match="selects none"):
        build_campaign(tmp_path, Config(), "condition > 99")
    with pytest.raises(ViewError, match="no catalogue column 'nonsense_column'"):
        build_campaign(tmp_path, Config(), "nonsense_column = 1")
    # The filter is a condition over the catalogue, nothing else: files and table functions are refused.
    for bad, why in (
        ("read_parquet('/etc/passwd') IS NULL", "not allowed"),
        ("repeat(run_id, 100000000) = 'x'", "not allowed"),
        ("condition IN (SELECT 1)", "not"),
        ("1; DROP TABLE x", "condition"),
    ):
        with pytest.raises(ViewError, match=why):
            build_campaign(tmp_path, Config(), bad)


def test_unreadable_and_partial_runs(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(ViewError, match="unreadable MCAP"):
        load(bad, Config())
    p = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "view", str(bad), "--save", str(tmp_path / "x.rrd")],
        check=False,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
    assert not (tmp_path / "x.rrd").exists()


def test_cli_view_saves_by_default_into_the_campaign(physics_run: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "view", str(physics_run), "--json"],
        check=False,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    out = physics_run.parent.parent / "recordings" / f"{load(physics_run, Config()).run_id}.rrd"
    assert out.is_file() and str(out) in p.stdout


def test_serve_web_serves_the_viewer(physics_run: Path) -> None:
    import socket  # noqa: PLC0415
    import time  # noqa: PLC0415
    import urllib.request  # noqa: PLC0415

    def free_port() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])

    web, grpc = free_port(), free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "view",
            str(physics_run),
            "--serve-web",
            "--port",
            str(web),
            "--grpc-port",
            str(grpc),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert f"open http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy" in line, (
            line + proc.stderr.read() if proc.poll() is not None else line
        )
        for _ in range(50):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2) as resp:
                    assert resp.status == 200
                    break
            except OSError:
                time.sleep(0.2)
        else:
            pytest.fail(f"the web viewer never answered on port {web}")
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    # the server went with it: both ports are free again
    for port in (web, grpc):
        for _ in range(50):
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) != 0:
                    break
            time.sleep(0.1)
        else:
            pytest.fail(f"port {port} is still served after the command ended")


def test_a_run_of_source_streams_only_plays_back_its_numbers(tmp_path: Path) -> None:
    """A LeRobot data set's episode, ingested, has no contract topic: its numeric fields are plotted."""
    import polars as pl  # noqa: PLC0415

    from analysis.lerobot import write_lerobot  # noqa: PLC0415

    n = 50
    steps = pl.DataFrame(
        {
            "episode_id": ["ep"] * n,
            "run_id": ["r"] * n,
            "step": np.arange(n),
            "speed": np.linspace(0.0, 1.0, n),
            "turn": np.sin(np.arange(n) / 5.0),
        }
    )
    episodes = pl.DataFrame(
        {"episode_id": ["ep"], "run_id": ["r"], "split": ["train"], "start_ns": [10**18], "synthetic": [True]}
    )
    write_lerobot(tmp_path / "lr", steps, episodes, ["ep"], 10, ("speed",), ("turn",), {"ep": "drive"}, "toy")
    rows = ingest([str(tmp_path / "lr")], tmp_path / "camp", progress=False)
    assert [r.status for r in rows] == ["ingested"]
    run = tmp_path / "camp" / "runs" / "lerobot-ep.mcap"
    d = load(run, Config())
    assert set(d.sources) == {"/lerobot/observation/state", "/lerobot/action"}
    assert any("no contract topics" in note for note in d.notes)
    rec, bp, _, _ = build_run(run, Config())
    got, _ = read_back(save(rec, bp, tmp_path / "s.rrd"))
    speed = next(v for k, v in got.items() if k.endswith("sources/lerobot_observation_state/speed/lerobot-ep"))
    assert np.allclose(scalars(speed), np.linspace(0.0, 1.0, n), atol=1e-6)


def test_angles_unwrapped_a_block_at_a_time_are_numpys_floats() -> None:
    """The plots' unwrap in blocks (bounded memory on an hour of IMU) gives np.unwrap's floats,
    bit for bit: wraps both ways, a jump of exactly pi, NaN (as zero, or carried on as numpy
    does), series shorter than a block and one sample."""
    from workbench.viz.recording import unwrapped_deg  # noqa: PLC0415

    rng = np.random.default_rng(5)
    x = np.mod(np.cumsum(rng.normal(0, 1.2, 50_001)) + np.pi, 2 * np.pi) - np.pi
    x[1000:1002] = (0.0, np.pi)
    holes = x.copy()
    holes[::97] = np.nan
    for block in (7, 1000, 1 << 18):
        assert np.array_equal(unwrapped_deg(x, block=block), np.degrees(np.unwrap(x)))
        want = np.degrees(np.unwrap(np.nan_to_num(holes)))
        assert np.array_equal(unwrapped_deg(holes, nan_as_zero=True, block=block), want)
        assert np.array_equal(unwrapped_deg(holes, block=block), np.degrees(np.unwrap(holes)), equal_nan=True)
    for short in (x[:0], x[:1], x[:2]):
        assert np.array_equal(unwrapped_deg(short, block=7), np.degrees(np.unwrap(short)))


def test_a_long_series_is_cut_to_each_time_buckets_min_and_max(tmp_path: Path) -> None:
    """An hour-long log is not sent sample by sample: each plotted series keeps at most
    ``PLOT_POINTS``, every time bucket's smallest and largest, so single-sample spikes stay."""
    from workbench.core.logfile import LogWriter  # noqa: PLC0415
    from workbench.viz.recording import PLOT_POINTS, min_max_buckets  # noqa: PLC0415

    rng = np.random.default_rng(3)
    n = 120_000  # two minutes at 1 kHz
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    az = 9.81 + rng.normal(0, 0.2, n)
    spikes = rng.choice(n, 40, replace=False)
    az[spikes[:20]] += 30.0
    az[spikes[20:]] -= 30.0
    tt, vv = min_max_buckets(t, az)
    assert vv.size <= PLOT_POINTS and np.all(np.diff(tt) > 0)
    assert set(tt.tolist()) >= set(t[spikes].tolist())  # every spike, up and down, is kept
    assert min_max_buckets(t[:5000], az[:5000])[1].size == 5000  # a short series is sent whole
    # Against the definition, ties and a gap included: per bucket the first of its minima and the
    # last of its maxima.
    tg = t.copy()
    tg[n // 3 :] += 10**12
    level = np.round(az, 1)
    for pts in (2000, 64):
        width = -(-(int(tg[-1]) - int(tg[0])) // (pts // 2))
        bucket = np.minimum((tg - tg[0]) // width, pts // 2 - 1)
        want = set()
        for b in np.unique(bucket):
            idx = np.flatnonzero(bucket == b)
            want |= {int(idx[np.argmin(level[idx])]), int(idx[::-1][np.argmax(level[idx][::-1])])}
        got_t, got_v = min_max_buckets(tg, level, pts)
        assert got_t.tolist() == tg[sorted(want)].tolist() and got_v.tolist() == level[sorted(want)].tolist()
    run = tmp_path / "runs" / "long.mcap"
    with LogWriter(run) as w:
        w.write_columns(
            "/imu",
            t,
            {"header.stamp": t, "orientation.w": np.ones(n), "linear_acceleration.z": az},
        )
    rec, bp, _, _ = build_run(run, Config())
    series, _ = read_back(save(rec, bp, tmp_path / "long.rrd"))
    [ent] = [e for e in series if e.endswith("/acceleration/z/long")]
    sent = scalars(series[ent])
    assert sent.size <= PLOT_POINTS and sent.max() == az.max() and sent.min() == az.min()
