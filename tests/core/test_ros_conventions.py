"""ROS and Foxglove conventions: every topic decodes in Foxglove's own reader, the frames resolve
from map to every sensor (REP-103, REP-105), channels carry rosbag2's QoS, and the workbench_msgs
package and the Foxglove layout come from the writer's own definitions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ingest.runner import ingest
from workbench.core.config import Config
from workbench.core.contract import TOPICS
from workbench.core.frames import IMU_FRAME, SONAR_FRAMES
from workbench.interop import foxglove_layout, package_files

ROOT = Path(__file__).resolve().parents[2]


def _decoded(path: Path) -> dict[str, list]:  # type: ignore[type-arg]
    """Every message of every topic, decoded by mcap_ros2 (Foxglove's ROS 2 decoder)."""
    out: dict[str, list] = {}  # type: ignore[type-arg]
    with open(path, "rb") as f:
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            out.setdefault(channel.topic, []).append(msg)
    return out


def _tree(msgs: dict[str, list]) -> dict[str, tuple[str, np.ndarray]]:  # type: ignore[type-arg]
    """child -> (parent, translation) from /tf_static and the first /tf message."""
    tree = {}
    for topic in ("/tf_static", "/tf"):
        for m in msgs.get(topic, [])[:1]:
            for tr in m.transforms:
                t = tr.transform.translation
                tree[tr.child_frame_id] = (tr.header.frame_id, np.array([t.x, t.y, t.z]))
    return tree


def _resolves(tree: dict[str, tuple[str, np.ndarray]], frame: str, root: str = "map") -> bool:
    seen = set()
    while frame != root:
        if frame not in tree or frame in seen:
            return False
        seen.add(frame)
        frame = tree[frame][0]
    return True


def test_a_simulated_run_decodes_in_foxglove_and_its_frames_resolve(sim_run: Path) -> None:
    msgs = _decoded(sim_run)
    assert {t.name for t in TOPICS if t.simulated} == set(msgs)
    tree = _tree(msgs)
    for frame in (*SONAR_FRAMES, IMU_FRAME, "base_link", "odom"):
        assert _resolves(tree, frame), f"{frame} does not resolve to map: {tree}"
    assert tree["sonar_a"][0] == "base_link" and np.allclose(tree["sonar_a"][1], [0.6, 0.5, 0.4])
    assert msgs["/tf"][0].transforms[0].header.frame_id == "odom"
    assert msgs["/odom"][0].header.frame_id == "odom" and msgs["/odom"][0].child_frame_id == "base_link"
    assert {m.header.frame_id for m in msgs["/sonar/c"]} == {"sonar_c"}
    with open(sim_run, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    for ch in summary.channels.values():
        qos = ch.metadata.get("offered_qos_profiles", "")
        assert "reliability: reliable" in qos, ch.topic
        assert ("transient_local" in qos) == (ch.topic == "/tf_static")


def test_an_ingested_rig_run_has_its_sensor_frames(tmp_path: Path) -> None:
    rows = ingest([str(ROOT / "sample_logs" / "field-1")], tmp_path, progress=False)
    msgs = _decoded(Path(rows[0].path))
    tree = _tree(msgs)
    assert all(tree[f][0] == "base_link" for f in (*SONAR_FRAMES, IMU_FRAME))
    assert set(msgs) >= {"/imu", "/sonar/a", "/tracks/state", "/tf_static"}


def test_the_ros2_package_in_the_repository_is_the_generated_one() -> None:
    root = ROOT / "ros2" / "workbench_msgs"
    files = package_files()
    assert {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()} == set(files)
    for rel, text in files.items():
        assert (root / rel).read_text() == text, (
            f"ros2/workbench_msgs/{rel} is stale: run 'workbench export ros2-package --out ros2'"
        )
    stab = files["msg/Stability.msg"]
    assert "float64 dse" in stab and "rad/s^2" in stab and "std_msgs/Header header" in stab


def test_the_foxglove_layout_plots_the_runs_topics(sim_run: Path) -> None:
    layout = foxglove_layout(Config())
    msgs = _decoded(sim_run)
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    assert any("@add(7.26)" in p for p in paths)
    for p in paths:
        assert p.split(".", 1)[0] in msgs, p
    json.dumps(layout)
