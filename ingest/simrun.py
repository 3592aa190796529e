"""The sim-run ingester: a simulator's native run record becomes one contract MCAP file.

The simulator fills a ``SimRecord`` (plain numpy arrays per sensor, integer nanosecond times,
SI units) and hands it here; this module alone knows how those arrays map to the contract's
topics and message fields. Every topic of the contract is written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench import __version__
from workbench.core.config import Config
from workbench.core.contract import (
    ATTACHMENT_CONFIG,
    ATTACHMENT_SCENARIO,
    METADATA_INGEST,
    METADATA_RUN,
    SONAR_TOPICS,
    TRACK_JOINTS,
)
from workbench.core.frames import BASE, ODOM, static_transforms, tf_columns
from workbench.core.logfile import LogWriter

INGESTER_VERSION = "simrun/1"


@dataclass
class SimRecord:
    """Everything one simulated run produced, as arrays (times: int64 ns; SI units)."""

    run_id: str
    scenario: dict[str, Any]
    outcome: str
    metrics: dict[str, float]
    imu_t: np.ndarray
    imu_quat: np.ndarray  # (n, 4) x, y, z, w: world from base_link
    imu_gyro: np.ndarray  # (n, 3) rad/s
    imu_accel: np.ndarray  # (n, 3) m/s^2, specific force
    sonar_t: list[np.ndarray]  # per group A..E
    sonar_range: list[np.ndarray]  # per group, m; inf = no echo
    wheel_t: np.ndarray
    wheel_speed: np.ndarray  # (n, 2) measured left, right, rad/s
    cmd_t: np.ndarray
    cmd_speed: np.ndarray  # (n, 2) commanded left, right, rad/s
    odom_t: np.ndarray
    odom_pos: np.ndarray  # (n, 3) world, m
    odom_quat: np.ndarray  # (n, 4)
    odom_lin: np.ndarray  # (n, 3) base_link linear velocity, m/s
    odom_ang: np.ndarray  # (n, 3) base_link angular velocity, rad/s
    decision_t: np.ndarray
    decision_condition: np.ndarray  # uint8
    decision_mask: np.ndarray  # uint8
    decision_theta: np.ndarray  # deg
    decision_target: np.ndarray  # deg
    decision_scale: np.ndarray
    decision_phase: list[str]
    decision_ranges: np.ndarray  # (n, 5)
    stab_t: np.ndarray
    stab_dse: np.ndarray
    stab_terms: np.ndarray  # (n, 6)
    stab_slope: np.ndarray  # deg
    stab_factor: np.ndarray
    stab_exceeded: np.ndarray  # bool
    stab_over: np.ndarray  # (n, 7) bool
    sonar_fov: list[float] = field(default_factory=list)  # rad per group
    sonar_limits: list[tuple[float, float]] = field(default_factory=list)  # (min, max) m per group
    extra_meta: dict[str, str] = field(default_factory=dict)  # more run metadata (a replay: what it replays)


def run_metadata(rec: SimRecord, config: Config) -> dict[str, str]:
    sc = rec.scenario
    return {
        "run_id": rec.run_id,
        "source": "sim",
        "scenario": str(sc.get("name", "")),
        "condition": str(sc.get("condition", "")),
        "slope_kind": str(sc.get("slope_kind", "")),
        "slope_deg": str(sc.get("slope_deg", "")),
        "seed": str(sc.get("seed", "")),
        "vehicle_config_hash": config.digest(),
        "software_version": __version__,
        "backend": str(sc.get("backend", "")),
        "ground": str(sc.get("ground", "plane")),
        "roughness": str(sc.get("roughness", "")),
        "outcome": rec.outcome,
        "metrics": json.dumps(rec.metrics, sort_keys=True),
        **rec.extra_meta,
    }


def write_sim_run(rec: SimRecord, path: str | Path, config: Config) -> Path:
    """Write ``rec`` as one contract MCAP at ``path`` (atomically) and return the path."""
    with LogWriter(path) as w:
        w.write_columns("/imu", rec.imu_t, _imu_columns(rec) if rec.imu_t.size else {})
        for g, topic in enumerate(SONAR_TOPICS):
            t = rec.sonar_t[g]
            lo, hi = rec.sonar_limits[g] if rec.sonar_limits else (0.0, np.inf)
            w.write_columns(
                topic,
                t,
                {
                    "header.stamp": t,
                    "radiation_type": 0,
                    "field_of_view": rec.sonar_fov[g] if rec.sonar_fov else 0.0,
                    "min_range": lo,
                    "max_range": hi,
                    "range": rec.sonar_range[g].astype(np.float32),
                },
            )
        for topic, t, speed in (
            ("/tracks/state", rec.wheel_t, rec.wheel_speed),
            ("/tracks/cmd", rec.cmd_t, rec.cmd_speed),
        ):
            w.write_columns(
                topic,
                t,
                {
                    "header.stamp": t,
                    "name": list(TRACK_JOINTS),
                    "position": np.zeros((t.size, 0)),
                    "velocity": speed,
                    "effort": np.zeros((t.size, 0)),
                },
            )
        t = rec.odom_t
        w.write_columns("/odom", t, _odom_columns(rec))
        w.write_columns("/tf_static", t[:1], tf_columns(static_transforms(config), int(t[0]) if t.size else 0))
        w.write_columns("/tf", t, _tf_columns(rec))
        w.write_columns("/expert/decision", rec.decision_t, _decision_columns(rec))
        w.write_columns("/stability", rec.stab_t, _stability_columns(rec))
        meta = run_metadata(rec, config)
        w.add_metadata(METADATA_RUN, meta)
        w.add_metadata(
            METADATA_INGEST,
            {
                "source_file": f"{rec.run_id} (simulator, in memory)",
                "sha256": "",
                "format": "sim",
                "ingester_version": INGESTER_VERSION,
                "integrity_summary": "simulated: nothing quarantined",
            },
        )
        w.add_attachment(ATTACHMENT_SCENARIO, json.dumps(rec.scenario, sort_keys=True, indent=1).encode())
        w.add_attachment(ATTACHMENT_CONFIG, json.dumps(config.to_dict(), sort_keys=True, indent=1).encode())
    return Path(path)


def _imu_columns(rec: SimRecord) -> dict[str, Any]:
    return {
        "header.stamp": rec.imu_t,
        "orientation.x": rec.imu_quat[:, 0],
        "orientation.y": rec.imu_quat[:, 1],
        "orientation.z": rec.imu_quat[:, 2],
        "orientation.w": rec.imu_quat[:, 3],
        "angular_velocity.x": rec.imu_gyro[:, 0],
        "angular_velocity.y": rec.imu_gyro[:, 1],
        "angular_velocity.z": rec.imu_gyro[:, 2],
        "linear_acceleration.x": rec.imu_accel[:, 0],
        "linear_acceleration.y": rec.imu_accel[:, 1],
        "linear_acceleration.z": rec.imu_accel[:, 2],
        "orientation_covariance": np.zeros(9),
        "angular_velocity_covariance": np.zeros(9),
        "linear_acceleration_covariance": np.zeros(9),
    }


def _odom_columns(rec: SimRecord) -> dict[str, Any]:
    t = rec.odom_t
    return {
        "header.stamp": t,
        "child_frame_id": BASE,
        "pose.pose.position.x": rec.odom_pos[:, 0],
        "pose.pose.position.y": rec.odom_pos[:, 1],
        "pose.pose.position.z": rec.odom_pos[:, 2],
        "pose.pose.orientation.x": rec.odom_quat[:, 0],
        "pose.pose.orientation.y": rec.odom_quat[:, 1],
        "pose.pose.orientation.z": rec.odom_quat[:, 2],
        "pose.pose.orientation.w": rec.odom_quat[:, 3],
        "twist.twist.linear.x": rec.odom_lin[:, 0],
        "twist.twist.linear.y": rec.odom_lin[:, 1],
        "twist.twist.linear.z": rec.odom_lin[:, 2],
        "twist.twist.angular.x": rec.odom_ang[:, 0],
        "twist.twist.angular.y": rec.odom_ang[:, 1],
        "twist.twist.angular.z": rec.odom_ang[:, 2],
    }


def _tf_columns(rec: SimRecord) -> dict[str, Any]:
    t = rec.odom_t
    return {
        "transforms.0.header.stamp": t,
        "transforms.0.header.frame_id": ODOM,
        "transforms.0.child_frame_id": "base_link",
        "transforms.0.transform.translation.x": rec.odom_pos[:, 0],
        "transforms.0.transform.translation.y": rec.odom_pos[:, 1],
        "transforms.0.transform.translation.z": rec.odom_pos[:, 2],
        "transforms.0.transform.rotation.x": rec.odom_quat[:, 0],
        "transforms.0.transform.rotation.y": rec.odom_quat[:, 1],
        "transforms.0.transform.rotation.z": rec.odom_quat[:, 2],
        "transforms.0.transform.rotation.w": rec.odom_quat[:, 3],
    }


def _decision_columns(rec: SimRecord) -> dict[str, Any]:
    t = rec.decision_t
    return {
        "header.stamp": t,
        "condition": rec.decision_condition,
        "group_mask": rec.decision_mask,
        "theta_m_deg": rec.decision_theta,
        "omega_l": rec.cmd_speed[:, 0] if rec.cmd_t.size == t.size else np.zeros(t.size),
        "omega_r": rec.cmd_speed[:, 1] if rec.cmd_t.size == t.size else np.zeros(t.size),
        "omega_o": rec.cmd_speed.mean(axis=1) if rec.cmd_t.size == t.size else np.zeros(t.size),
        "heading_target_deg": rec.decision_target,
        "speed_scale": rec.decision_scale,
        "ranges": rec.decision_ranges,
        "phase": np.array(rec.decision_phase, dtype=object),
    }


def _stability_columns(rec: SimRecord) -> dict[str, Any]:
    t = rec.stab_t
    cols: dict[str, Any] = {
        "header.stamp": t,
        "dse": rec.stab_dse,
        "terms": rec.stab_terms,
        "slope_deg": rec.stab_slope,
        "slope_factor": rec.stab_factor,
        "exceeded": rec.stab_exceeded,
    }
    for k, name in enumerate(("a_x", "a_y", "a_z", "a_rx", "a_ry", "a_rz", "beta")):
        cols[f"over_{name}"] = rec.stab_over[:, k]
    return cols
