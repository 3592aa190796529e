"""Real field logs, nothing lost: every stream kept, the right sensor chosen, damage reported,
paths contained. Counts are checked against independent readers (rosbags, pyulog, pymavlink)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Bag1
from rosbags.typesys import Stores, get_typestore

from ingest import rosbag
from ingest.base import IngestError, balanced
from ingest.mapping import parse_mapping
from ingest.runner import IngestedRun, ingest
from workbench.core import payloads
from workbench.core.config import G
from workbench.core.doctor import doctor
from workbench.core.logfile import LogReader

ROOT = Path(__file__).resolve().parents[2]
FIELD = ROOT.parent / "shared" / "field_logs"
needs_field_logs = pytest.mark.skipif(not FIELD.is_dir(), reason="../shared/field_logs is not in this checkout")
LOGS = sorted(p.name for p in FIELD.iterdir() if p.suffix != ".md") if FIELD.is_dir() else []


def _one(tmp: Path, src: Path, **kw) -> IngestedRun:  # type: ignore[no-untyped-def]
    rows = ingest([str(src)], tmp / "camp", progress=False, **kw)
    assert len(rows) == 1
    assert rows[0].status == "ingested", rows[0].error
    return rows[0]


def _written(row: IngestedRun) -> dict[str, int]:
    return {t: v["written"] for rep in row.reports for t, v in rep["topics"].items()}


def _mcap_counts(row: IngestedRun) -> dict[str, int]:
    with LogReader(row.path) as r:
        return {t: i.count for t, i in r.topics().items() if i.count}


# ------------------------------------------------------------------ independent counts


def _independent(path: Path) -> dict[str, int]:
    """Records per source stream as another tool counts them."""
    name = path.name
    if name.startswith(("ros1_", "ros2_")):
        from rosbags.highlevel import AnyReader  # noqa: PLC0415

        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
            return dict(Counter(c.topic for c, _, _ in r.messages()))
    if name.endswith(".ulg"):
        from pyulog import ULog  # noqa: PLC0415

        u = ULog(str(path))
        return {
            (d.name if d.multi_id == 0 else f"{d.name}_{d.multi_id}"): len(d.data["timestamp"]) for d in u.data_list
        }
    if name.lower().endswith(".bin"):
        from pymavlink import DFReader  # noqa: PLC0415

        log = DFReader.DFReader_binary(str(path), zero_time_base=False)
        c: Counter[str] = Counter()
        while (m := log.recv_msg()) is not None:
            c[m.get_type()] += 1
        c.pop("FMT", None)
        return dict(c)
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    return {"lines": len(lines)}


@needs_field_logs
@pytest.mark.parametrize("name", LOGS)
def test_every_field_log_keeps_every_stream_counted_independently(tmp_path: Path, name: str) -> None:
    row = _one(tmp_path, FIELD / name)
    rep = row.reports[0]
    assert row.balanced, {t: (v["read"], v["written"], v["quarantined"]) for t, v in rep["topics"].items()}
    assert doctor(row.path).ok
    ours = {
        v["source"].removesuffix(" (written as is)"): v
        for v in rep["topics"].values()
        if v["kind"] == "source" or "(written as is)" in v["source"]
    }
    indep = _independent(FIELD / name)
    if "lines" in indep:
        header = 0 if "bigwheelbot" in name else 1
        for t, v in rep["topics"].items():
            assert v["read"] == indep["lines"] - header, t
        return
    missing = []
    for stream, count in indep.items():
        if stream in ours:
            assert ours[stream]["read"] == count, (stream, ours[stream]["read"], count)
            assert ours[stream]["written"] + ours[stream]["quarantined"] == count
        elif not any(nw["source"] == stream for nw in rep["not_written"]):
            missing.append(stream)
    assert not missing, f"source streams neither written nor listed: {missing}"
    counts = _mcap_counts(row)
    assert counts == {t: v["written"] for t, v in rep["topics"].items() if v["written"]}


@needs_field_logs
def test_the_turtlebot_bag_keeps_cmd_vel_and_chooses_its_streams(tmp_path: Path) -> None:
    row = _one(tmp_path, FIELD / "ros2_turtlebot3_burger_cmdvel")
    rep = row.reports[0]
    t = rep["topics"]
    assert t["/cmd_vel"]["written"] == 634 and t["/cmd_vel"]["type"] == "geometry_msgs/msg/TwistStamped"
    assert t["/tracks/state"]["source"] == "/joint_states"
    assert t["/imu"]["time_base"].startswith("header stamps")
    assert t["/imu"]["stamp_offset_s"] == pytest.approx(0.77, abs=0.1)  # the IMU's stamps run ahead of the bag
    with LogReader(row.path) as r:
        names = r.read_columns("/tracks/state")["name"]
        cmd = r.read_columns("/cmd_vel")
    assert list(names[0]) == ["left", "right"]
    assert float(np.max(cmd["twist.linear.x"])) == pytest.approx(0.12, abs=0.01)


@needs_field_logs
def test_a_bag_with_no_contract_topic_ingests(tmp_path: Path) -> None:
    row = _one(tmp_path, FIELD / "ros2_tf_only_evo")
    assert _written(row) == {"/tf": 517, "/tf_static": 1}


@needs_field_logs
def test_dataflash_with_two_imus_chooses_one_and_keeps_both(tmp_path: Path) -> None:
    row = _one(tmp_path, FIELD / "dataflash_arducopter_joeydouglas_2014-10-18_21-12-23.bin")
    rep = row.reports[0]
    w = _written(row)
    assert w["/IMU"] == 1025 and w["/IMU2"] == 1024 and w["/GPS"] + rep["topics"]["/GPS"]["quarantined"] == 104
    choice = next(c for c in rep["choices"] if c["contract"] == "/imu")
    assert set(choice["scores"]) == {"IMU", "IMU2"} and choice["alternatives"]
    assert rep["damage"]["truncated"]  # this real log ends inside an IMU2 record
    forced = ingest(
        [str(FIELD / "dataflash_arducopter_joeydouglas_2014-10-18_21-12-23.bin")],
        tmp_path / "c2",
        topics={"/imu": "IMU2"},
        progress=False,
    )[0]
    assert forced.reports[0]["topics"]["/imu"]["source"] == "IMU2"


def _cli(*argv: str) -> tuple[int, str, str]:
    """``workbench ARGV`` in this process (an exception escaping it fails the test, as a traceback
    would): exit code, stdout, stderr. In-process: 23 commands at ~1 s of start-up each otherwise."""
    from workbench.cli import main  # noqa: PLC0415

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


@needs_field_logs
def test_analyses_run_or_say_what_is_missing_on_every_ingested_log(tmp_path: Path) -> None:
    rows = ingest([str(FIELD)], tmp_path / "camp", progress=False)
    assert all(r.status == "ingested" for r in rows), [r.error for r in rows]
    for r in rows:
        for cmd in (["analyze", "stability", r.path], ["analyze", "peaks", r.path]):
            code, out, err = _cli(*cmd)
            assert code in (0, 2), (cmd, err)
            if code == 2:
                assert len(err.strip().splitlines()) == 1, err
            assert " -0.00 " not in out and " -0 " not in out
    code, out, err = _cli("analyze", "peaks", str(tmp_path / "camp"))
    # a campaign folder: the runs with an IMU analysed, each other one named with why it was passed over
    assert code == 0, err
    assert "csv_erle_rover_circles18_5_31_encoder_data" in err and "no /imu topic" in err
    assert "wetexplorer" in out


# ------------------------------------------------------------------ ROS 1 bags built here


def _imu_msg(ts, t: int, acc: np.ndarray, gyro: np.ndarray, frame: str = "imu", seq: int = 0, acc_cov: float = 0.0):  # type: ignore[no-untyped-def]
    Imu, Header, Time, Vec, Quat = (
        ts.types[k]
        for k in (
            "sensor_msgs/msg/Imu",
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
            "geometry_msgs/msg/Vector3",
            "geometry_msgs/msg/Quaternion",
        )
    )
    z9 = np.zeros(9)
    return Imu(
        header=Header(seq=seq, stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame),
        orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=z9,
        angular_velocity=Vec(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2])),
        angular_velocity_covariance=z9,
        linear_acceleration=Vec(x=float(acc[0]), y=float(acc[1]), z=float(acc[2])),
        linear_acceleration_covariance=np.full(9, acc_cov),
    )


def make_bag(
    path: Path, n: int = 2000, *, batch_receive: bool = False, degenerate: bool = True, compression: str | None = None
) -> Path:
    """A ROS 1 bag: a degenerate derived IMU (sorted first), the real IMU, /cmd_vel (Twist) and a
    custom message type, in several chunks."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    rng = np.random.default_rng(4)
    t0 = 1_700_000_000 * 10**9
    w = Bag1(path)
    if compression:
        w.set_compression(Bag1.CompressionFormat[compression.upper()])
    w.chunk_threshold = 16 * 1024  # many small chunks (rosbags' writer attribute)
    with w:
        real = w.add_connection("/sensors/imu_raw", "sensor_msgs/msg/Imu", typestore=ts)
        fake = w.add_connection("/a_derived/imu", "sensor_msgs/msg/Imu", typestore=ts) if degenerate else None
        Twist, Vec = ts.types["geometry_msgs/msg/Twist"], ts.types["geometry_msgs/msg/Vector3"]
        cmd = w.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=ts)
        for i in range(n):
            t = t0 + i * 10_000_000
            recv = t0 + (i // 10) * 100_000_000 if batch_receive else t + 2_000_000
            acc = np.array([0.0, 0.0, G]) + rng.normal(0, 0.05, 3)
            gyro = rng.normal(0, 0.01, 3)
            w.write(real, recv, bytes(ts.serialize_ros1(_imu_msg(ts, t, acc, gyro, seq=i), "sensor_msgs/msg/Imu")))
            if fake is not None:
                w.write(
                    fake,
                    recv,
                    bytes(ts.serialize_ros1(_imu_msg(ts, t, np.zeros(3), np.zeros(3), seq=i), "sensor_msgs/msg/Imu")),
                )
            if i % 5 == 0:
                msg = Twist(linear=Vec(x=0.5, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=0.1 * (i % 3)))
                w.write(cmd, t, bytes(ts.serialize_ros1(msg, "geometry_msgs/msg/Twist")))
    return path


def test_the_real_imu_is_chosen_over_a_degenerate_one(tmp_path: Path) -> None:
    row = _one(tmp_path, make_bag(tmp_path / "two.bag"))
    rep = row.reports[0]
    choice = next(c for c in rep["choices"] if c["contract"] == "/imu")
    assert choice["chosen"] == "/sensors/imu_raw" and choice["alternatives"] == ["/a_derived/imu"]
    assert choice["scores"]["/sensors/imu_raw"]["score"] > choice["scores"]["/a_derived/imu"]["score"] + 0.3
    w = _written(row)
    assert w["/imu"] == 2000 and w["/sensors/imu_raw"] == 2000 and w["/a_derived/imu"] == 2000
    assert w["/cmd_vel"] == 400 and w["/source/cmd_vel"] == 400  # Twist converted, and kept as it was
    with LogReader(row.path) as r:
        assert r.topics()["/cmd_vel"].msgtype == "geometry_msgs/msg/TwistStamped"
        assert float(np.median(r.read_columns("/imu")["linear_acceleration.z"])) == pytest.approx(G, abs=0.1)
        raw = r.read_columns("/sensors/imu_raw")
    assert raw["header.frame_id"][0] == "imu" and raw["log_time"].size == 2000


def test_batched_receive_times_with_distinct_stamps_are_not_duplicates(tmp_path: Path) -> None:
    row = _one(tmp_path, make_bag(tmp_path / "batch.bag", batch_receive=True, degenerate=False))
    imu = row.reports[0]["topics"]["/imu"]
    assert imu["quarantined"] == 0 and imu["written"] == 2000
    assert imu["time_base"].startswith("header stamps")


def _cut(data: bytes, frac: float) -> bytes:
    return data[: int(len(data) * frac)]


def _garbage(data: bytes, frac: float, size: int = 4096) -> bytes:
    i = int(len(data) * frac)
    return data[:i] + np.random.default_rng(7).integers(0, 256, size, dtype=np.uint8).tobytes() + data[i:]


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_a_cut_or_garbled_ros1_bag_keeps_every_complete_chunk(tmp_path: Path, compression: str | None) -> None:
    data = make_bag(tmp_path / "whole.bag", degenerate=False, compression=compression).read_bytes()
    whole = _written(_one(tmp_path / "a", tmp_path / "whole.bag"))["/imu"]
    for kind, damaged in (("cut", _cut(data, 0.6)), ("garbage", _garbage(data, 0.5)), ("tail", _cut(data, 0.999))):
        p = tmp_path / f"{kind}.bag"
        p.write_bytes(damaged)
        row = _one(tmp_path / kind, p)
        d = row.reports[0]["damage"]
        got = _written(row)["/imu"]
        per_chunk = 16 * 1024 // 300 + 2
        if kind == "cut":
            assert d["truncated"] and got >= 0.6 * whole - per_chunk
        elif kind == "garbage":
            assert d["skipped"] and sum(x["bytes"] for x in d["skipped"]) >= 4096
            assert d["records_lost_estimated"] is not None and d["records_lost_estimated"] >= 1
            assert got >= whole - per_chunk
        else:
            assert got >= whole - per_chunk and (d["truncated"] or d["notes"])
        assert row.balanced


# ------------------------------------------------------------------ ULog, DataFlash, CSV damage


@needs_field_logs
@pytest.mark.parametrize(
    "name", ["ulog_px4_auterion_esc_status.ulg", "dataflash_arducopter_joeydouglas_2014-10-18_21-12-23.bin"]
)
def test_damaged_autopilot_logs_report_what_was_lost_and_keep_the_rest(tmp_path: Path, name: str) -> None:
    data = (FIELD / name).read_bytes()
    whole = _written(_one(tmp_path / "w", FIELD / name))
    total = sum(v for t, v in whole.items() if t.upper() == t or not t.startswith("/imu"))
    for kind, damaged in (("cut", _cut(data, 0.6)), ("garbage", _garbage(data, 0.5)), ("flips", _flip(data))):
        p = tmp_path / f"{kind}{Path(name).suffix}"
        p.write_bytes(damaged)
        row = _one(tmp_path / kind, p)
        rep = row.reports[0]
        d = rep["damage"]
        got = sum(v for t, v in _written(row).items() if t.upper() == t or not t.startswith("/imu"))
        if kind == "cut":
            assert d["truncated"] or d["skipped"]
            assert got >= 0.5 * total
        elif kind == "garbage":
            assert d["skipped"] and sum(x["bytes"] for x in d["skipped"]) >= 4096
            assert (d["records_lost_estimated"] or 0) >= 1
            assert got >= total - 2, (got, total)  # every intact record kept (the one split by the garbage at most)
        else:
            assert got >= total - 3 * 6, (got, total)
        assert row.balanced


def _flip(data: bytes) -> bytes:
    b = bytearray(data)
    for frac in (0.3, 0.55, 0.8):
        b[int(len(b) * frac)] ^= 0xFF
    return bytes(b)


CSV_MAP = 'format = "csv"\n[time]\ncolumn = "t"\nunit = "s"\n[[topic]]\nname = "/imu"\n[topic.fields]\n"linear_acceleration.z" = "az"\n"angular_velocity.z" = "wz"\n'


def _csv_rows(n: int = 300) -> list[str]:
    return [f"{i * 0.01:.2f},9.8,{0.01 * (i % 7):.2f},{i}" for i in range(n)]


def test_csv_damage_costs_only_the_damaged_lines(tmp_path: Path) -> None:
    mp = tmp_path / "map.toml"
    mp.write_text(CSV_MAP)
    head = "t,az,wz,extra"
    rows = _csv_rows()
    cases = {
        "outlier": [*rows[:100], "2000000000.00,9.8,0.0,0", *rows[100:]],
        "quote": [*rows[:50], '0.505,9.8,"0.1,5', *rows[50:250], '0.2,9.8,0.1",5', *rows[250:]],
        "overlong": [*rows[:10], "x" * 200000, *rows[10:]],
        "garbage": [
            *rows[:150],
            np.random.default_rng(1).integers(32, 127, 4096, dtype=np.uint8).tobytes().decode().replace(",", ";"),
            *rows[150:],
        ],
    }
    for kind, body in cases.items():
        p = tmp_path / f"{kind}.csv"
        p.write_text("\n".join([head, *body]) + "\n")
        row = _one(tmp_path / kind, p, mapping=str(mp))
        imu = row.reports[0]["topics"]["/imu"]
        assert imu["written"] == 300, (kind, imu)
        assert imu["quarantined"] == len(body) - 300, (kind, imu)
        assert row.balanced
        extra = row.reports[0]["topics"]["/csv/" + kind]
        # A source stream keeps every line of the right width with a readable time: the outlier,
        # and the line whose only fault is a quote in a mapped column, stay there (their times
        # counted as time problems).
        odd = kind in ("outlier", "quote")
        assert extra["written"] == 300 + odd and extra["kind"] == "source", (kind, extra)
        assert ("time_problems" in extra) == odd


@pytest.mark.parametrize("encoding", ["utf-8-sig", "latin-1", "utf-16"])
def test_csv_text_encodings(tmp_path: Path, encoding: str) -> None:
    mp = tmp_path / "map.toml"
    mp.write_text(CSV_MAP.replace('"az"', '"a\u00e9z"') if encoding == "latin-1" else CSV_MAP)
    head = "t,a\u00e9z,wz,extra" if encoding == "latin-1" else "t,az,wz,extra"
    p = tmp_path / "enc.csv"
    p.write_bytes("\n".join([head, *_csv_rows()]).encode(encoding) + b"\n")
    row = _one(tmp_path, p, mapping=str(mp))
    assert row.reports[0]["topics"]["/imu"]["written"] == 300


def test_csv_without_mapping_names_the_closest_shipped_one(tmp_path: Path) -> None:
    p = tmp_path / "mine_imu.csv"
    p.write_text("rosbagTimestamp,header,seq,stamp,secs,nsecs,frame_id,x,y,z,w\n1,2,3,4,5,6,7,8,9,10,11\n")
    rows = ingest([str(p)], tmp_path / "camp", progress=False)
    err = rows[0].error
    assert "rosbagTimestamp, header, seq" in err and "erle_rover" in err and "ingest/mapping.py" in err
    assert "\n" not in err


def test_an_imu_without_orientation_gets_one_and_a_rotated_imu_is_found(tmp_path: Path) -> None:
    """A level vehicle with its IMU mounted 90 deg rolled (gravity on the sensor's +y): the
    mounting is found and applied, the orientation estimated, Table VI's slope stays below 5 deg."""
    n = 3000
    t = np.arange(n) * 0.01
    rng = np.random.default_rng(3)
    fwd = np.where((t > 10) & (t < 13), 0.8, np.where((t > 20) & (t < 23), -0.8, 0.0))  # speeds up, slows down
    acc_base = np.column_stack([fwd, np.zeros(n), np.full(n, G)]) + rng.normal(0, 0.03, (n, 3))
    gyro_base = rng.normal(0, 0.003, (n, 3))
    # Sensor rolled +90 deg about x: base z appears on the sensor's +y, base y on the sensor's -z.
    r_sb = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    acc_s, gyro_s = acc_base @ r_sb.T, gyro_base @ r_sb.T
    lines = ["t,ax,ay,az,wx,wy,wz"] + [
        f"{t[i]:.2f},{acc_s[i, 0]:.4f},{acc_s[i, 1]:.4f},{acc_s[i, 2]:.4f},{gyro_s[i, 0]:.5f},{gyro_s[i, 1]:.5f},{gyro_s[i, 2]:.5f}"
        for i in range(n)
    ]
    p = tmp_path / "rolled.csv"
    p.write_text("\n".join(lines) + "\n")
    mp = tmp_path / "map.toml"
    fields = "".join(f'"linear_acceleration.{a}" = "a{a}"\n"angular_velocity.{a}" = "w{a}"\n' for a in "xyz")
    mp.write_text(f'format = "csv"\n[time]\ncolumn = "t"\n[[topic]]\nname = "/imu"\n[topic.fields]\n{fields}')
    row = _one(tmp_path, p, mapping=str(mp))
    m = row.reports[0]["mounting"]
    assert m["found"] and m["applied"] and m["gravity_off_z_deg"] == pytest.approx(90, abs=2)
    assert (
        m["rotation_rpy_deg"][0] == pytest.approx(90, abs=3) and m["yaw_from_motion"]
    )  # v_base = R(90, 0, 0) v_sensor
    assert any("imufusion" in note for note in row.reports[0]["notes"])
    with LogReader(row.path) as r:
        imu = r.read_columns("/imu")
    q = np.column_stack([imu[f"orientation.{a}"] for a in "xyzw"])
    assert np.all(np.abs(np.linalg.norm(q, axis=1) - 1) < 1e-6)  # never (0, 0, 0, 0)
    assert float(np.median(imu["linear_acceleration.z"])) == pytest.approx(G, abs=0.1)
    assert float(np.max(imu["linear_acceleration.x"])) > 0.5  # forward is base_link +x again
    from analysis.peaks import peaks  # noqa: PLC0415
    from workbench.core.config import Config  # noqa: PLC0415

    col = peaks(row.path, Config())
    assert abs(col.values["slope angle (deg)"]) < 5
    none = _one(tmp_path / "none", p, mapping=str(mp), imu_mount="none")
    assert none.reports[0]["mounting"]["applied"] == "not applied (--imu-mount none)"


# ------------------------------------------------------------------ paths, run ids, catalogue, mappings


def _manifest(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "manifest.toml").write_text(text)
    return folder


@pytest.mark.parametrize(
    "entry",
    [
        'path = "../outside.csv"',
        'path = "/etc/passwd"',
        'path = "link.csv"',
        'path = "ok.csv"\nmapping = "../map.toml"',
    ],
)
def test_manifest_paths_stay_inside_its_folder(tmp_path: Path, entry: str) -> None:
    (tmp_path / "outside.csv").write_text("secret-first-line,a\n1,2\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / "ok.csv").write_text("t,az\n0,1\n")
    (tmp_path / "map.toml").write_text(CSV_MAP)
    (run / "link.csv").symlink_to(tmp_path / "outside.csv")
    _manifest(run, f'run_id = "r1"\n[[file]]\n{entry}\n')
    with pytest.raises(IngestError) as err:
        ingest([str(run)], tmp_path / "camp", progress=False)
    msg = str(err.value)
    assert "outside" in msg or "relative" in msg
    assert "secret-first-line" not in msg and "root:" not in msg


@pytest.mark.parametrize("run_id", ["../../escaped", "/abs", ".hidden", "a/b", "x" * 200])
def test_run_ids_cannot_leave_the_campaign(tmp_path: Path, run_id: str) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "ok.csv").write_text("t,az\n0,1\n")
    (run / "map.toml").write_text(CSV_MAP.replace('"angular_velocity.z" = "wz"\n', ""))
    _manifest(run, f'run_id = "{run_id}"\n[[file]]\npath = "ok.csv"\nmapping = "map.toml"\n')
    with pytest.raises(IngestError, match="run_id"):
        ingest([str(run)], tmp_path / "camp", progress=False)
    assert not list(tmp_path.rglob("*.mcap"))


def test_a_manifest_entry_picks_a_shipped_mapping_by_file_name(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "x_encoder_data.csv").write_text(
        "rosbagTimestamp,secs,nsecs,left,right\n"
        + "".join(f"{1000 + i * 100_000_000},{i // 10},{(i % 10) * 100_000_000},0.1,0.2\n" for i in range(50))
    )
    _manifest(run, 'run_id = "enc"\n[[file]]\npath = "x_encoder_data.csv"\n')
    rows = ingest([str(run)], tmp_path / "camp", progress=False)
    assert rows[0].status == "ingested" and _written(rows[0])["/tracks/state"] == 50


def test_two_ingests_at_once_lose_no_catalogue_row(tmp_path: Path) -> None:
    mp = tmp_path / "map.toml"
    mp.write_text(CSV_MAP)
    files = []
    for k in range(8):
        p = tmp_path / f"log{k}.csv"
        p.write_text("t,az,wz,extra\n" + "\n".join(_csv_rows(50 + k)) + "\n")
        files.append(str(p))
    camp = tmp_path / "camp"
    code = f"import sys; from ingest.runner import ingest; ingest(sys.argv[2:], sys.argv[1], mapping={str(mp)!r}, progress=False)"
    procs = [subprocess.Popen([sys.executable, "-c", code, str(camp), *files[k::2]], cwd=ROOT) for k in range(2)]
    assert all(p.wait(timeout=300) == 0 for p in procs)
    import polars as pl  # noqa: PLC0415

    assert sorted(pl.read_parquet(camp / "catalog.parquet")["run_id"].to_list()) == sorted(
        f"field-log{k}" for k in range(8)
    )


@pytest.mark.parametrize(
    ("extra", "key"),
    [
        ("[time]\ncolumn = {a = 1}\n", "time.column"),
        (
            '[time]\ncolumn = "t"\n[[topic]]\nname = "/imu"\n[topic.fields]\n"angular_velocity.z" = { column = "wz", scale = "x" }\n',
            "scale",
        ),
        ("[time]\nperiod_s = nan\n", "time.period_s"),
        ("[time]\nperiod_s = 1e300\n", "time.period_s"),
        ('[csv]\ndelimiter = ",,"\n[time]\ncolumn = "t"\n', "csv.delimiter"),
        ('[time]\ncolumn = "t"\nextra = 1\n', "time.extra"),
    ],
)
def test_every_mapping_value_error_is_one_line_naming_the_key(extra: str, key: str) -> None:
    import tomllib  # noqa: PLC0415

    text = 'format = "csv"\n' + extra
    if "[[topic]]" not in text:
        text += '[[topic]]\nname = "/imu"\n[topic.fields]\n"angular_velocity.z" = "wz"\n'
    with pytest.raises(IngestError) as err:
        parse_mapping(tomllib.loads(text), "m.toml")
    assert key in str(err.value) and "\n" not in str(err.value)


def test_the_report_is_attached_and_describes_every_stream(tmp_path: Path) -> None:
    row = _one(tmp_path, make_bag(tmp_path / "r.bag"))
    with LogReader(row.path) as r:
        rep = json.loads(r.attachments()["integrity_report.json"])[0]
    for topic, v in rep["topics"].items():
        for k in ("kind", "source", "type", "time_base", "read", "written", "quarantined", "reasons"):
            assert k in v, (topic, k)
    assert {"damage", "choices", "not_written", "mounting"} <= set(rep)
    assert balanced(rep) and math.isfinite(rep["records_read"])


@needs_field_logs
@pytest.mark.parametrize("name", [n for n in LOGS if n.endswith((".ulg", ".bin", ".BIN"))])
def test_a_flight_controller_log_says_which_vehicle_it_is(name: str) -> None:
    """The MAVLink system id, the board and (PX4) the uuid, as pyulog and pymavlink read them."""
    from ingest.base import FC_BOARD, FC_UUID, MAVLINK_ID  # noqa: PLC0415
    from ingest.runner import FileSpec, read_source  # noqa: PLC0415

    path = FIELD / name
    src, _ = read_source(FileSpec(str(path), None, None))
    if name.endswith(".ulg"):
        from pyulog import ULog  # noqa: PLC0415

        u = ULog(str(path))
        want = {MAVLINK_ID: str(u.initial_parameters["MAV_SYS_ID"]), FC_BOARD: u.msg_info_dict["ver_hw"]}
        if "sys_uuid" in u.msg_info_dict:
            want[FC_UUID] = u.msg_info_dict["sys_uuid"]
    else:
        from pymavlink import mavutil  # noqa: PLC0415

        log = mavutil.mavlink_connection(str(path))
        sysid = None
        while sysid is None and (m := log.recv_match(type="PARM")) is not None:
            sysid = m.Value if m.Name == "SYSID_THISMAV" else None
        want = {MAVLINK_ID: str(int(sysid))}
    assert src.vehicle == want


def test_a_long_ros1_topic_spilled_and_converted_in_slices_ingests_the_same(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A ROS 1 topic kept in a temporary file (payloads past ``SPILL_BYTES``) and converted to CDR
    a slice at a time ingests to the same bytes as one held and converted whole: two connections
    on one topic, messages out of time order, a covariance that changes half way."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    rng = np.random.default_rng(2)
    path = tmp_path / "long.bag"
    with Bag1(path) as w:
        conns = [
            w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts, callerid=f"/driver{k}") for k in range(2)
        ]
        for i in range(400):
            t = 100 * 10**9 + i * 10_000_000
            recv = t if i % 50 else t + 30_000_000  # a few messages out of order
            acc = rng.normal(size=3) + np.array([0.0, 0.0, G])
            msg = _imu_msg(ts, t, acc, rng.normal(size=3), seq=i, acc_cov=0.1 if i < 200 else 0.2)
            w.write(conns[i % 2], recv, bytes(ts.serialize_ros1(msg, "sensor_msgs/msg/Imu")))
    whole = ingest([str(path)], tmp_path / "whole", progress=False)
    monkeypatch.setattr(payloads, "SPILL_BYTES", 1000)
    monkeypatch.setattr(payloads, "BLOCK_BYTES", 4096)
    monkeypatch.setattr(rosbag, "SLICE_BYTES", 2000)
    sliced = ingest([str(path)], tmp_path / "sliced", progress=False)
    assert whole[0].status == sliced[0].status == "ingested", (whole[0].error, sliced[0].error)
    assert Path(whole[0].path).read_bytes() == Path(sliced[0].path).read_bytes()
    assert whole[0].records_written == 400
