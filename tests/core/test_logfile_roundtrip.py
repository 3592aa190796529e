"""The log contract on disk: every topic we write decodes, value for value, in independent tools."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from workbench.core import cdr, logfile
from workbench.core.cdr import schema_text
from workbench.core.contract import MSGDEFS, TOPICS
from workbench.core.doctor import doctor
from workbench.core.errors import ContractError, LogFileError
from workbench.core.logfile import LogReader, LogWriter

CUSTOM = ("workbench_msgs/msg/AvoidanceDecision", "workbench_msgs/msg/Stability")


def _typestore():  # type: ignore[no-untyped-def]
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name in CUSTOM:
        types.update(get_types_from_msg(MSGDEFS[name], name))
    ts.register(types)
    return ts


def _flatten(obj: object, prefix: str, out: dict[str, object]) -> None:
    """Flatten a rosbags or mcap_ros2 message object into our flat field names."""
    names = (
        [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else getattr(obj, "__slots__", None)
    )
    if not names and hasattr(obj, "__dict__"):
        names = [k for k in vars(obj) if not k.startswith("_")]
    for name in names:
        if name.startswith("_") or name.isupper():  # private names and message constants
            continue
        value = getattr(obj, name)
        key = prefix + name
        if hasattr(value, "sec") and hasattr(value, "nanosec"):
            out[key] = value.sec * 1_000_000_000 + value.nanosec
        elif isinstance(value, np.ndarray):
            out[key] = value
        elif isinstance(value, list | tuple) and value and not isinstance(value[0], int | float | str | bool):
            for i, item in enumerate(value):
                _flatten(item, f"{key}.{i}.", out)
        elif isinstance(value, list | tuple):
            out[key] = list(value) if value and isinstance(value[0], str) else np.asarray(value, dtype=np.float64)
        elif (
            hasattr(value, "__slots__")
            or hasattr(value, "__dataclass_fields__")
            or (hasattr(value, "__dict__") and not isinstance(value, int | float | str | bool))
        ):
            _flatten(value, key + ".", out)
        else:
            out[key] = value


def _same(a: object, b: object) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return str(a) == str(b)
    if isinstance(a, list) or isinstance(b, list):
        return list(a) == list(b)  # type: ignore[call-overload]
    aa, bb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return aa.shape == bb.shape and bool(np.all((aa == bb) | (np.isnan(aa) & np.isnan(bb))))


def test_every_contract_topic_is_written(sim_run: Path) -> None:
    with LogReader(sim_run) as r:
        topics = r.topics()
        assert {t.name for t in TOPICS if t.simulated} == set(topics)
        for t in (t for t in TOPICS if t.simulated):
            assert topics[t.name].msgtype == t.msgtype
            assert topics[t.name].count > 0
        meta = r.metadata()
        assert meta["run"]["source"] == "sim" and meta["run"]["condition"] == "8"
        assert set(r.attachments()) >= {"scenario.json", "vehicle_config.json"}


def test_every_topic_round_trips_through_mcap_ros2(sim_run: Path) -> None:
    with LogReader(sim_run) as r:
        ours = {t: r.read_columns(t) for t in r.topics()}
    seen = {t: 0 for t in ours}
    for m in read_ros2_messages(str(sim_run)):
        topic = m.channel.topic
        i = seen[topic]
        seen[topic] += 1
        cols = ours[topic]
        assert m.log_time_ns == cols["log_time"][i]
        flat: dict[str, object] = {}
        _flatten(m.ros_msg, "", flat)
        for key, value in flat.items():
            assert key in cols, f"{topic}: {key} missing from our columns"
            assert _same(cols[key][i], value), f"{topic}[{i}].{key}: ours {cols[key][i]!r} vs mcap_ros2 {value!r}"
    assert all(seen[t] == len(ours[t]["log_time"]) for t in ours)


def test_every_topic_round_trips_through_rosbags(sim_run: Path) -> None:
    ts = _typestore()
    with LogReader(sim_run) as r:
        ours = {t: r.read_columns(t) for t in r.topics()}
    with open(sim_run, "rb") as f:
        reader = make_reader(f)
        seen = {t: 0 for t in ours}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            msg = ts.deserialize_cdr(message.data, schema.name)
            i = seen[channel.topic]
            seen[channel.topic] += 1
            flat: dict[str, object] = {}
            _flatten(msg, "", flat)
            cols = ours[channel.topic]
            assert message.log_time == cols["log_time"][i]
            for key, value in flat.items():
                assert _same(cols[key][i], value), f"{channel.topic}[{i}].{key}"
            # And our encoder produces the bytes rosbags produces for the same message.
            assert bytes(ts.serialize_cdr(msg, schema.name)) == bytes(message.data)


def test_nanosecond_times_survive_exactly(tmp_path: Path) -> None:
    t = np.array(
        [1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789, (2**31 - 1) * 10**9 + 999_999_999], dtype=np.int64
    )
    p = tmp_path / "t.mcap"
    with LogWriter(p) as w:
        w.write_columns("/imu", t, {"header.stamp": t - 1, "linear_acceleration.x": t.astype(np.float64)})
    with LogReader(p) as r:
        c = r.read_columns("/imu")
    assert c["log_time"].tolist() == t.tolist()
    assert c["header.stamp"].tolist() == (t - 1).tolist()
    for m in read_ros2_messages(str(p)):
        assert m.ros_msg.header.stamp.sec * 10**9 + m.ros_msg.header.stamp.nanosec == m.log_time_ns - 1
    with pytest.raises(cdr.CdrError, match="does not fit"), LogWriter(tmp_path / "big.mcap") as w:
        w.write_columns("/imu", t[:1], {"header.stamp": np.array([2**62])})


def test_column_and_message_writes_agree(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    t = np.arange(50, dtype=np.int64) * 7_000_000
    vel = rng.normal(size=(50, 2))
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with LogWriter(a) as w:
        w.write_columns("/tracks/state", t, {"header.stamp": t, "name": ["left", "right"], "velocity": vel})
    with LogWriter(b) as w:
        for i in range(50):
            w.write(
                "/tracks/state", int(t[i]), {"header.stamp": int(t[i]), "name": ["left", "right"], "velocity": vel[i]}
            )
    with LogReader(a) as ra, LogReader(b) as rb:
        ca, cb = ra.read_columns("/tracks/state"), rb.read_columns("/tracks/state")
    assert np.array_equal(ca["velocity"], vel) and np.array_equal(cb["velocity"], vel)
    assert a.read_bytes() == b.read_bytes()


def test_messages_of_different_layouts_on_one_channel(tmp_path: Path) -> None:
    p = tmp_path / "v.mcap"
    with LogWriter(p) as w:
        w.write("/tracks/state", 1, {"name": ["left", "right"], "velocity": [1.0, 2.0]})
        w.write("/tracks/state", 2, {"name": ["left"], "velocity": [3.0]})
        w.write("/tracks/state", 3, {"name": ["left", "right"], "velocity": [4.0, 5.0], "header.frame_id": "other"})
        w.write_columns(
            "/expert/decision",
            np.array([5, 6]),
            {"phase": np.array(["avoid", "cruise"], dtype=object), "condition": np.array([3, 0])},
        )
    with LogReader(p) as r:
        c = r.read_columns("/tracks/state")
        d = r.read_columns("/expert/decision")
        frame = r.read_frame("/tracks/state")
    assert [list(v) for v in c["velocity"]] == [[1.0, 2.0], [3.0], [4.0, 5.0]]
    assert list(c["header.frame_id"]) == ["base_link", "base_link", "other"]
    assert list(d["phase"]) == ["avoid", "cruise"] and list(d["condition"]) == [3, 0]
    assert frame.height == 3


def test_time_range_reads_only_that_window(tmp_path: Path) -> None:
    t = np.arange(100_000, dtype=np.int64) * 10_000_000  # 100 Hz for 1000 s
    p = tmp_path / "r.mcap"
    with LogWriter(p) as w:
        w.write_columns("/imu", t, {"linear_acceleration.x": np.arange(t.size, dtype=np.float64)})
    with LogReader(p) as r:
        c = r.read_columns("/imu", start=int(t[500]), end=int(t[600]))
        f = r.read_frame("/imu")
    assert c["log_time"].tolist() == t[500:600].tolist()
    assert c["linear_acceleration.x"].tolist() == list(range(500, 600))
    assert f.height == t.size and f["linear_acceleration.x"].to_list()[-1] == t.size - 1


def test_writer_leaves_nothing_behind_on_failure(tmp_path: Path) -> None:
    p = tmp_path / "fail.mcap"
    with pytest.raises(ContractError), LogWriter(p) as w:
        w.write_columns("/imu", np.arange(3), {"no_such_field": 1.0})
    assert not p.exists()
    assert list(tmp_path.iterdir()) == []


def test_unknown_topics_and_types_are_refused(tmp_path: Path) -> None:
    with LogWriter(tmp_path / "u.mcap") as w:
        with pytest.raises(ContractError, match="not in the log contract"):
            w.write_columns("/mystery", np.arange(2), {})
        w.add_topic("/mystery", "sensor_msgs/msg/Imu")
        w.write_columns("/mystery", np.arange(2), {"linear_acceleration.z": 9.8})
    with LogReader(tmp_path / "u.mcap") as r, pytest.raises(ContractError, match="no topic"):
        r.read_columns("/imu")


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n" + b"\x00" * 40])
def test_reader_refuses_bad_files_with_one_line(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    with pytest.raises(LogFileError) as err:
        LogReader(p)
    assert "\n" not in str(err.value) and "bad.mcap" in str(err.value)


def test_schemas_bundle_their_dependencies() -> None:
    text = schema_text("nav_msgs/msg/Odometry")
    for dep in (
        "std_msgs/Header",
        "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Point",
        "builtin_interfaces/Time",
    ):
        assert f"MSG: {dep}\n" in text
    assert (
        text.count("=" * 80) == 9
    )  # Header, Time, PoseWithCovariance, Pose, Point, Quaternion, TwistWithCovariance, Twist, Vector3


def test_cdr_rejects_payloads_that_do_not_decode() -> None:
    good = cdr.encode("sensor_msgs/msg/Range", {"range": 1.5})
    assert math.isclose(cdr.decode("sensor_msgs/msg/Range", good)["range"], 1.5)
    for bad in (good[:10], b"\x01\x00\x00\x00" + good[4:], good[:12] + b"\xff\xff\xff\x7f" + good[16:]):
        with pytest.raises(cdr.CdrError):
            cdr.decode("sensor_msgs/msg/Range", bad)


def _topic_columns(path: Path) -> dict[str, dict[str, np.ndarray]]:
    with LogReader(path) as r:
        return {t: r.read_columns(t) for t, info in sorted(r.topics().items()) if info.message_encoding == "cdr"}


def _equal_columns(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return list(a) == list(b) and all(
        [str(x) for x in a[k]] == [str(x) for x in b[k]] if a[k].dtype == object else np.array_equal(a[k], b[k])
        for k in a
    )


def test_a_writer_over_its_buffer_writes_as_it_goes_and_loses_nothing(tmp_path: Path, sim_run: Path) -> None:
    """A writer holding more than ``max_buffer_bytes`` writes its messages out as chunks before it
    closes (bounded memory for a long log); every reader sees the same messages as from a writer
    that held them all, each topic in log-time order."""
    rng = np.random.default_rng(7)
    n = 20_000
    t = np.arange(n, dtype=np.int64) * 1_000_000 + 5
    imu = {"header.stamp": t, "angular_velocity.z": rng.normal(size=n), "linear_acceleration.z": rng.normal(size=n)}
    odom_t = t[::20]
    paths = {}
    for name, budget in (("held", 1 << 30), ("spilled", 64 * 1024)):
        p = tmp_path / f"{name}.mcap"
        w = LogWriter(p, max_buffer_bytes=budget)
        for a in range(0, n, 5_000):  # /imu in four batches, /odom and a raw topic between them
            w.write_columns("/imu", t[a : a + 5_000], {k: v[a : a + 5_000] for k, v in imu.items()})
            if a == 0:
                w.write_columns("/odom", odom_t, {"header.stamp": odom_t, "twist.twist.linear.x": np.ones(odom_t.size)})
        w.add_raw_topic("/raw", "", b"", message_encoding="json")
        w.write_raw("/raw", t[::100], [b'{"i": %d}' % i for i in range(t[::100].size)])
        assert (p.with_name(f".{p.name}.{os.getpid()}.tmp").exists()) == (name == "spilled")
        w.close()
        paths[name] = p
    held, spilled = _topic_columns(paths["held"]), _topic_columns(paths["spilled"])
    assert list(held) == list(spilled) == ["/imu", "/odom"]
    for topic in ("/imu", "/odom"):
        assert _equal_columns(held[topic], spilled[topic])
    with LogReader(paths["spilled"]) as r:
        assert len(r.index.summary.chunk_indexes) > 4
        lt, raw = r.raw_messages("/raw")
    assert raw == [b'{"i": %d}' % i for i in range(t[::100].size)] and lt.tolist() == t[::100].tolist()
    by_topic: dict[str, list[int]] = {}
    with open(paths["spilled"], "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append(message.log_time)
    assert by_topic["/imu"] == t.tolist() and by_topic["/odom"] == odom_t.tolist()
    rep = doctor(paths["spilled"])
    assert rep.ok and not rep.warnings, (rep.problems, rep.warnings)
    # a run the simulator wrote, copied through a writer that spills every few chunks: the same
    copy = tmp_path / "copy.mcap"
    with LogReader(sim_run) as r, LogWriter(copy, max_buffer_bytes=32 * 1024) as w:
        for topic, info in r.topics().items():
            w.add_raw_topic(topic, info.msgtype, r.schema(topic).data if r.schema(topic) else b"")
            lt, payloads = r.raw_messages(topic)
            w.write_raw(topic, lt, payloads)
    original, copied = _topic_columns(sim_run), _topic_columns(copy)
    assert list(original) == list(copied)
    assert all(_equal_columns(original[k], copied[k]) for k in original)


def test_column_reads_in_batches_and_by_field_equal_one_read(sim_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A topic decoded a few chunks at a time gives what one decode of the whole topic gives, and
    a read of some fields gives exactly those columns of it."""

    whole = _topic_columns(sim_run)
    monkeypatch.setattr(logfile, "READ_BATCH_BYTES", 4096)
    batched = _topic_columns(sim_run)
    assert list(whole) == list(batched)
    for topic in whole:
        assert _equal_columns(whole[topic], batched[topic]), topic
    with LogReader(sim_run) as r:
        some = r.read_columns("/imu", fields=["orientation", "linear_acceleration.z", "no_such"])
    assert list(some) == ["log_time", *[f"orientation.{a}" for a in "xyzw"], "linear_acceleration.z"]
    assert all(np.array_equal(some[k], whole["/imu"][k]) for k in some)


def test_a_topic_decoded_straight_into_its_columns_equals_the_joined_batches(
    sim_run: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The direct read (each batch decoded into columns of the topic's message count) gives what
    decoding the batches and joining them gives: every topic, every field and field subsets that
    cut a run of adjacent floats, a covariance array and a string, in several batches."""
    monkeypatch.setattr(logfile, "READ_BATCH_BYTES", 4096)
    subsets = [None, ["orientation.y", "orientation.w"], ["angular_velocity.y", "linear_acceleration_covariance"]]
    subsets.append(["header.frame_id", "pose.pose.position", "twist.twist.angular.z", "velocity"])
    direct: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    with LogReader(sim_run) as r:
        topics = [t for t, info in sorted(r.topics().items()) if info.message_encoding == "cdr"]
        for t in topics:
            for i, fields in enumerate(subsets):
                direct[t, i] = r.read_columns(t, fields=fields)
        assert r._read_direct("/imu", r.topics()["/imu"].msgtype, r.topics()["/imu"].count, None) is not None
    monkeypatch.setattr(LogReader, "_read_direct", lambda *a: None)
    with LogReader(sim_run) as r:
        for t in topics:
            for i, fields in enumerate(subsets):
                assert _equal_columns(direct[t, i], r.read_columns(t, fields=fields)), (t, fields)


def test_the_threaded_direct_read_places_every_chunk_and_falls_back_on_a_second_layout(tmp_path: Path) -> None:
    """Many small chunks, decoded on threads into the rows their message indexes give, come out
    as the batched read gives them, in log-time order although written out of order across
    flushes; a topic whose frame id changes part way is not read directly and still reads right."""
    n = 3000
    t = np.arange(n, dtype=np.int64) * 1_000_000 + 10**15
    rng = np.random.default_rng(3)
    cols = {"linear_acceleration.x": rng.normal(size=n), "angular_velocity.z": rng.normal(size=n), "header.stamp": t}
    path = tmp_path / "many.mcap"
    with LogWriter(path, chunk_size=4096, max_buffer_bytes=64 * 1024) as w:
        w.write_columns("/imu", t[n // 2 :], {k: v[n // 2 :] for k, v in cols.items()})
        w.write_columns("/imu", t[: n // 2], {k: v[: n // 2] for k, v in cols.items()})
    with LogReader(path) as r:
        info = r.topics()["/imu"]
        assert len(r.index.summary.chunk_indexes) > 4 * logfile.CHUNKS_PER_TASK
        assert r._read_direct("/imu", info.msgtype, info.count, None) is not None
        direct = r.read_columns("/imu")
    assert np.array_equal(direct["log_time"], t)
    assert np.array_equal(direct["linear_acceleration.x"], cols["linear_acceleration.x"])
    with LogReader(path) as r:
        r_batched = logfile.LogReader._read_direct
        try:
            logfile.LogReader._read_direct = lambda *a: None  # type: ignore[method-assign]
            batched = r.read_columns("/imu")
        finally:
            logfile.LogReader._read_direct = r_batched  # type: ignore[method-assign]
    assert _equal_columns(direct, batched)

    two = tmp_path / "two-frames.mcap"
    with LogWriter(two, chunk_size=4096) as w:
        w.write_columns("/imu", t[: n // 2], {**{k: v[: n // 2] for k, v in cols.items()}, "header.frame_id": "imu_a"})
        w.write_columns("/imu", t[n // 2 :], {**{k: v[n // 2 :] for k, v in cols.items()}, "header.frame_id": "imu_b"})
    with LogReader(two) as r:
        info = r.topics()["/imu"]
        assert r._read_direct("/imu", info.msgtype, info.count, None) is None
        got = r.read_columns("/imu", fields=["header.frame_id", "linear_acceleration.x"])
    assert [str(x) for x in got["header.frame_id"]] == ["imu_a"] * (n // 2) + ["imu_b"] * (n - n // 2)
    assert np.array_equal(got["linear_acceleration.x"], cols["linear_acceleration.x"])


def test_every_topic_read_raw_in_one_pass_equals_each_read_alone(sim_run: Path) -> None:
    """``raw_topics`` (one pass over the chunks, as ingest reads an MCAP) gives each topic's
    times and bytes as a read of that topic alone, and as the ``mcap`` package reads them."""
    with LogReader(sim_run) as r:
        topics = sorted(r.topics())
        together = r.raw_topics(topics)
        assert list(together) == topics
        for t in topics:
            lt, payloads = r.raw_messages(t)
            assert np.array_equal(together[t][0], lt) and together[t][1] == payloads
    with open(sim_run, "rb") as f:
        theirs: dict[str, list[bytes]] = {}
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            theirs.setdefault(channel.topic, []).append(message.data)
    assert {t: list(p) for t, (_, p) in together.items()} == theirs
