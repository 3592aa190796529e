"""Frames, signs, clocks and rates that hold on real logs (issue 29): the first real tracked
vehicle (WetExplorer), a gravity-reporting accelerometer, a gyro against the odometry, DataFlash
clocks, /tf bursts, and the ingest's JSON carrying its whole report."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Bag1
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from analysis.peaks import peaks
from analysis.stability import stability_summary
from ingest.report_text import json_rows, report_lines
from ingest.runner import IngestedRun, ingest
from workbench.core.config import Config, G
from workbench.core.doctor import doctor
from workbench.core.frames import rpy_of_quat
from workbench.core.logfile import LogReader

ROOT = Path(__file__).resolve().parents[2]
FIELD = ROOT.parent / "shared" / "field_logs"
WET = FIELD / "ros1_tracked_wetexplorer_2024-07-26-19-52-18.bag"
COPTER = FIELD / "dataflash_arducopter_joeydouglas_2014-10-18_21-12-23.bin"
needs = pytest.mark.skipif(not WET.is_file(), reason="../shared/field_logs is not in this checkout")


def _one(tmp: Path, src: Path, **kw) -> IngestedRun:  # type: ignore[no-untyped-def]
    rows = ingest([str(src)], tmp / "camp", progress=False, **kw)
    assert rows[0].status == "ingested", rows[0].error
    return rows[0]


@pytest.fixture(scope="module")
def wet(tmp_path_factory: pytest.TempPathFactory) -> IngestedRun:
    return _one(tmp_path_factory.mktemp("wet"), WET)


@needs
def test_the_tracked_robot_is_upright_and_its_accelerometer_reports_gravity(wet: IngestedRun) -> None:
    m = wet.reports[0]["mounting"]
    assert m["accel_convention"] == "gravity (sign inverted)" and m["frames"] == "ENU/FLU (REP-103)"
    assert not m["applied"] and m["gravity_off_z_deg"] < 10 and m["orientation"].startswith("logged")
    assert m["orientation_yaw_r"] > 0.9  # the written orientation agrees with the written gyro
    with LogReader(wet.path) as r:
        imu = r.read_columns("/imu")
        raw = r.read_columns("/imu/data_raw")
    assert float(np.median(imu["linear_acceleration.z"])) == pytest.approx(G, abs=0.3)
    assert float(np.median(raw["linear_acceleration.z"])) == pytest.approx(-G, abs=0.3)  # the source, as logged
    q = np.column_stack([raw[f"orientation.{a}"] for a in "xyzw"])
    logged = np.array([rpy_of_quat(*x)[:2] for x in q[:250]])  # the first second: at rest
    slope = peaks(wet.path, Config()).values["slope angle (deg)"]
    assert abs(abs(slope) - float(np.degrees(np.abs(logged).max(axis=0)).max())) < 3.0
    assert doctor(wet.path).ok and not doctor(wet.path).implausible


@needs
def test_no_stability_event_while_the_tracked_robot_stands(wet: IngestedRun) -> None:
    s = stability_summary(wet.path, Config())
    assert s.info.window_samples == 11 and s.info.window_s == pytest.approx(0.04, abs=1e-3)  # 250 Hz
    assert s.dse_max < s.dse_critical
    assert not [e for e in s.events if e["limit"] == "exceeded"]
    # the Table II limit crossings that remain are impacts of a few samples (at most 20 ms), the
    # ones at rest (the first second) shorter than the window and flagged as such
    assert all(e["duration_s"] <= 0.021 for e in s.events)
    assert all(e["shorter_than_window"] for e in s.events if e["start_s"] < 1.0)
    assert [x.window_samples for x in s.sensitivity] == [5, 11, 21]


@needs
def test_ingest_json_carries_every_line_of_the_text_report(wet: IngestedRun) -> None:
    rep = wet.reports[0]
    text = "\n".join(report_lines(rep))
    js = json_rows([wet])[0]
    for note in js["notes"]:
        assert f"note: {note}" in text
    for w in js["warnings"]:
        assert f"WARNING: {w}" in text
    m = js["mounting"][0]
    for key in ("accel_convention", "accel_how", "frames", "gyro_z", "orientation"):
        assert str(m[key]) in text, key
    for e in m["evidence"]:
        assert f"imu evidence: {e}" in text
    for topic, v in js["topics"].items():
        assert topic in text and str(v["written"]) in text
    for c in js["choices"]:
        assert f"choice: {c['contract']} <- {c['chosen']}" in text


def test_the_cli_json_has_the_mounting_and_warnings(tmp_path: Path) -> None:
    bag = _bag(tmp_path / "g.bag", odom_sign=-1.0)
    res = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "ingest", str(bag), "--campaign", str(tmp_path / "c"), "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    run = json.loads(res.stdout)["runs"][0]
    assert run["mounting"][0]["accel_convention"] == "specific force"
    assert any("anti-correlated with /odom" in w for w in run["warnings"])
    text = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "ingest", str(bag), "--campaign", str(tmp_path / "d")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert all(f"WARNING: {w}" in text for w in run["warnings"])


# ------------------------------------------------------------------ constructed bags


def _bag(path: Path, *, accel_sign: float = 1.0, odom_sign: float = 1.0, n: int = 3000, tf_burst: bool = False) -> Path:
    """A ROS 1 bag of a vehicle that stands 5 s, then turns left and right: /imu (level
    orientation integrated from the gyro, accelerometer times ``accel_sign``), /odom whose yaw
    rate is ``odom_sign`` times the truth, and optionally /tf in bursts of four per receive time."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", "tf2_msgs/msg/TFMessage"))
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Vec, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    rng = np.random.default_rng(5)
    t0 = 1_700_000_000 * 10**9
    dt = 10_000_000
    tt = np.arange(n) * 0.01
    wz = np.where(tt > 5, 0.5 * np.sin(2 * np.pi * 0.1 * (tt - 5)), 0.0)
    yaw = np.cumsum(wz) * 0.01
    z9 = np.zeros(9)
    z36 = np.zeros(36)

    def stamp(t: int):  # type: ignore[no-untyped-def]
        return Time(sec=t // 10**9, nanosec=t % 10**9)

    with Bag1(path) as w:
        ci = w.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=ts)
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        ct = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts) if tf_burst else None
        for i in range(n):
            t = t0 + i * dt
            q = Quat(x=0.0, y=0.0, z=math.sin(yaw[i] / 2), w=math.cos(yaw[i] / 2))
            qo = Quat(x=0.0, y=0.0, z=math.sin(odom_sign * yaw[i] / 2), w=math.cos(odom_sign * yaw[i] / 2))
            acc = accel_sign * (np.array([0.0, 0.0, G]) + rng.normal(0, 0.03, 3))
            gyro = np.array([0.0, 0.0, wz[i]]) + rng.normal(0, 0.003, 3)
            imu = T["sensor_msgs/msg/Imu"](
                header=Header(seq=i, stamp=stamp(t), frame_id="imu"),
                orientation=q,
                orientation_covariance=z9,
                angular_velocity=Vec(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2])),
                angular_velocity_covariance=z9,
                linear_acceleration=Vec(x=float(acc[0]), y=float(acc[1]), z=float(acc[2])),
                linear_acceleration_covariance=z9,
            )
            w.write(ci, t + 1_000_000, bytes(ts.serialize_ros1(imu, "sensor_msgs/msg/Imu")))
            if i % 5 == 0:
                od = T["nav_msgs/msg/Odometry"](
                    header=Header(seq=i, stamp=stamp(t), frame_id="odom"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0), orientation=qo
                        ),
                        covariance=z36,
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=Vec(x=0.3, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=odom_sign * float(wz[i]))
                        ),
                        covariance=z36,
                    ),
                )
                w.write(co, t + 2_000_000, bytes(ts.serialize_ros1(od, "nav_msgs/msg/Odometry")))
            if ct is not None and i % 40 == 0:
                recv = t + 5_000_000
                for k in range(4):  # four distinct odom -> base_link transforms, one receive time
                    st = t - (3 - k) * 36_000_000
                    tr = T["geometry_msgs/msg/TransformStamped"](
                        header=Header(seq=0, stamp=stamp(st), frame_id="odom" if k % 2 else "map"),
                        child_frame_id="base_link" if k % 2 else "odom",
                        transform=T["geometry_msgs/msg/Transform"](
                            translation=Vec(x=0.01 * k, y=0.0, z=0.0), rotation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)
                        ),
                    )
                    msg = T["tf2_msgs/msg/TFMessage"](transforms=[tr])
                    w.write(ct, recv, bytes(ts.serialize_ros1(msg, "tf2_msgs/msg/TFMessage")))
                if i == 400:  # and one true duplicate: the same message twice at one time
                    w.write(ct, recv, bytes(ts.serialize_ros1(msg, "tf2_msgs/msg/TFMessage")))
    return path


def test_a_gravity_reporting_accelerometer_is_negated_not_rotated(tmp_path: Path) -> None:
    row = _one(tmp_path, _bag(tmp_path / "g.bag", accel_sign=-1.0))
    m = row.reports[0]["mounting"]
    assert m["accel_convention"] == "gravity (sign inverted)" and not m["applied"]
    assert m["gyro_z"] == "as logged" and m["orientation"].startswith("logged")
    assert m["gyro_yaw_r"]["/odom twist.angular.z"] > 0.9
    with LogReader(row.path) as r:
        imu = r.read_columns("/imu")
    assert float(np.median(imu["linear_acceleration.z"])) == pytest.approx(G, abs=0.1)
    roll = [rpy_of_quat(*(imu[f"orientation.{a}"][i] for a in "xyzw"))[0] for i in range(0, 3000, 100)]
    assert max(abs(x) for x in roll) < 0.01  # upright, as the logged orientation says
    forced = _one(tmp_path / "f", tmp_path / "g.bag", accel_convention="specific-force")
    fm = forced.reports[0]["mounting"]
    assert fm["accel_how"] == "given (--accel-convention specific-force)"
    # taken as logged, gravity is 180 deg off: the mounting flips it, and the orientation that then
    # contradicts the gyro is replaced, never written as it was
    assert fm["applied"] and fm["orientation"].startswith("replaced")
    assert any("at rest" in w or "contradicts" in w for w in forced.reports[0]["warnings"])


def test_a_ned_frd_sensor_is_converted_not_negated(tmp_path: Path) -> None:
    """-g on z at rest, an orientation whose yaw follows the gyro, and an ENU odometry that turns
    the other way: the signature of a NED/FRD sensor (rotated 180 deg about x), not of a driver
    that reports gravity."""
    row = _one(tmp_path, _bag(tmp_path / "frd.bag", accel_sign=-1.0, odom_sign=-1.0))
    m = row.reports[0]["mounting"]
    assert m["frames"] == "NED/FRD (converted to ENU/FLU)" and m["accel_convention"] == "specific force"
    assert m["gyro_yaw_r"]["/odom twist.angular.z"] > 0.9 and m["orientation_yaw_r"] > 0.9
    assert not [w for w in row.reports[0]["warnings"] if "gyro" in w]


def test_a_gyro_against_the_odometry_is_a_warning(tmp_path: Path) -> None:
    row = _one(tmp_path, _bag(tmp_path / "o.bag", odom_sign=-1.0))
    rep = row.reports[0]
    m = rep["mounting"]
    assert m["gyro_yaw_r"]["/odom twist.angular.z"] < -0.9
    assert any("anti-correlated with /odom" in w for w in rep["warnings"])
    # the logged orientation agrees with the gyro, so one source (odometry) against two: kept
    assert m["gyro_z"] == "as logged"
    rep2 = doctor(row.path)
    assert rep2.ok and any("anti-correlated" in w for w in rep2.implausible) and "OK" not in rep2.verdict
    assert any("anti-correlated" in w for w in stability_summary(row.path, Config()).warnings)


def test_a_tf_burst_loses_nothing_and_a_true_duplicate_is_quarantined(tmp_path: Path) -> None:
    row = _one(tmp_path, _bag(tmp_path / "tf.bag", tf_burst=True, n=800))
    tf = row.reports[0]["topics"]["/tf"]
    assert tf["read"] == 4 * 20 + 1
    assert tf["written"] == 80 and tf["quarantined"] == 1 and tf["reasons"] == {"duplicate timestamp": 1}
    with LogReader(row.path) as r:
        assert r.topics()["/tf"].count == 80


@pytest.mark.skipif(not COPTER.is_file(), reason="../shared/field_logs is not in this checkout")
def test_dataflash_topics_share_the_imus_boot_clock(tmp_path: Path) -> None:
    row = _one(tmp_path, COPTER)
    topics = row.reports[0]["topics"]
    imu = topics["/imu"]
    for name, v in topics.items():
        if v["first_ns"] is not None:
            assert imu["first_ns"] - 1e9 <= v["first_ns"] and v["last_ns"] <= imu["last_ns"] + 1e9, name
    assert "GPS: times from T" in " ".join(row.reports[0]["notes"])
    rep = doctor(row.path)
    assert rep.ok and not rep.implausible
    assert (rep.end_ns - rep.start_ns) / 1e9 == pytest.approx(20.5, abs=0.1)


@needs
def test_the_viewer_draws_the_gnss_track_with_short_legends(wet: IngestedRun, tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader  # noqa: PLC0415

    from workbench.viz.recording import build_run, save  # noqa: PLC0415

    rec, bp, notes, runs = build_run(wet.path, Config())
    assert any("GNSS track" in n for n in notes)
    views = [v.name for v in bp.root_container.contents[1].contents]
    assert "DSE (critical 7.26)" in views and not [v for v in views if "track speeds" in v or "expert" in v]
    out = save(rec, bp, tmp_path / "w.rrd")
    ents: dict[str, list] = {}
    for chunk in RrdReader(out).store().stream().to_chunks():
        ents.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    lab = runs[0].run_id.replace(".", "_")
    traj = f"/world/{lab}/trajectory"
    assert traj in ents and f"/world/{lab}/vehicle" in ents
    roll = [
        v[0]
        for b in ents[f"/plots/attitude/roll/{lab}"]
        if "Scalars:scalars" in b.schema.names
        for v in b.column("Scalars:scalars").to_pylist()
    ]
    assert max(abs(x) for x in roll) < 10  # upright: no flip between +-180
    names = [
        n
        for b in ents[f"/plots/attitude/roll/{lab}"]
        if "SeriesLines:names" in b.schema.names
        for n in b.column("SeriesLines:names").to_pylist()
    ]
    assert names and all(runs[0].run_id not in str(n) for n in names)  # a one-run view: short legends


@needs
def test_gnss_speed_and_heading_are_the_tracked_robots_second_opinion(wet: IngestedRun) -> None:
    from analysis.compare import field_motion  # noqa: PLC0415

    fm = field_motion(wet.path, Config())
    assert fm.speed_source == "/gps/fix_velocity (GNSS velocity)"
    assert fm.speed_max_m_s is not None and 0.2 < fm.speed_max_m_s < 0.5
    assert fm.heading_source == "/gps/navheading" and fm.heading_samples == 110
    assert fm.heading_rms_deg is not None and fm.heading_rms_deg < 5.0  # the two headings agree once offset


TB3 = FIELD / "ros2_turtlebot3_burger_cmdvel"


@pytest.mark.skipif(not TB3.is_dir(), reason="../shared/field_logs is not in this checkout")
def test_a_vehicle_description_that_does_not_fit_the_log_is_named(tmp_path: Path) -> None:
    """The TurtleBot3 bag read with the paper's tracked vehicle (the default): its wheel speeds and
    its commands do not fit, and the speed ARE that cannot be computed says why."""
    from analysis.compare import compare, read_run, vehicle_fit  # noqa: PLC0415
    from workbench.core.config import vehicle_config  # noqa: PLC0415
    from workbench.twin import write_twin  # noqa: PLC0415

    row = _one(tmp_path, TB3)
    paper = vehicle_fit(read_run(row.path, Config()), Config())
    assert any("does not fit this log" in w and "--vehicle" in w for w in paper)
    assert any("below paper-tracked's motion threshold" in w for w in paper)
    tb3_cfg = vehicle_config("turtlebot3-burger")
    tb3 = vehicle_fit(read_run(row.path, tb3_cfg), tb3_cfg)
    # with its own vehicle only the log's own convention is left: JointState velocity is not rad/s
    assert len(tb3) == 1 and "velocity field is not the wheels' rad/s" in tb3[0]
    twin = tmp_path / "twin.mcap"
    write_twin(row.path, Config(), twin, "kinematic")
    res = compare(twin, row.path, Config())
    assert res.speed_are_pct is not None and math.isnan(res.speed_are_pct)
    assert any("no steady-state speed ARE" in w for w in res.warnings)


@needs
def test_the_tracked_robots_vibration_and_its_link_rate_only_with_a_pitch(wet: IngestedRun) -> None:
    """The real tracked log's vertical vibration (docs/results/table-vi-sim.md compares it with the
    simulator's): about 0.6 m/s^2 rms at 250 Hz, its speed from the GNSS velocity; a field log does
    not say its link pitch, so the link-passing rate needs one given."""
    from analysis.vibration import spectrum  # noqa: PLC0415

    s = spectrum(wet.path, Config())
    assert s.rate_hz == pytest.approx(250.0, rel=0.01) and 0.3 < s.rms_mps2 < 1.0
    assert s.speed_source is not None and "GNSS" in s.speed_source and s.speed_median_mps is not None
    assert s.link_hz is None and any("--link-pitch" in w for w in s.warnings)
    assert len(s.peaks_hz) == 5 and all(0.5 < f < 125.0 for f in s.peaks_hz)
    given = spectrum(wet.path, Config(), pitch_m=0.05)
    assert given.link_hz == pytest.approx(s.speed_median_mps / 0.05)
