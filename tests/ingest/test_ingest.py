"""Ingest: the shared field logs, the sample rig logs, every format's features, and the accounting."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Bag1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2
from rosbags.typesys import Stores, get_typestore
from scipy.io import savemat

from ingest import base, imu
from ingest.base import IngestError, balanced
from ingest.mapping import parse_mapping
from ingest.runner import IngestedRun, detect, ingest
from ingest.witmotion import encode
from workbench.core.doctor import doctor
from workbench.core.logfile import LogReader

ROOT = Path(__file__).resolve().parents[2]
FIELD = ROOT.parent / "shared" / "field_logs"
needs_field_logs = pytest.mark.skipif(not FIELD.is_dir(), reason="../shared/field_logs is not in this checkout")

EXPECTED = {  # file -> {topic: messages written}
    "csv_bigwheelbot_garden_10_04_20_Data.txt": {
        "/tracks/state": 1666,
        "/imu": 1666,
        "/sonar/c": 1666,
        "/sonar/rear": 1666,
        "/ir/left": 1666,
        "/ir/right": 1666,
    },
    "csv_erle_rover_circles18_5_31_mavros_imu_data.csv": {"/imu": 1717},
    "csv_erle_rover_circles18_5_31_encoder_data.csv": {"/tracks/state": 350},
    "csv_erle_rover_circles18_5_31_mavros_rc_in.csv": {"/rc_in": 1727},
    "dataflash_ardurover_erle_pxf_25-8-2014_61.BIN": {"/imu": 16810},
    "ulog_px4_auav_x21__pyulog_sample.ulg": {"/imu": 17070},
}


def _topics(rows: list[IngestedRun]) -> dict[str, int]:
    """Messages written per contract topic (source streams are checked in test_ingest_real)."""
    return {
        t: v["written"] for r in rows for rep in r.reports for t, v in rep["topics"].items() if v["kind"] == "contract"
    }


@needs_field_logs
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_every_shared_field_log_ingests_with_its_shipped_mapping(tmp_path: Path, name: str) -> None:
    rows = ingest([str(FIELD / name)], tmp_path, progress=False)
    assert rows[0].status == "ingested", rows[0].error
    assert _topics(rows) == EXPECTED[name]
    assert rows[0].balanced
    assert doctor(rows[0].path).ok
    with LogReader(rows[0].path) as r:
        report = json.loads(r.attachments()["integrity_report.json"])
        assert r.metadata()["ingest"]["sha256"] == report[0]["sha256"]


@needs_field_logs
def test_field_log_details(tmp_path: Path) -> None:
    rows = ingest([str(FIELD)], tmp_path, progress=False)
    by = {Path(r.reports[0]["source_file"]).name: r for r in rows}
    erle = by["csv_erle_rover_circles18_5_31_mavros_imu_data.csv"].reports[0]
    assert erle["clock_offset_s"] == pytest.approx(-17428202.06, abs=0.01)  # header stamps vs bag time
    with LogReader(by["csv_erle_rover_circles18_5_31_mavros_imu_data.csv"].path) as r:
        imu = r.read_columns("/imu")
    assert float(np.median(imu["linear_acceleration.z"])) == pytest.approx(9.3, abs=0.3)
    assert imu["orientation_covariance"].shape == (1717, 9)
    ulog = by["ulog_px4_auav_x21__pyulog_sample.ulg"].reports[0]
    assert any("4 logger dropouts" in n for n in ulog["notes"])
    with LogReader(by["csv_bigwheelbot_garden_10_04_20_Data.txt"].path) as r:
        sonar = r.read_columns("/sonar/c")
    assert np.isinf(sonar["range"]).any() and np.nanmax(sonar["range"][np.isfinite(sonar["range"])]) < 5.23
    assert np.diff(sonar["log_time"]).tolist() == [300_000_000] * (sonar["log_time"].size - 1)
    again = ingest([str(FIELD)], tmp_path, progress=False)
    assert all(r.status == "skipped" for r in again)


def test_sample_logs_ingest_one_mcap_per_run(tmp_path: Path) -> None:
    rows = ingest([str(ROOT / "sample_logs")], tmp_path, progress=False)
    assert sorted(r.run_id for r in rows) == ["field-1-rig", "field-2-rig", "field-3-rig"]
    for r in rows:
        assert r.status == "ingested" and r.balanced
        assert set(_topics([r])) == {
            "/imu",
            "/sonar/a",
            "/sonar/b",
            "/sonar/c",
            "/sonar/d",
            "/sonar/e",
            "/tracks/state",
            "/tracks/cmd",
            "/tf_static",
        }
        with LogReader(r.path) as rd:
            imu, sonar = rd.read_columns("/imu"), rd.read_columns("/sonar/c")
            meta = rd.metadata()["run"]
        assert meta["scenario"] == r.run_id[:7]
        # ENU vectors are back in base_link: gravity on z, little on x while on the flat run-in.
        assert float(np.median(imu["linear_acceleration.z"][:200])) == pytest.approx(9.8, abs=0.2)
        assert abs(float(np.median(imu["linear_acceleration.x"][:200]))) < 0.2
        # Clocks brought together by the manifest's offsets.
        assert abs(int(sonar["log_time"][0]) - int(imu["log_time"][0])) < 60_000_000


def _csv(tmp_path: Path, text: str, mapping: str) -> tuple[Path, Path]:
    data, mp = tmp_path / "log.csv", tmp_path / "map.toml"
    data.write_text(text)
    mp.write_text(mapping)
    return data, mp


MAP = """
format = "csv"
[time]
column = "t"
unit = "s"
[[topic]]
name = "/imu"
[topic.fields]
"linear_acceleration.x" = { column = "a", unit = "g" }
"linear_acceleration.y" = { column = "a#2", unit = "g" }
"angular_velocity.z" = { column = "w", unit = "deg/s" }
"orientation_covariance" = { column = "cov", list = 9 }
"""


def test_csv_units_repeats_lists_and_quarantine(tmp_path: Path) -> None:
    lines = ["t,a,a,w,cov"]
    lines += [f'{i * 0.01:.2f},1,0.5,90,"[{",".join(["0"] * 9)}]"' for i in range(10)]
    lines += [
        '0.20,nan,0,0,"[0,0,0,0,0,0,0,0,0]"',
        '0.05,0,0,0,"[0,0,0,0,0,0,0,0,0]"',
        '0.21,0,0,0,"[0,0]"',
        "garbage",
        '0.21,1,1,1,"[0,0,0,0,0,0,0,0,0]"',
    ]
    lines += ['0.21,1,1,1,"[0,0,0,0,0,0,0,0,0]"']  # a true duplicate
    data, mp = _csv(tmp_path, "\n".join(lines) + "\n", MAP)
    rows = ingest([str(data)], tmp_path / "camp", mapping=str(mp), progress=False)
    rep = rows[0].reports[0]["topics"]["/imu"]
    # The last line repeats the time of a rejected line only, so it is kept.
    assert rep["read"] == 16 and rep["written"] == 11 and rep["quarantined"] == 5
    assert rep["reasons"] == {
        "non-finite value in linear_acceleration.x": 1,
        "list cell cov does not hold 9 numbers": 1,
        "malformed line (wrong number of fields)": 1,
        "duplicate timestamp": 2,  # 0.05 repeats a kept time (the first ten rows hold 0.05), 0.21 repeats
    }
    assert balanced(rows[0].reports[0])
    with LogReader(rows[0].path) as r:
        c = r.read_columns("/imu")
    assert c["linear_acceleration.x"][0] == pytest.approx(9.80665)
    assert c["linear_acceleration.y"][0] == pytest.approx(9.80665 / 2)
    assert c["angular_velocity.z"][0] == pytest.approx(math.pi / 2)
    assert c["log_time"][:3].tolist() == [0, 10_000_000, 20_000_000]


@pytest.mark.parametrize(
    ("unit", "cells", "expected"),
    [
        ("ns", ["1700000000123456789", "1700000000123456790"], [1700000000123456789, 1700000000123456790]),
        ("s", ["1700000000.123456789", "1700000000.5"], [1700000000123456789, 1700000000500000000]),
        ("ms", ["1500", "1500.5"], [1_500_000_000, 1_500_500_000]),
        (
            "iso8601",
            ["2026-06-01T10:00:00.250Z", "2026-06-01T10:00:01+00:00"],
            [1780308000250000000, 1780308001000000000],
        ),
    ],
)
def test_time_columns_in_the_usual_forms(tmp_path: Path, unit: str, cells: list[str], expected: list[int]) -> None:
    text = "t,r\n" + "\n".join(f"{c},150" for c in cells) + "\n"
    mapping = f'format = "csv"\n[time]\ncolumn = "t"\nunit = "{unit}"\n[[topic]]\nname = "/sonar/a"\n[topic.fields]\n"range" = {{ column = "r", unit = "cm" }}\n'
    data, mp = _csv(tmp_path, text, mapping)
    rows = ingest([str(data)], tmp_path / "c", mapping=str(mp), progress=False)
    with LogReader(rows[0].path) as r:
        c = r.read_columns("/sonar/a")
    assert c["log_time"].tolist() == expected
    assert c["range"].tolist() == pytest.approx([1.5, 1.5])


def test_a_mapping_naming_a_missing_column_is_one_clear_error(tmp_path: Path) -> None:
    data, mp = _csv(tmp_path, "t,a\n0,1\n", MAP)
    rows = ingest([str(data)], tmp_path / "camp", mapping=str(mp), progress=False)
    assert rows[0].status == "error" and "column 'a#2'" in rows[0].error
    assert not list((tmp_path / "camp" / "runs").iterdir())
    with pytest.raises(IngestError, match="unknown key"):
        parse_mapping({"format": "csv", "tiem": {}}, "m.toml")
    with pytest.raises(IngestError, match="unknown unit"):
        parse_mapping(
            {
                "format": "csv",
                "time": {"period_s": 1.0},
                "topic": [{"name": "/imu", "fields": {"angular_velocity.x": {"column": "a", "unit": "furlong"}}}],
            },
            "m.toml",
        )


def test_witmotion_round_trip_and_bad_checksums(tmp_path: Path) -> None:
    n = 200
    t = 1_780_308_000 * 10**9 + np.arange(n, dtype=np.int64) * 10_000_000
    acc = np.tile([0.1, -0.2, 9.8], (n, 1))
    gyro = np.tile([0.01, 0.02, -0.03], (n, 1))
    ang = np.tile([0.05, -0.1, 1.0], (n, 1))
    raw = bytearray(encode(t, acc, gyro, ang))
    raw[44 * 10 + 11 + 5] ^= 0xFF  # corrupt the gyro packet of sample 10
    raw[44 * 50 : 44 * 50] = b"\x00\x13garbage\x55"  # noise between packets
    f = tmp_path / "imu.bin"
    f.write_bytes(bytes(raw))
    assert detect(f) == "witmotion"
    mp = tmp_path / "w.toml"
    mp.write_text('format = "witmotion"\n')
    rows = ingest([str(f)], tmp_path / "c", mapping=str(mp), progress=False)
    rep = rows[0].reports[0]["topics"]["/imu"]
    assert rep["read"] == n and rep["written"] == n - 1
    assert rep["reasons"] == {"bad checksum in 0x52 packet": 1}
    assert rep["examples"] == [{"where": "sample 10 (byte 451)", "reason": "bad checksum in 0x52 packet"}]
    with LogReader(rows[0].path) as r:
        c = r.read_columns("/imu")
    assert c["linear_acceleration.z"][0] == pytest.approx(9.8, abs=0.005)
    assert c["angular_velocity.z"][0] == pytest.approx(-0.03, abs=0.002)
    assert c["log_time"][0] == t[0]


def test_ros1_and_ros2_bags_map_by_type(tmp_path: Path) -> None:

    for store, writer, name in (
        (Stores.ROS1_NOETIC, Bag1, "b.bag"),
        (Stores.ROS2_HUMBLE, Bag2, "b2"),
        (Stores.ROS2_HUMBLE, Bag2, "b2mcap"),
    ):
        ts = get_typestore(store)
        Imu, Header, Time, Vec, Quat, Range = (
            ts.types[k]
            for k in (
                "sensor_msgs/msg/Imu",
                "std_msgs/msg/Header",
                "builtin_interfaces/msg/Time",
                "geometry_msgs/msg/Vector3",
                "geometry_msgs/msg/Quaternion",
                "sensor_msgs/msg/Range",
            )
        )
        path = tmp_path / name
        kw: dict = {"version": 9} if writer is Bag2 else {}
        if name == "b2mcap":
            kw["storage_plugin"] = StoragePlugin.MCAP
        with writer(path, **kw) as w:
            ci = w.add_connection("/vehicle/imu", Imu.__msgtype__, typestore=ts)
            cr = w.add_connection("/us/left", Range.__msgtype__, typestore=ts)
            for i in range(20):
                stamp = Time(sec=100 + i // 10, nanosec=(i % 10) * 100_000_000)
                hdr = (
                    Header(seq=i, stamp=stamp, frame_id="imu")
                    if store == Stores.ROS1_NOETIC
                    else Header(stamp=stamp, frame_id="imu")
                )
                z9 = np.zeros(9)
                msg = Imu(
                    header=hdr,
                    orientation=Quat(x=0, y=0, z=0, w=1),
                    orientation_covariance=z9,
                    angular_velocity=Vec(x=0, y=0, z=0.1 * i),
                    angular_velocity_covariance=z9,
                    linear_acceleration=Vec(x=0, y=0, z=9.8),
                    linear_acceleration_covariance=z9,
                )
                rng = Range(
                    header=hdr, radiation_type=0, field_of_view=0.2, min_range=0.2, max_range=5.0, range=1.0 + i * 0.1
                )
                t_ns = (100 + i) * 10**9
                ser = ts.serialize_ros1 if store == Stores.ROS1_NOETIC else ts.serialize_cdr
                w.write(ci, t_ns, bytes(ser(msg, Imu.__msgtype__)))
                w.write(cr, t_ns, bytes(ser(rng, Range.__msgtype__)))
        rows = (
            ingest([str(path)], tmp_path / f"c-{name}", format="rosbag" if False else None, progress=False)
            if False
            else ingest([str(path)], tmp_path / f"c-{name}", progress=False)
        )
        assert rows[0].status == "ingested", rows[0].error
        assert _topics(rows) == {"/imu": 20, "/sonar/a": 20}
        with LogReader(rows[0].path) as r:
            imu, son = r.read_columns("/imu"), r.read_columns("/sonar/a")
        assert imu["angular_velocity.z"][5] == pytest.approx(0.5)
        assert son["range"][3] == pytest.approx(1.3)
        assert imu["header.stamp"][1] == 100_100_000_000


def test_simulink_mat_export(tmp_path: Path) -> None:

    t = np.arange(0, 1, 0.01)
    savemat(
        str(tmp_path / "sim.mat"),
        {"imu": {"time": t, "signals": {"values": np.column_stack([t, 2 * t, np.full_like(t, 9.8)])}}},
    )
    mp = tmp_path / "m.toml"
    mp.write_text(
        'format = "mat"\n[time]\ncolumn = "imu.time"\nunit = "s"\n[[topic]]\nname = "/imu"\n[topic.fields]\n"linear_acceleration.x" = "imu.values#1"\n"linear_acceleration.z" = "imu.values#3"\n'
    )
    rows = ingest([str(tmp_path / "sim.mat")], tmp_path / "c", mapping=str(mp), progress=False)
    assert rows[0].status == "ingested", rows[0].error
    with LogReader(rows[0].path) as r:
        c = r.read_columns("/imu")
    assert c["log_time"].size == 100 and c["linear_acceleration.z"][7] == pytest.approx(9.8)


def test_ingest_cli_json_and_errors(tmp_path: Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "ingest",
            str(ROOT / "sample_logs"),
            "--campaign",
            str(tmp_path),
            "--json",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert len(out["runs"]) == 3 and out["runs"][0]["topics"]["/imu"]["written"] > 1000
    assert Path(out["runs"][0]["output"]).exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('format = "csv"\n[tmie]\n')
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "ingest",
            str(ROOT / "README.md"),
            "--campaign",
            str(tmp_path),
            "--mapping",
            str(bad),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_a_rotated_imu_is_corrected_by_the_mapping(tmp_path: Path) -> None:
    # Mounted yawed 90 deg left: its x axis points to the vehicle's left.
    text = "t,ax,ay\n0,1.0,0\n1,1.0,0\n"
    mapping = 'format = "csv"\n[time]\ncolumn = "t"\nunit = "s"\n[frame]\nconvention = "flu"\nrotation_deg = [0, 0, 90]\n[[topic]]\nname = "/imu"\n[topic.fields]\n"linear_acceleration.x" = "ax"\n"linear_acceleration.y" = "ay"\n'
    data, mp = _csv(tmp_path, text, mapping)
    rows = ingest([str(data)], tmp_path / "c", mapping=str(mp), progress=False)
    with LogReader(rows[0].path) as r:
        c = r.read_columns("/imu")
    assert c["linear_acceleration.x"][0] == pytest.approx(0.0, abs=1e-9)
    assert c["linear_acceleration.y"][0] == pytest.approx(1.0)


def test_a_bag_topic_map_overrides_the_defaults(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Range, Header, Time = (
        ts.types[k] for k in ("sensor_msgs/msg/Range", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    path = tmp_path / "bag"
    with Bag2(path, version=9) as w:
        conns = [w.add_connection(t, Range.__msgtype__, typestore=ts) for t in ("/us/1", "/us/2")]
        for i in range(5):
            hdr = Header(stamp=Time(sec=i, nanosec=0), frame_id="us")
            for k, c in enumerate(conns):
                msg = Range(
                    header=hdr, radiation_type=0, field_of_view=0.2, min_range=0.2, max_range=5.0, range=1.0 + k
                )
                w.write(c, (i + 1) * 10**9, bytes(ts.serialize_cdr(msg, Range.__msgtype__)))
    mp = tmp_path / "m.toml"
    mp.write_text('format = "rosbag"\n[topics]\n"/us/2" = "/sonar/c"\n')
    rows = ingest([str(path)], tmp_path / "c", mapping=str(mp), progress=False)
    assert _topics(rows) == {"/sonar/a": 5, "/sonar/c": 5}
    with LogReader(rows[0].path) as r:
        assert r.read_columns("/sonar/c")["range"][0] == pytest.approx(2.0)


def test_a_stopped_ingest_keeps_the_runs_it_wrote(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The catalogue gets the runs ingested every FLUSH_EVERY_RUNS (and when the ingest is
    stopped), so an ingest killed half way through a test day is redone from where it was."""
    from ingest import runner  # noqa: PLC0415
    from workbench.core import catalog  # noqa: PLC0415

    real = runner.ingest_task
    done: list[str] = []

    def stops_at_the_third(task: runner.IngestTask) -> dict:
        if len(done) == 2:
            raise KeyboardInterrupt
        done.append(task.run.run_id)
        return real(task)

    monkeypatch.setattr(catalog, "FLUSH_EVERY_RUNS", 1)
    monkeypatch.setattr(runner, "ingest_task", stops_at_the_third)
    with pytest.raises(KeyboardInterrupt):
        ingest([str(ROOT / "sample_logs")], tmp_path, progress=False)
    assert sorted(catalog.read(tmp_path)["run_id"].to_list()) == sorted(done)
    monkeypatch.setattr(runner, "ingest_task", real)
    rows = ingest([str(ROOT / "sample_logs")], tmp_path, progress=False)
    assert sorted(r.run_id for r in rows if r.status == "skipped") == sorted(done)
    assert len([r for r in rows if r.status == "ingested"]) == 1


def test_the_imus_evidence_in_pieces_is_the_evidence_whole() -> None:
    """The moving means of the rest check, the inside as two slices of the running sums and the
    ends apart, are the floats of the per-sample window (and the convolution they stand for); the
    norms component by component are ``np.linalg.norm``'s; a header stamp's distinct values
    count as ``np.unique`` counts them."""
    rng = np.random.default_rng(5)
    v = rng.normal(size=1_003)
    v[17] = np.nan
    sums = np.concatenate([[0.0], np.cumsum(np.nan_to_num(v))])
    i = np.arange(v.size)
    for win in (1, 2, 8, 9, 1_003, 1_010):
        per_sample = (sums[np.minimum(v.size, i + (win - 1) // 2 + 1)] - sums[np.maximum(0, i - win // 2)]) / win
        assert np.array_equal(imu._moving_mean(v, win), per_sample)
        if win <= v.size:  # (longer, np.convolve's "same" is the window's length)
            assert np.allclose(per_sample, np.convolve(np.nan_to_num(v), np.ones(win) / win, mode="same"))
    assert imu._moving_mean(v[:0], 9).size == 0
    cols = {f"linear_acceleration.{a}": rng.normal(size=50) * 10.0 ** rng.integers(-3, 3) for a in "xyz"}
    stacked = np.column_stack([cols[f"linear_acceleration.{a}"] for a in "xyz"])
    assert np.array_equal(imu._norm3(cols, "linear_acceleration", 50), np.linalg.norm(stacked, axis=1))
    for t in (np.repeat(np.arange(9), 3), np.tile(np.arange(50), 4), rng.integers(0, 20, 100), np.zeros(0, np.int64)):
        assert base._distinct(t, np.diff(t)) == np.unique(t).size
