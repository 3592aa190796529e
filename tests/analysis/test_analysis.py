"""Analysis: frames and cache, alignment, derivatives honest at gaps, DSE events, Table VI peaks."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from analysis.derived import derivative, segments
from analysis.frames import AnalysisError, align, cache_dir, topic_frame
from analysis.peaks import peaks, rows
from analysis.stability import events, stability_series, stability_summary
from workbench.core.config import Config
from workbench.core.features import FEATURES
from workbench.core.logfile import LogWriter


def test_savitzky_golay_is_exact_on_a_quadratic_and_stops_at_gaps(config: Config) -> None:
    t = np.arange(60, dtype=np.int64) * 10_000_000
    t[30:] += 1_000_000_000  # a 1 s gap
    t[57:] += 1_000_000_000  # and another, leaving a 3-sample segment
    ts = t / 1e9
    d = derivative(t, ts**2, config.analysis)
    assert segments(t, 3.0) == [(0, 30), (30, 57), (57, 60)]
    assert np.allclose(d[:30], 2 * ts[:30]) and np.allclose(d[30:57], 2 * ts[30:57])
    assert np.isnan(d[57:]).all()  # shorter than the 5-sample window: no derivative


def test_the_analysis_differentiates_as_the_vehicle_does() -> None:
    """The default Savitzky-Golay slope is the simulated vehicle's online 5-sample slope, so the
    offline DSE and Table VI read the angular accelerations the vehicle judged itself by (with
    the 9-sample window of before, the field presets' Table VI roll was half the vehicle's)."""
    from workbench.core.stability import angular_acceleration  # noqa: PLC0415

    cfg = Config().analysis
    t = np.arange(400, dtype=np.int64) * 10_000_000
    gyro = np.cumsum(np.random.default_rng(3).normal(0.0, 0.05, (400, 3)), axis=0)
    h = cfg.window_samples(0.01) // 2
    off, on = derivative(t, gyro, cfg)[h:-h], angular_acceleration(t, gyro)[h:-h]
    assert np.allclose(off, on, rtol=0.0, atol=1e-9)


def test_the_imu_derivatives_have_no_value_where_no_window_is_centred() -> None:
    """At a segment's ends Savitzky-Golay extrapolates its quadratic; a jolt in the last sample
    then reads as a peak no centred window sees (on the field presets, the largest roll of 19
    runs of 90). The IMU's derivatives leave those samples empty, at every gap too."""
    from analysis.derived import with_derivatives  # noqa: PLC0415

    cfg = Config().analysis
    h = cfg.window_samples(0.01) // 2
    t = np.arange(300, dtype=np.int64) * 10_000_000
    t[150:] += 500_000_000  # a gap: two segments
    gyro = np.zeros((300, 3))
    gyro[-1, 0] = 0.05  # a jolt in the very last sample
    extrapolated = derivative(t, gyro, cfg)
    assert abs(extrapolated[-1, 0]) > 3.0  # what the ends read without a centred window
    imu = pl.DataFrame(
        {"log_time": t}
        | {f"angular_velocity.{a}": gyro[:, i] for i, a in enumerate("xyz")}
        | {f"linear_acceleration.{a}": np.zeros(300) for a in "xyz"}
    )
    alpha = with_derivatives(imu, cfg)["alpha_x"].to_numpy()
    empty = np.isnan(alpha)
    ends = [0, 1, 148, 149, 150, 151, 298, 299]
    assert empty[ends].all() and empty.sum() == 4 * h
    assert np.nanmax(np.abs(alpha)) == pytest.approx(0.05 * 2 / 10 / 0.01)  # the centred windows that hold the jolt


def test_long_series_are_differentiated_and_scored_in_pieces_as_in_one_pass(
    sim_run: Path, config: Config, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The derivative filter and the DSE work a block of rows at a time (bounded memory on long
    logs): the same floats as one pass over the whole series, ends and gaps included."""
    import analysis.stability as stab  # noqa: PLC0415
    from analysis.derived import attitude, with_derivatives  # noqa: PLC0415
    from workbench.core import stats  # noqa: PLC0415

    imu = attitude(topic_frame(sim_run, "/imu"))
    t = imu["log_time"].to_numpy().copy()
    t[t.size // 2 :] += 5 * 10**9  # a gap: two segments
    imu = imu.with_columns(log_time=pl.Series(t))
    whole = with_derivatives(imu, config.analysis)
    one = stab.dse(whole, config, 9.0)["dse"].to_numpy()
    monkeypatch.setattr(stats, "SAVGOL_BLOCK_ROWS", 7)
    monkeypatch.setattr(stab, "DSE_SLICE_ROWS", 13)
    pieces = with_derivatives(imu, config.analysis)
    for c in ("alpha_x", "alpha_y", "alpha_z", "jerk_x", "jerk_y", "jerk_z"):
        assert np.array_equal(whole[c].to_numpy(), pieces[c].to_numpy(), equal_nan=True), c
    assert np.isnan(whole["alpha_x"].to_numpy()).sum() > 4  # the ends of both segments
    assert np.array_equal(stab.dse_values(imu, config, 9.0), one, equal_nan=True)


def test_alignment_strategies() -> None:
    left = pl.DataFrame({"log_time": [0, 10, 20, 30]})
    right = pl.DataFrame({"log_time": [0, 20, 40], "v": [0.0, 2.0, 4.0]})
    hold = align(left, right, "hold")["v"].to_list()
    near = align(left, right, "nearest")["v"].to_list()
    lin = align(left, right, "linear")["v"].to_list()
    assert hold == [0.0, 0.0, 2.0, 2.0]
    assert near[0] == 0.0 and near[2] == 2.0
    assert lin == pytest.approx([0.0, 1.0, 2.0, 3.0])
    assert align(left, right, "hold", tolerance_ns=5)["v"].to_list() == [0.0, None, 2.0, None]
    with pytest.raises(AnalysisError, match="strategy"):
        align(left, right, "cubic")


def test_topic_frames_are_cached_by_hash(sim_run: Path) -> None:
    a = topic_frame(sim_run, "/imu")
    cached = list(cache_dir(sim_run).glob("*imu.parquet"))
    assert len(cached) == 1
    b = topic_frame(sim_run, "/imu")
    assert a.equals(b)
    with pytest.raises(AnalysisError, match="no /gps topic"):
        topic_frame(sim_run, "/gps")


def test_events_report_each_crossing(tmp_path: Path, config: Config, monkeypatch: pytest.MonkeyPatch) -> None:
    n = 400
    t = np.arange(n, dtype=np.int64) * 10_000_000
    wz = np.zeros(n)
    wz[100:110] = np.linspace(0, 2.0, 10)  # a yaw-rate ramp of 20 rad/s^2 for 0.1 s
    with LogWriter(tmp_path / "r.mcap") as w:
        w.write_columns("/imu", t, {"linear_acceleration.z": 9.80665, "angular_velocity.z": wz, "orientation.w": 1.0})
    frame, info = stability_series(tmp_path / "r.mcap", config)
    ev = events(frame)
    yaw = ev.filter(pl.col("limit") == "over_a_rx")
    assert yaw.height >= 1 and abs(yaw["peak"].max()) > config.stability.a_rx_max
    assert 0.9 < yaw["start_s"][0] < 1.1
    assert info.slope_source == "attitude" and info.slope_deg == pytest.approx(0.0)
    import analysis.stability as stab  # noqa: PLC0415

    monkeypatch.setattr(stab, "DSE_SLICE_ROWS", 53)  # the crossing at samples 100-110 straddles two slices
    sliced, _, _ = stab.event_series(tmp_path / "r.mcap", config)
    assert events(sliced).equals(ev)


def test_the_summary_scores_a_run_in_slices_as_the_whole_series_does(
    sim_run: Path, config: Config, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``event_series`` (what ``analyze stability`` and ``analyze peaks`` use, a slice of rows at
    a time) gives the events, maxima and counts the whole per-sample series gives."""
    import analysis.stability as stab  # noqa: PLC0415

    frame, info = stability_series(sim_run, config)
    monkeypatch.setattr(stab, "DSE_SLICE_ROWS", 97)
    sliced, maxima, sinfo = stab.event_series(sim_run, config)
    assert sinfo == info and sliced.height == frame.height > 3 * 97
    assert sliced.columns == list(stab.EVENT_COLUMNS)
    assert events(sliced).equals(events(frame))
    for k in ("dse", "dse_off", "dse_literal"):
        assert maxima[k] == float(np.nanmax(frame[k].to_numpy())), k
    assert peaks(sim_run, config).values["DSE (max)"] == maxima["dse"]


def test_table_vi_of_a_simulated_run(sim_run: Path, config: Config) -> None:
    col = peaks(sim_run, config)
    vals = col.values
    assert [label for label, _ in rows(config)] == list(vals)
    assert vals["slope angle (deg)"] == pytest.approx(-6.0)  # cross slope, signed as Table VI's exp 3
    assert 0.9 < vals["z-axis (vertical) (g)"] < 2.0
    # the paper's reading (docs/spec.md section 4): around x is the heading (yaw)
    assert "around the x-axis (yaw) (rad/s^2)" in vals and "around the z-axis (pitch) (rad/s^2)" in vals
    assert 0 < vals["DSE (max)"] < config.stability.dse_critical


def test_analyze_cli(sim_run: Path, tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "analyze", "stability", str(sim_run), "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)["runs"][0]
    assert out["dse_max"] > 0 and out["dse_critical"] == pytest.approx(7.26)
    res = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "analyze", "peaks", str(sim_run), "--md"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0 and "| around the z-axis (pitch) (rad/s^2) |" in res.stdout
    no_imu = tmp_path / "noimu.mcap"
    with LogWriter(no_imu) as w:
        w.write_columns("/sonar/a", np.arange(3), {"range": 1.0})
    res = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "analyze", "peaks", str(no_imu)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 2 and "no /imu topic" in res.stderr and "Traceback" not in res.stderr
    fig = tmp_path / "vi.png"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "analyze",
            "peaks",
            str(sim_run),
            "--paper",
            "--json",
            "--plot",
            str(fig),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    cmp = json.loads(res.stdout)["paper"]
    assert cmp["runs"] == 1 and [r["indicator"] for r in cmp["rows"]] == [label for label, _ in rows(Config())][1:]
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not list(tmp_path.glob(".vi.png*"))
    res = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "analyze", "peaks", str(sim_run), "--paper", "--csv"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 2 and "--paper has no CSV form" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "analyze", "peaks", str(sim_run), "--plot", str(tmp_path / "vi.jpeg")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert (
        res.returncode == 2 and "name a .png, .svg or .pdf file" in res.stderr and not (tmp_path / "vi.jpeg").exists()
    )


def test_runs_against_table_vi_count_what_is_inside_its_band() -> None:
    """The band is 25% beyond the three experiments' magnitudes; a run counts as inside on every
    judged indicator only when each is inside (lateral and forward g are shown, not counted)."""
    from analysis.peaks import Column, against_paper, paper_band  # noqa: PLC0415

    cfg = Config()
    assert paper_band("a_rx") == pytest.approx((0.75 * 7.76, 1.25 * 12.13))
    assert paper_band("a_z") == pytest.approx((0.75 * 1.32, 1.25 * 1.60))
    labels = [label for label, _ in rows(cfg)]

    def col(name: str, yaw: float, lateral: float) -> Column:
        vals = dict(zip(labels, [9.0, yaw, 8.0, -9.0, lateral, 0.5, 1.5, 3.0], strict=True))
        return Column(f"{name}.mcap", vals)

    cmp = against_paper([col("a", -6.0, 0.5), col("b", 5.0, 0.5), col("c", 14.0, 3.0)], cfg)
    by = {r.indicator: r for r in cmp.rows}
    yaw, lateral = by[labels[1]], by[labels[4]]
    assert yaw.inside == 2 and yaw.runs_inside == ("a", "c") and yaw.median == pytest.approx(6.0)
    assert lateral.inside == 2 and not lateral.judged
    assert cmp.all_judged_inside == 2  # b's yaw is below; c's lateral g is not counted


def test_runs_against_table_vi_per_experiment_by_their_slope() -> None:
    """A run is one of the paper's experiments by its signed slope (9, -7, -6 deg, within 0.5 deg)
    and is judged against that experiment's own column: medians within 25% of its value, the runs
    that peak with its sign, and whether the DSE medians rise from experiment 1 to 3."""
    from analysis.peaks import Column, PaperComparison, against_paper, experiment_rows, paper_md  # noqa: PLC0415
    from workbench.core.config import TABLE_VI  # noqa: PLC0415
    from workbench.core.text import to_json  # noqa: PLC0415

    cfg = Config()
    order = ("slope_deg", "a_rx", "a_ry", "a_rz", "a_x", "a_y", "a_z", "dse_max")
    labels = [label for label, _ in rows(cfg)]

    def col(name: str, k: int, scale: dict[str, float]) -> Column:
        vals = [TABLE_VI[ch][k] * scale.get(ch, 1.0) for ch in order]
        return Column(f"{name}.mcap", dict(zip(labels, vals, strict=True)))

    cols = [
        col("e1", 0, {"a_rx": 0.5}),  # yaw at half the paper's: outside
        col("e2", 1, {"a_ry": -1.1}),  # roll 10% over, with the opposite sign: inside, wrong sign
        col("e3", 2, {"dse_max": 1.3}),  # DSE 30% over: outside
        col("flat", 0, {"slope_deg": 0.0}),  # no experiment's slope: the band only
    ]
    cmp = against_paper(cols, cfg)
    own = cmp.own
    assert cmp.runs == 4 and [e.runs for e in own.experiments] == [1, 1, 1]
    assert (own.within_own, own.judged_own) == (13, 15)
    by = {(e.experiment, r.channel): r for e in own.experiments for r in e.rows}
    assert by[(1, "a_rx")].ratio == pytest.approx(0.5) and not by[(1, "a_rx")].within
    assert by[(2, "a_ry")].within and by[(2, "a_ry")].same_sign == 0 and by[(1, "a_ry")].same_sign == 1
    assert own.dse_medians == pytest.approx([3.11, 4.29, 1.3 * 5.63]) and own.dse_rises
    assert len(experiment_rows(cmp)) == 7 and "13/15 counted values" in paper_md(cmp)
    assert PaperComparison.from_json(json.loads(to_json(cmp))) == cmp  # a result file reads back the same
    one = against_paper([col("e1", 0, {"dse_max": 2.0}), col("e2", 1, {})], cfg)
    assert not one.own.dse_rises  # two experiments cannot show the trend


def test_compare_a_run_with_itself_and_with_its_twin(tmp_path: Path, config: Config) -> None:
    from dataclasses import replace  # noqa: PLC0415

    from analysis.compare import compare  # noqa: PLC0415
    from sims.campaign import simulate  # noqa: PLC0415
    from sims.scenario import preset_scenario  # noqa: PLC0415

    a = tmp_path / "a.mcap"
    # the smooth ramp: on the preset's rough one the speed is seldom steady
    simulate(replace(preset_scenario("field-1", 0, config), roughness=""), a, config, "physics")
    same = compare(a, a, config)
    assert same.speed_are_pct == pytest.approx(0.0, abs=1e-9) and same.heading_max_error_deg == pytest.approx(
        0.0, abs=1e-9
    )
    b = tmp_path / "b.mcap"
    simulate(replace(preset_scenario("field-1", 0, config, seed=1), roughness=""), b, config, "physics")
    twin = compare(a, b, config)
    # another seed: other obstacle, other avoidance; the speeds differ where one run slows to turn
    assert twin.speed_are_pct is not None and 0 < twin.speed_are_pct < 50 and twin.steady_fraction > 0.2
    assert {"speed_mps", "heading_deg", "yaw_rate_rad_s", "roll_deg", "pitch_deg"} <= set(twin.channels)
    assert (twin.speed_sources.sim, twin.speed_sources.field) == ("/odom twist", "/odom twist")


def test_kinematics_fit_of_the_physics_prototype(sim_run: Path, config: Config) -> None:
    from analysis.compare import kinematics_fit  # noqa: PLC0415

    fit = kinematics_fit(sim_run, config)
    assert fit.ci95_m is not None and fit.icr_x_m is not None and fit.icr_x_ci95_m is not None
    lo, hi = fit.ci95_m
    # emergent from the soil's skid: 1.11 m with the belts' old T / m rate limit, 0.98 m with the
    # motors holding each belt's speed (1.01 m without the sprocket's polygon effect; 2026-12-23)
    assert 0.9 * config.vehicle.gauge_m < fit.effective_width_m < 1.4 * config.vehicle.gauge_m
    assert lo < fit.effective_width_m < hi
    assert fit.effective_width_m < fit.paper_width_m / 2
    assert np.isfinite(fit.icr_x_m) and fit.icr_x_ci95_m[0] <= fit.icr_x_m <= fit.icr_x_ci95_m[1]


def test_resample_to_a_fixed_grid() -> None:
    from analysis.frames import resample  # noqa: PLC0415

    f = pl.DataFrame({"log_time": [0, 30_000_000, 100_000_000], "v": [0.0, 3.0, 10.0]})
    r = resample(f, 20.0, "linear")
    assert r["log_time"].to_list() == [0, 50_000_000, 100_000_000]
    assert r["v"].to_list() == pytest.approx([0.0, 5.0, 10.0])


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sims.sweep import sweep  # noqa: PLC0415

    root = tmp_path_factory.mktemp("camp")
    sweep("paper-500", root, Config(), backend="physics", workers=2, limit=60, progress=False)
    return root


def test_dataset_export_splits_by_run_and_normalises_from_train(campaign: Path) -> None:
    from analysis.dataset import FEATURES, TARGETS, Windows, export  # noqa: PLC0415
    from workbench.model.train import torch_windows  # noqa: PLC0415

    out = export(campaign, "t", window=8, rate_hz=20.0)
    manifest = json.loads((out / "info.json").read_text())
    assert manifest["features"] == list(FEATURES) and len(FEATURES) == 12 and manifest["targets"] == list(TARGETS)
    assert set(manifest["sets"]) == {"updown", "cross", "pooled"}
    pooled = manifest["sets"]["pooled"]["runs"]
    assert not (set(pooled["train"]) & set(pooled["val"])) and not (set(pooled["train"]) & set(pooled["test"]))
    assert len(manifest["sources"]) == 60
    train = pl.read_parquet(out / "pooled" / "train.parquet")
    stats = json.loads((out / "pooled" / "stats.json").read_text())
    az = train["accel_z_mps2"]
    assert stats["accel_z_mps2"]["mean"] == pytest.approx(float(az.mean()))
    assert stats["accel_z_mps2"]["q99"] == pytest.approx(float(az.quantile(0.99, "linear")))
    assert stats["accel_z_mps2"]["count"] == train.height and 8.0 < stats["accel_z_mps2"]["mean"] < 11.0  # m/s^2, not g
    w = Windows(out, "pooled", "train")
    assert len(w) == manifest["sets"]["pooled"]["windows"]["train"]
    x, y = w[0]
    assert x.shape == (8, 12) and y.shape == (2,)
    run = train["run_id"].to_numpy()
    assert all(run[e - 7] == run[e] for e in w.ends.tolist())  # no window crosses a run
    xb, _ = torch_windows(w)[3]
    assert tuple(xb.shape) == (8, 12)


def test_the_expert_spec_is_the_default_and_its_actions_are_the_expert_commands(campaign: Path) -> None:
    """The default export is the shipped expert spec's; its actions, read by the spec's generic
    path (/tracks/cmd velocity[0] and [1], held), are what ``run_steps`` computes its own way."""
    from analysis.dataset import export, run_steps  # noqa: PLC0415
    from analysis.dataspec import EXPERT_SPEC  # noqa: PLC0415

    a = export(campaign, "by-default", window=8)
    b = export(campaign, "by-spec", window=8, spec=EXPERT_SPEC)
    info = json.loads((a / "info.json").read_text())
    assert info["spec"]["file"] == "shipped: expert.toml" and info["episodes"] == {
        "total": 60,
        "real": 0,
        "synthetic": 60,
    }
    for files in info["files"]["sets"].values():
        for rel in files.values():
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    train = pl.read_parquet(a / "pooled" / "train.parquet")
    rid = train["run_id"][0]
    own = run_steps(campaign / "runs" / f"{rid}.mcap", 20.0)
    mine = train.filter(pl.col("run_id") == rid)
    assert mine.height == own.height
    for c in ("omega_l", "omega_r", *FEATURES):
        assert np.array_equal(mine[c].to_numpy(), own[c].to_numpy()), c


def test_dataset_loads_from_info_alone(campaign: Path) -> None:
    """Someone with polars or pyarrow and no workbench code reads the set from info.json alone."""
    import pyarrow.parquet as pq  # noqa: PLC0415

    from analysis.dataset import export  # noqa: PLC0415

    out = export(campaign, "plain", window=8, fmt="lerobot")
    info = json.loads((out / "info.json").read_text())
    assert info["synthetic"] is True and info["format"].startswith("tracked-workbench-dataset")
    for name in (*info["features"], *info["targets"]):
        col = info["columns"][name]
        assert col["unit"] and col["description"] and col["dtype"] == "float64", name
    assert all(n.endswith(("_m", "_rad", "_mps2")) for n in info["features"])  # units in the names
    episodes = pl.read_parquet(out / info["files"]["episodes"])
    assert set(episodes.columns) >= {"run_id", "condition", "slope_kind", "slope_deg", "steps", "split", "outcome"}
    assert episodes.height == len(info["sources"]) == 60
    assert (episodes.filter(pl.col("slope_kind") == "downhill")["slope_deg"] < 0).all()
    for cls, files in info["files"]["sets"].items():
        total = 0
        for split in ("train", "val", "test"):
            table = pq.read_table(out / files[split])
            assert table.schema.field("accel_z_mps2").type == "double"
            assert table.num_rows == info["sets"][cls]["steps"][split]
            total += table.num_rows
            ids = set(table.column("run_id").to_pylist())
            assert ids == set(info["sets"][cls]["runs"][split])
            assert set(episodes.filter(pl.col("run_id").is_in(list(ids)))["split"]) <= {split}
        stats = json.loads((out / files["stats"]).read_text())
        assert set(stats["slope_rad"]) >= {"min", "max", "mean", "std", "count", "q01", "q99"}
        assert total > 0
    card = (out / "README.md").read_text()
    assert "Synthetic" in card and "accel_z_mps2" in card and "m/s^2" in card
    # the LeRobot layout, read with pyarrow only
    lr = out / "lerobot"
    meta = json.loads((lr / "meta" / "info.json").read_text())
    assert meta["codebase_version"] == "v3.0" and meta["fps"] == 20
    assert meta["features"]["observation.state"]["names"] == info["features"]
    data = pq.read_table(lr / "data" / "chunk-000" / "file-000.parquet")
    assert (
        data.num_rows
        == meta["total_frames"]
        == info["sets"]["pooled"]["steps"]["train"]
        + info["sets"]["pooled"]["steps"]["val"]
        + info["sets"]["pooled"]["steps"]["test"]
    )
    eps = pq.read_table(lr / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert eps["episode_index"] == list(range(meta["total_episodes"]))
    assert eps["dataset_to_index"][-1] == data.num_rows
    lo, hi = (int(v) for v in meta["splits"]["train"].split(":"))
    assert hi - lo == len(info["sets"]["pooled"]["runs"]["train"])


def test_dataset_opens_in_lerobot(campaign: Path) -> None:
    lerobot = pytest.importorskip("lerobot.datasets.lerobot_dataset", reason="lerobot is not installed")
    from analysis.dataset import export  # noqa: PLC0415

    out = export(campaign, "lr", window=8, fmt="lerobot")
    ds = lerobot.LeRobotDataset("local/lr", root=out / "lerobot")
    assert ds.num_episodes == 60 and len(ds) == ds.meta.total_frames
    item = ds[5]
    assert tuple(item["observation.state"].shape) == (12,) and tuple(item["action"].shape) == (2,)
    assert item["task"]


def test_dataset_bad_requests(campaign: Path, tmp_path: Path) -> None:
    from analysis.dataset import export  # noqa: PLC0415

    with pytest.raises(AnalysisError, match="fewer than the 100000-step window"):
        export(campaign, "long", window=100_000)
    (tmp_path / "empty" / "runs").mkdir(parents=True)
    with pytest.raises(AnalysisError, match="no runs"):
        export(tmp_path / "empty", "x")
    small = tmp_path / "small"
    (small / "runs").mkdir(parents=True)
    for p in sorted((campaign / "runs").glob("*.mcap"))[:4]:
        (small / "runs" / p.name).write_bytes(p.read_bytes())
    with pytest.raises(AnalysisError, match="split would be empty"):
        export(small, "x")
    assert not (small / "datasets" / "x").exists()


def test_topic_frames_reads_every_chunk_once(sim_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from analysis.frames import topic_frames  # noqa: PLC0415
    from workbench.core.logfile import LogReader  # noqa: PLC0415

    run = tmp_path / "r.mcap"
    run.write_bytes(sim_run.read_bytes())
    topics = ["/imu", "/odom", "/sonar/a", "/tracks/cmd", "/expert/decision"]
    calls: list[int] = []
    real = LogReader._decompress_chunk

    def counting(self: LogReader, ci):  # type: ignore[no-untyped-def]
        calls.append(ci.chunk_start_offset)
        return real(self, ci)

    monkeypatch.setattr(LogReader, "_decompress_chunk", counting)
    frames = topic_frames(run, topics)
    assert calls and len(calls) == len(set(calls)), "a chunk was decompressed twice"
    for t in topics:
        assert frames[t].equals(topic_frame(run, t, cache=False)), t
    calls.clear()
    assert topic_frames(run, topics)["/imu"].equals(frames["/imu"]) and not calls  # from the cache
    with pytest.raises(AnalysisError, match="no /gps topic"):
        topic_frames(run, ["/gps"])


def test_the_export_opens_and_hashes_each_run_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Metadata and every topic a data set needs come from one reader per run, and one sha256
    serves the topic cache and episodes.parquet (issue 16, item 2)."""
    from analysis import dataset, frames  # noqa: PLC0415
    from sims.sweep import sweep  # noqa: PLC0415
    from workbench.core.logfile import LogReader  # noqa: PLC0415

    camp = tmp_path / "c"
    sweep("paper-500", camp, Config(), backend="kinematic", workers=2, limit=12, progress=False)
    opened: list[str] = []
    hashed: list[str] = []
    decoded: list[tuple[str, int]] = []

    class Counting(LogReader):
        def __init__(self, path, *a, **k):  # type: ignore[no-untyped-def]
            opened.append(Path(path).name)
            super().__init__(path, *a, **k)

    real_hash, real_chunk = dataset.sha256_of, LogReader._decompress_chunk

    def counting_hash(p):  # type: ignore[no-untyped-def]
        hashed.append(Path(p).name)
        return real_hash(p)

    def counting_chunk(self, ci):  # type: ignore[no-untyped-def]
        decoded.append((Path(self.path).name, ci.chunk_start_offset))
        return real_chunk(self, ci)

    for mod in (dataset, frames):
        monkeypatch.setattr(mod, "LogReader", Counting)
        monkeypatch.setattr(mod, "sha256_of", counting_hash)
    monkeypatch.setattr(LogReader, "_decompress_chunk", counting_chunk)
    out = dataset.export(camp, "d", window=10)
    names = sorted(p.name for p in (camp / "runs").glob("*.mcap"))
    assert sorted(opened) == names and sorted(hashed) == names  # once each
    assert decoded and len(decoded) == len(set(decoded))  # every chunk decoded once
    eps = pl.read_parquet(out / "episodes.parquet")
    assert sorted(eps["sha256"].to_list()) == sorted(real_hash(camp / "runs" / n) for n in names)


def _one_motion(path: Path, hz: int, seed: int) -> None:
    """One motion sampled at ``hz``: a turn, roll and pitch bumps of 40-50 ms, a 6 Hz roll
    vibration, a jolt on z and a start and stop, with 0.003 rad/s of gyro noise."""
    n = int(10 * hz)
    t_ns = (np.arange(n) * (1e9 / hz)).astype(np.int64)
    t = t_ns / 1e9
    bumps = lambda at, a, s: sum(a * sign * np.exp(-0.5 * ((t - tb) / s) ** 2) for tb, sign in at)  # noqa: E731
    wz = 0.8 * (np.tanh((t - 3) / 0.15) - np.tanh((t - 6) / 0.15)) / 2
    wx = bumps(((2.0, 1), (4.1, -1), (7.3, 1)), 0.25, 0.04) + 0.01 * np.sin(2 * np.pi * 6 * t)
    wy = bumps(((1.5, -1), (5.2, 1), (8.0, -1)), 0.3, 0.05)
    rng = np.random.default_rng(seed)
    with LogWriter(path) as w:
        w.write_columns(
            "/imu",
            t_ns,
            {
                "angular_velocity.x": wx + rng.normal(0, 0.003, n),
                "angular_velocity.y": wy + rng.normal(0, 0.003, n),
                "angular_velocity.z": wz + rng.normal(0, 0.003, n),
                "linear_acceleration.x": (np.tanh((t - 1) / 0.3) - np.tanh((t - 8) / 0.3)) / 2,
                "linear_acceleration.z": 9.80665 + 2.0 * np.exp(-0.5 * ((t - 4.1) / 0.04) ** 2),
                "orientation.w": 1.0,
            },
        )


def test_the_derivatives_do_not_depend_on_the_loggers_rate(tmp_path: Path, config: Config) -> None:
    """The same motion logged at 50, 100 and 250 Hz gives the same DSE and Table VI angular
    accelerations (within 10%): the differentiator's window is in seconds (0.04 s: 3, 5 and 11
    samples). With the 5 samples of before at every rate, the DSE spread 0.79-1.04 (31%)."""
    cols = {}
    for hz in (50, 100, 250):
        _one_motion(tmp_path / f"m{hz}.mcap", hz, hz)
        cols[hz] = peaks(tmp_path / f"m{hz}.mcap", config).values
    for label in [lb for lb, _ in rows(config) if "rad/s^2" in lb or lb == "DSE (max)"]:
        mags = [abs(cols[hz][label]) for hz in cols]
        assert max(mags) <= 1.10 * min(mags), (label, mags)
    fixed = [
        peaks(tmp_path / f"m{hz}.mcap", replace(config, analysis=replace(config.analysis, derivative_window_s=4 / hz)))
        for hz in (50, 250)
    ]
    assert fixed[1].values["DSE (max)"] > 1.2 * fixed[0].values["DSE (max)"]  # why it matters
    s = stability_summary(tmp_path / "m250.mcap", config)
    assert s.info.window_samples == 11 and s.info.window_s == pytest.approx(0.04)
    assert [x.window_samples for x in s.sensitivity] == [5, 11, 21]
