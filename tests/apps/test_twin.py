"""The twin against logs: replay reproduces, the fit recovers, the comparison is honest."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from workbench.core.config import Config, config_from_dict, vehicle_config
from workbench.core.errors import ConfigError
from workbench.core.logfile import LogReader, LogWriter

ROOT = Path(__file__).resolve().parents[2]
FIELD = ROOT.parent / "shared" / "field_logs"
TURTLEBOT = FIELD / "ros2_turtlebot3_burger_cmdvel"


def _odom(path: Path) -> dict[str, np.ndarray]:
    with LogReader(path) as r:
        return r.read_columns("/odom")


def _sim(tmp_path: Path, cfg: Config, backend: str, index: int = 7, name: str = "run.mcap") -> Path:
    from sims.campaign import simulate  # noqa: PLC0415
    from sims.scenario import preset_scenario  # noqa: PLC0415

    out = tmp_path / name
    simulate(preset_scenario("paper-500", index, cfg), out, cfg, backend)
    return out


@pytest.mark.parametrize("backend", ["kinematic", "physics"])
def test_replay_of_a_simulated_run_reproduces_it(tmp_path: Path, backend: str) -> None:
    from sims.replay import write_twin  # noqa: PLC0415

    cfg = Config()
    run = _sim(tmp_path, cfg, backend)
    res = write_twin(run, cfg, tmp_path / "twin.mcap", backend)
    assert res.commands.startswith("/tracks/cmd") and res.twin == str(tmp_path / "twin.mcap")
    a, b = _odom(run), _odom(tmp_path / "twin.mcap")
    n = min(a["log_time"].size, b["log_time"].size)
    assert n > 0.95 * a["log_time"].size
    assert np.array_equal(a["log_time"][:n], b["log_time"][:n])  # the twin runs on the log's clock
    for key in ("pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.z", "twist.twist.linear.x"):
        # kinematic: the same operations in the same order, so exactly; physics: pybullet is
        # deterministic for the same commands, measured exact here too (bound: 1 um)
        assert np.abs(a[key][:n] - b[key][:n]).max() <= (0.0 if backend == "kinematic" else 1e-6), key
    with LogReader(tmp_path / "twin.mcap") as r:
        meta = r.metadata()["run"]
    assert meta["replay_of"] == res.replay_of and meta["vehicle"] == "paper-tracked"


def test_the_fit_recovers_known_drive_parameters(tmp_path: Path) -> None:
    """Data from a twin with a lag, a gain and another width (and gyro noise), fitted from the
    nominal vehicle: the parameters come back, each inside its interval."""
    from workbench.twin import fit  # noqa: PLC0415

    truth = {"lag_s": 0.25, "gain": 0.85, "effective_track_width_m": 2.2}
    made = config_from_dict(
        {
            "drive": {"lag_s": truth["lag_s"], "gain": truth["gain"]},
            "vehicle": {"effective_track_width_m": truth["effective_track_width_m"]},
            "sensors": {"imu": {"gyro_noise_density": 1e-3}},
        }
    )
    runs = [_sim(tmp_path, made, "kinematic", i, f"r{i}.mcap") for i in (3, 11)]
    res = fit(runs, Config(), "kinematic")
    for name, value in truth.items():
        got = res.params[name]
        assert got.value == pytest.approx(value, rel=0.05), (name, got)
        assert got.ci95 is not None and got.ci95[0] <= value <= got.ci95[1], (name, got)
    fitted, nominal = res.held_out["fitted"], res.held_out["nominal"]
    assert fitted.heading_error_deg.median is not None and nominal.heading_error_deg.median is not None
    assert fitted.heading_error_deg.median < nominal.heading_error_deg.median
    assert fitted.speed_are_pct is not None and nominal.speed_are_pct is not None
    assert fitted.speed_are_pct < nominal.speed_are_pct


def _field_log(path: Path, commanded: float, true_speed: float, seconds: float = 20.0) -> Path:
    """A straight run whose commands ask for ``commanded`` m/s while /odom says ``true_speed``."""
    r = Config().drive_wheel_radius_m
    t = 1_800_000_000 * 10**9 + np.arange(int(seconds * 50), dtype=np.int64) * 20_000_000
    tc = t[::2]
    with LogWriter(path) as w:
        w.write_columns(
            "/tracks/cmd", tc, {"name": ["left", "right"], "velocity": np.full((tc.size, 2), commanded / r)}
        )
        w.write_columns(
            "/odom",
            t,
            {
                "header.frame_id": "odom",
                "child_frame_id": "base_link",
                "pose.pose.position.x": true_speed * (t - t[0]) / 1e9,
                "pose.pose.orientation.w": 1.0,
                "twist.twist.linear.x": np.full(t.size, true_speed),
            },
        )
        w.write_columns(
            "/imu",
            t,
            {"orientation.w": 1.0, "linear_acceleration.z": 9.81},
        )
        w.add_metadata("run", {"run_id": path.stem, "source": "field"})
    return path


def test_speed_never_comes_from_commands(tmp_path: Path) -> None:
    """Commanded 1.2 m/s, true 1.0 m/s: the twin follows the commands, so the comparison must
    show the 20% it really is, from /odom, not 0% from the commands."""
    from analysis.compare import compare  # noqa: PLC0415
    from sims.replay import write_twin  # noqa: PLC0415

    log = _field_log(tmp_path / "rig.mcap", 1.2, 1.0)
    cfg = Config()
    write_twin(log, cfg, tmp_path / "twin.mcap")
    res = compare(tmp_path / "twin.mcap", log, cfg, window_s=5.0)
    assert (res.speed_sources.sim, res.speed_sources.field) == ("/odom twist", "/odom twist")
    assert res.speed_are_pct == pytest.approx(20.0, abs=0.5)
    assert res.windows is not None and res.windows.speed_are_pct == pytest.approx(20.0, abs=1.0)
    assert res.linked and not res.warnings and res.real_reference
    assert res.paper_speed_are_pct == 6.5  # a real log (not marked synthetic): the paper's numbers beside


def test_compare_warns_or_refuses_on_unrelated_runs(tmp_path: Path) -> None:
    a = _field_log(tmp_path / "a.mcap", 1.0, 1.0)
    b = _field_log(tmp_path / "b.mcap", 1.0, 0.9)
    cmd = [sys.executable, "-m", "workbench.cli", "analyze", "compare", str(a), str(b)]
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert p.returncode == 0 and "not linked" in p.stderr
    p = subprocess.run([*cmd, "--strict"], capture_output=True, text=True, check=False)
    assert p.returncode == 2 and "not linked" in p.stderr and p.stderr.count("\n") == 1


def test_sample_rig_comparison_is_labelled_a_self_consistency_check(tmp_path: Path) -> None:
    from analysis.compare import compare  # noqa: PLC0415
    from ingest.runner import ingest  # noqa: PLC0415
    from sims.campaign import simulate  # noqa: PLC0415
    from sims.scenario import preset_scenario  # noqa: PLC0415

    cfg = Config()
    rows = ingest([str(ROOT / "sample_logs" / "field-1")], tmp_path, progress=False)
    sim = tmp_path / "f1.mcap"
    simulate(preset_scenario("field-1", 0, cfg), sim, cfg, "physics")
    res = compare(sim, rows[0].path, cfg)
    assert res.label.startswith("self-consistency") and not res.real_reference
    assert res.paper_speed_are_pct is None and res.linked


def test_kinematics_fit_says_when_it_is_unsure(tmp_path: Path) -> None:
    """Wheel speeds logged in m/s but read as rad/s: the width comes out tiny, and it says why."""
    from analysis.compare import kinematics_fit  # noqa: PLC0415

    cfg = Config()
    run = _sim(tmp_path, cfg, "physics", 9)  # its effective width is about the gauge
    with LogReader(run) as r:
        cols = {t: r.read_columns(t) for t in ("/imu", "/tracks/state")}
    bad = tmp_path / "ms.mcap"
    with LogWriter(bad) as w:
        imu = cols["/imu"]
        w.write_columns("/imu", imu["log_time"], {k: v for k, v in imu.items() if k != "log_time"})
        st = cols["/tracks/state"]
        vel = np.stack(st["velocity"]) * cfg.drive_wheel_radius_m  # m/s
        w.write_columns("/tracks/state", st["log_time"], {"name": ["left", "right"], "velocity": vel})
    fit = kinematics_fit(bad, cfg)
    assert fit.effective_width_m < 0.5 * cfg.vehicle.gauge_m
    assert any("m/s read as rad/s" in w for w in fit.warnings)
    assert fit.icr_x_m is None and fit.icr_note
    p = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "analyze", "kinematics", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert p.returncode == 0 and "nan" not in p.stdout.lower() and "not estimated" in p.stdout


def test_vehicles_as_data(tmp_path: Path) -> None:
    from sims.replay import replay  # noqa: PLC0415
    from workbench.core.config import vehicles  # noqa: PLC0415

    assert {"paper-tracked", "turtlebot3-burger"} <= set(vehicles())
    assert vehicle_config("paper-tracked") == Config()
    tb = vehicle_config("turtlebot3-burger")
    assert tb.drive.kind == "differential" and tb.drive_wheel_radius_m == 0.033 and tb.command_separation_m == 0.16
    with pytest.raises(ConfigError, match="no such vehicle"):
        vehicle_config("tank-9000")
    log = _field_log(tmp_path / "rig.mcap", 0.1, 0.1)
    with pytest.raises(Exception, match="physics backend models tracked vehicles"):
        replay(log, tb, "physics")


def test_twin_fit_cli_writes_a_vehicle_replay_reads(tmp_path: Path) -> None:
    made = config_from_dict({"drive": {"lag_s": 0.3}})
    run = _sim(tmp_path, made, "kinematic", 5)
    out = tmp_path / "fitted.toml"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "twin",
            "fit",
            str(run),
            "--params",
            "lag_s",
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert set(res["params"]["lag_s"]) >= {"value", "ci95"} and res["params"]["lag_s"]["value"] == pytest.approx(
        0.3, rel=0.05
    )
    for which in ("nominal", "fitted"):
        m = res["held_out"][which]
        assert set(m["heading_error_deg"]) == {"median", "p90"} and "speed_are_pct" in m
    cfg = vehicle_config(out)
    assert (
        cfg.drive.lag_s == pytest.approx(res["params"]["lag_s"]["value"])
        and cfg.drive.vehicle == "paper-tracked-fitted"
    )
    twin = tmp_path / "twin.mcap"
    p = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "twin", "replay", str(run), "--vehicle", str(out), "--out", str(twin)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    p = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "analyze", "compare", str(twin), str(run), "--window", "5", "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    both = json.loads(p.stdout)
    assert both["nominal"] is not None and both["nominal"]["windows"]["windows"] == both["twin"]["windows"]["windows"]
    assert (
        both["twin"]["windows"]["heading_error_deg"]["median"]
        <= both["nominal"]["windows"]["heading_error_deg"]["median"]
    )


def test_physics_fit_recovers_the_rig_soil(tmp_path: Path) -> None:
    """make_sample_logs.py drove the rig on a firmer soil (K = 15 mm where Table IV has 25 mm).
    With the other soil values known (the rig's drive is the simulator's default), the fit from Table IV's K finds it
    within 25%: the physics twin's cost surface is rugged below that scale (see docs/results/twin-turtlebot3.md)."""
    from ingest.runner import ingest  # noqa: PLC0415
    from workbench.twin import fit  # noqa: PLC0415

    sys.path.insert(0, str(ROOT / "sample_logs"))
    try:
        from make_sample_logs import PERTURBED  # noqa: PLC0415
    finally:
        sys.path.remove(str(ROOT / "sample_logs"))
    soil = PERTURBED["soil"]
    rows = ingest([str(ROOT / "sample_logs" / "field-1")], tmp_path, progress=False)
    known = config_from_dict({"soil": {k: v for k, v in soil.items() if k != "shear_modulus_m"}})
    res = fit([rows[0].path], known, "physics", ["shear_modulus_m"])
    got = res.params["shear_modulus_m"].value
    assert got == pytest.approx(soil["shear_modulus_m"], rel=0.25)
    assert abs(got - soil["shear_modulus_m"]) < abs(Config().soil.shear_modulus_m - soil["shear_modulus_m"]) / 2
    assert res.fit.cost_fitted < 0.6 * res.fit.cost_nominal


@pytest.mark.skipif(not TURTLEBOT.is_dir(), reason="../shared/field_logs is not here")
def test_turtlebot_twin_reaches_the_papers_numbers_on_held_out_data(tmp_path: Path) -> None:
    from ingest.runner import ingest  # noqa: PLC0415
    from workbench.twin import fit  # noqa: PLC0415

    rows = ingest([str(TURTLEBOT)], tmp_path, progress=False)
    res = fit([rows[0].path], vehicle_config("turtlebot3-burger"), "kinematic", train_fraction=0.6, window_s=5.0)
    p = res.params
    assert 0.05 < p["lag_s"].value < 0.3 and 0.8 < p["gain"].value < 1.0  # the log's 0.15 s and 0.9
    h, nominal = res.held_out["fitted"], res.held_out["nominal"]
    assert h.heading_error_deg.median is not None and h.heading_error_deg.median <= 2.0
    assert h.speed_are_pct is not None and nominal.speed_are_pct is not None
    assert h.speed_are_pct <= 6.5 and h.speed_are_pct < nominal.speed_are_pct


def test_a_fit_that_does_not_beat_the_nominal_twin_is_not_taken() -> None:
    from analysis.compare import Spread  # noqa: PLC0415
    from workbench.twin import HeldOut, fitted_is_better  # noqa: PLC0415

    nominal = HeldOut(Spread(17.5, 29.0), None, None, 0.10, 10)
    worse = HeldOut(Spread(27.9, 88.0), None, None, 0.12, 10)
    better = HeldOut(Spread(9.0, 20.0), None, None, 0.05, 10)
    ok, why = fitted_is_better(nominal, worse)
    assert not ok and "27.9 fitted against 17.5 nominal" in why
    assert fitted_is_better(nominal, better)[0]
    empty = HeldOut(Spread(None, None), None, None, None, 0)
    assert fitted_is_better(empty, empty) == (False, "no held-out window to score either twin on")


def test_without_a_measured_speed_gain_and_width_are_not_both_fitted() -> None:
    from types import SimpleNamespace  # noqa: PLC0415

    from workbench.twin import identifiable  # noqa: PLC0415

    warnings: list[str] = []
    no_speed = [SimpleNamespace(speed_source=None)]
    got = identifiable(["lag_s", "gain", "effective_track_width_m"], no_speed, warnings)  # type: ignore[arg-type]
    assert got == ["lag_s", "gain"] and "cannot separate gain" in warnings[0]
    warnings.clear()
    with_speed = [SimpleNamespace(speed_source="/odom twist")]
    got = identifiable(["gain", "effective_track_width_m"], with_speed, warnings)  # type: ignore[arg-type]
    assert got == ["gain", "effective_track_width_m"] and not warnings


def _command_log(path: Path, gain_first: float, gain_rest: float, seconds: float = 60.0) -> Path:
    """/cmd_vel turn-rate steps with an IMU whose yaw rate follows them at ``gain_first`` times the
    command for the first 60% of the log and ``gain_rest`` after (0.1 s lag); no odometry."""
    t0 = 1_800_000_000 * 10**9
    tc = t0 + np.arange(int(seconds * 10), dtype=np.int64) * 100_000_000
    wz = np.repeat(np.resize([0.0, 0.3, 0.0, -0.3, 0.15, -0.15], tc.size // 20 + 1), 20)[: tc.size]
    ti = t0 + np.arange(int(seconds * 50), dtype=np.int64) * 20_000_000
    cmd_at = wz[np.clip(np.searchsorted(tc, ti - 100_000_000, side="right") - 1, 0, tc.size - 1)]
    gain = np.where(ti < t0 + int(0.6 * seconds * 1e9), gain_first, gain_rest)
    rng = np.random.default_rng(2)
    with LogWriter(path) as w:
        w.add_metadata("run", {"run_id": path.stem, "source": "field"})
        w.write_columns(
            "/cmd_vel",
            tc,
            {"header.frame_id": "base_link", "twist.linear.x": np.full(tc.size, 0.5), "twist.angular.z": wz},
        )
        w.write_columns(
            "/imu",
            ti,
            {  # no orientation: the heading is the integrated gyro
                "angular_velocity.z": gain * cmd_at + rng.normal(0, 0.005, ti.size),
                "linear_acceleration.z": 9.80665,
            },
        )
    return path


def test_without_odometry_only_what_yaw_rate_identifies_is_fitted(tmp_path: Path) -> None:
    from workbench.twin import fit  # noqa: PLC0415

    log = _command_log(tmp_path / "c.mcap", 0.8, 0.8)
    res = fit([log], Config(), "kinematic")
    assert set(res.params) == {"lag_s", "gain"}  # the width is not fitted: yaw rate sees gain / width
    assert any("cannot separate gain" in w for w in res.warnings)
    assert res.params["gain"].value == pytest.approx(0.8, rel=0.05)
    assert res.fitted_better


def test_a_fit_that_cannot_help_keeps_the_nominal_twin_and_says_why(tmp_path: Path) -> None:
    """The vehicle turns at half its command while it is fitted and as commanded afterwards: the
    fitted twin is worse on the held-out windows, so the nominal values are written."""
    log = _command_log(tmp_path / "c.mcap", 0.5, 1.0)
    out = tmp_path / "fitted.toml"
    res = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "twin", "fit", str(log), "--params", "gain", "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "fitted twin NOT better" in res.stdout and "not better than the nominal one" in res.stderr
    text = out.read_text()
    assert "values written: nominal" in text and "gain = 1.0" in text.replace("gain = 1\n", "gain = 1.0\n")
    forced = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "twin",
            "fit",
            str(log),
            "--params",
            "gain",
            "--out",
            str(out),
            "--force",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "(fitted)" in forced.stdout and "values written: fitted" in out.read_text()
