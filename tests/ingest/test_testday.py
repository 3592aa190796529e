"""A test day without a manifest: recordings joined, runs found, clocks aligned (ingest/testday.py,
workbench/core/clocksync.py), and `workbench ingest FOLDER --dry-run / --runs`."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ingest.testday import load_runs, plan, plan_text, run_specs, runs_toml
from workbench.core.clocksync import Signal, align
from workbench.core.config import Config
from workbench.core.logfile import LogReader

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

from testday import make_day, score  # noqa: E402


def _signal(t0_s: float, n: int, rate: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = (t0_s + np.arange(n) / rate) * 1e9
    v = np.convolve(rng.normal(size=n + 200), np.ones(100) / 100, "same")[100:-100] * 4
    return t.astype(np.int64), v


@pytest.mark.parametrize(("offset_s", "ppm"), [(0.05, 0.0), (-3.2, 60.0), (590.0, -100.0)])
def test_an_offset_and_a_drift_are_found(offset_s: float, ppm: float) -> None:
    t, v = _signal(1_700_000_000, 30_000, 100.0)  # 300 s at 100 Hz
    ref = Signal(t, v, "ref", float(v.std()))
    # another clock, sampled at 50 Hz: t_ref = t_other + offset + drift (t_other - its start)
    sel = slice(1000, 29000, 2)
    t_true = t[sel]
    origin = t_true[0] - offset_s * 1e9
    t_other = (origin + (t_true - origin - offset_s * 1e9) / (1 + ppm * 1e-6)).astype(np.int64)
    other = Signal(t_other, v[sel] + np.random.default_rng(1).normal(0, 0.01, t_true.size), "other", 1.0)
    res = align(ref, other)
    assert res.ok, res.reason
    assert abs(res.offset_ns / 1e9 - offset_s) < 0.002
    assert abs(res.drift_ppm - ppm) < 10
    assert np.abs(res.apply(t_other) - t_true).max() < 5e6  # within 5 ms everywhere


def test_refusals_say_why() -> None:
    t, v = _signal(1_700_000_000, 20_000, 100.0)
    moving = Signal(t, v, "gyro", float(v.std()))
    still = np.random.default_rng(2).normal(0, 0.001, t.size)
    res = align(moving, Signal(t, still, "parked", float(still.std())))
    assert not res.ok and "no motion" in res.reason and "parked" in res.reason
    _, w = _signal(1_700_000_000, 20_000, 100.0, seed=9)  # another vehicle's motion
    res = align(moving, Signal(t, w, "another", float(w.std())))
    assert not res.ok and "no shared motion" in res.reason
    wave = np.sin(2 * np.pi * np.arange(t.size) / 100 / 4.0)  # a 4 s period: every 4 s fits
    res = align(Signal(t, wave, "a", 1.0), Signal(t + 1_500_000_000, wave, "b", 1.0))
    assert not res.ok and ("periodic" in res.reason or "no clear offset" in res.reason)


@pytest.fixture(scope="module")
def day(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    d = tmp_path_factory.mktemp("day") / "day"
    truths = make_day(d, 1, Config(), runs=3)  # two robots, the TurtleBot3 where the real logs are
    return d, truths


def test_a_test_day_is_planned_right(day: tuple[Path, list]) -> None:
    folder, truths = day
    res = score(folder, truths)
    assert not res["wrong"], res["wrong"]  # robot-a and robot-b (one kind, one clock, alike drives) apart too
    assert res["offsets"] and all(o["error_ms"] <= o["tolerance_ms"] for o in res["offsets"]), res["offsets"]
    assert res["at_rest_refused"] and "no motion" in res["at_rest_reason"]
    # runs.toml says the same as the plan, and reads back to the same runs
    p = plan(folder)
    (folder / "runs.toml").write_text(runs_toml(p))
    back = load_runs(folder / "runs.toml")
    want = run_specs(p)
    assert [r.run_id for r in back] == [r.run_id for r in want]
    for a, b in zip(back, want, strict=True):
        assert [f.files for f in a.files] == [f.files for f in b.files]
        assert [round(f.clock_offset_s, 9) for f in a.files] == [round(f.clock_offset_s, 9) for f in b.files]


def test_ingest_a_day_from_the_command_line(day: tuple[Path, list], tmp_path: Path) -> None:
    src, _ = day
    folder = tmp_path / "day"
    shutil.copytree(src, folder)
    (folder / "runs.toml").unlink(missing_ok=True)

    def wb(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "workbench", *args], capture_output=True, text=True, check=False)

    dry = wb("ingest", str(folder), "--dry-run", "--json")
    assert dry.returncode == 0, dry.stderr
    planned = json.loads(dry.stdout)["plans"][0]
    assert (folder / "runs.toml").is_file()
    robot = next(r for r in planned["runs"] if r["run_id"] == "field-robot-a")
    assert len(robot["files"]) == 2 and "follows" in robot["files"][1]["reason"]
    run = wb("ingest", str(folder), "--runs", str(folder / "runs.toml"), "--campaign", str(tmp_path / "c"), "--json")
    rows = {r["run_id"]: r for r in json.loads(run.stdout)["runs"]}
    assert rows["field-robot-a"]["status"] == "ingested", rows["field-robot-a"]
    with LogReader(tmp_path / "c" / "runs" / "field-robot-a.mcap") as r:
        topics = r.topics()
        assert "/robot-a-logger/imu" in topics and "/imu" in topics
        a, b = r.read_columns("/imu"), r.read_columns("/robot-a-logger/imu")
    # the logger's IMU on the robot's clock: the same yaw rate at the same times
    za = np.interp(b["log_time"], a["log_time"], a["angular_velocity.z"])
    assert np.corrcoef(za, b["angular_velocity.z"])[0, 1] > 0.99
    # the logger recorded every second IMU sample: its first one is the robot's first, to 5 ms
    assert abs(int(b["log_time"][0]) - int(a["log_time"][0])) < 5_000_000
    bad = wb("ingest", str(folder), "--dry-run", "--runs", str(folder / "runs.toml"))
    assert bad.returncode != 0 and "one of them" in bad.stderr and "Traceback" not in bad.stderr


def test_a_manifest_folder_inside_a_day_keeps_its_manifest(tmp_path: Path) -> None:
    shutil.copytree(ROOT / "sample_logs" / "field-1", tmp_path / "day" / "rig")
    p = plan(tmp_path / "day")
    assert p.manual == [tmp_path / "day" / "rig"] and not p.runs


def _ros1_piece(path: Path, t0_s: float, n: int, topic: str = "/imu", frame: str = "imu") -> None:
    """A ROS 1 bag of n /imu messages at 100 Hz from t0_s, as `rosbag record --split` writes pieces;
    the yaw rate is one drive's (the same at the same times in every bag)."""
    rate = np.convolve(np.random.default_rng(0).normal(size=200_000), np.ones(50) / 50, mode="same")
    from rosbags.rosbag1 import Writer  # noqa: PLC0415
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    imu_t, hdr_t, time_t = T["sensor_msgs/msg/Imu"], T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    vec, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    z9 = np.zeros(9)
    with Writer(path) as w:
        conn = w.add_connection(topic, imu_t.__msgtype__, typestore=ts)
        for i in range(n):
            t = int((t0_s + i / 100) * 1e9)
            msg = imu_t(
                header=hdr_t(seq=i, stamp=time_t(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame),
                orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=z9,
                angular_velocity=vec(x=0.0, y=0.0, z=float(rate[round(t0_s * 100 + i) % rate.size])),
                angular_velocity_covariance=z9,
                linear_acceleration=vec(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=z9,
            )
            w.write(conn, t, bytes(ts.serialize_ros1(msg, imu_t.__msgtype__)))


def test_ros1_split_bags_become_one_recording_and_a_gap_keeps_them_apart(tmp_path: Path) -> None:
    day = tmp_path / "day"
    day.mkdir()
    _ros1_piece(day / "drive_2024-07-26-19-52-18_0.bag", 1_721_000_000.0, 1000)  # 10 s
    _ros1_piece(day / "drive_2024-07-26-19-52-18_1.bag", 1_721_000_010.0, 1000)  # right after
    _ros1_piece(day / "drive_2024-07-26-19-52-18_2.bag", 1_721_000_500.0, 1000)  # 8 minutes later
    p = plan(day)
    groups = sorted(sorted(x.name for x in f.recording.files) for r in p.runs for f in r.files)
    assert groups == [
        ["drive_2024-07-26-19-52-18_0.bag", "drive_2024-07-26-19-52-18_1.bag"],
        ["drive_2024-07-26-19-52-18_2.bag"],
    ], groups
    joined = next(f for r in p.runs for f in r.files if len(f.recording.files) == 2)
    assert "2 pieces of one split recording" in joined.reason
    assert joined.recording.source is not None and joined.recording.source.streams["/imu"].n == 2000


def test_two_logs_of_the_same_topics_are_two_vehicles() -> None:
    """However well their motions correlate, two recordings of the same set of topics are two
    vehicles' own logs (or two runs'), never a recorder beside another; a logger of a subset may be."""
    from ingest.testday import Recording, _another_vehicle  # noqa: PLC0415

    robot = frozenset({"/imu", "/odom", "/tracks/state"})
    a, b = (Recording([Path(f"{n}.mcap")], "mcap", "", n, topics=robot) for n in ("robot-a", "robot-b"))
    logger = Recording([Path("logger.csv")], "csv", "", "logger", topics=frozenset({"/imu"}))
    assert "another vehicle's log" in (_another_vehicle(a, b) or "")
    assert _another_vehicle(a, logger) is None


def test_logs_that_name_different_vehicles_are_never_joined(tmp_path: Path) -> None:
    """Two robots' bags under their own namespaces (frame ids robot1/..., robot2/...) with the
    same motion stay two runs, the reason naming both; a second bag of robot1 overlapping the
    first joins it, the reason saying both name robot1."""
    from ingest.base import ROS_NAMESPACE, ros_namespace  # noqa: PLC0415

    day = tmp_path / "day"
    day.mkdir()
    _ros1_piece(day / "robot1.bag", 1_721_000_000.0, 3000, "/robot1/imu", "robot1/imu_link")
    _ros1_piece(day / "robot2.bag", 1_721_000_002.5, 3000, "/robot2/imu", "robot2/imu_link")
    p = plan(day)
    assert len(p.runs) == 2, plan_text(p)
    second = p.runs[1].files[0]
    assert "another vehicle (its ROS namespace is robot" in second.reason, second.reason
    assert {r.files[0].recording.source_vehicle[ROS_NAMESPACE] for r in p.runs} == {"robot1", "robot2"}
    (day / "robot2.bag").unlink()
    _ros1_piece(day / "robot1_logger.bag", 1_721_000_002.5, 3000, "/robot1/imu", "robot1/imu_link")
    p = plan(day)
    assert len(p.runs) == 1, plan_text(p)
    assert "the same ROS namespace robot1" in p.runs[0].files[1].reason, p.runs[0].files[1].reason
    assert ros_namespace(["/robot1/imu", "/robot1/odom", "/tf"], []) == "robot1"
    assert ros_namespace(["/imu/data", "/imu/mag"], ["imu_link"]) is None  # a sensor's name, not a vehicle's
    assert ros_namespace(["/gps/fix", "/imu/data_raw"], ["gps", "imu_link"]) is None
    assert ros_namespace(["/imu"], ["ugv_2/base_link", "ugv_2/imu_link", "map"]) == "ugv_2"
