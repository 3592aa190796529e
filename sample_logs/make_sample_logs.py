"""Make the synthetic field-rig logs in this folder from the virtual prototype (see README.md).

    python sample_logs/make_sample_logs.py [--out sample_logs]

For each of the paper's field scenarios (field-1..field-3) the physics prototype drives the
expert through the scenario under field-like perturbations, and the run is written the way this
vehicle's rig would record it: a WitMotion IMU stream in east-north-up, a sonar CSV on the sonar
board's own clock (boot milliseconds, with jitter, dropped lines and no-echo readings), and a
track-encoder CSV on the logger's clock, plus a manifest naming the files, their mappings and the
clock offsets measured by the rig's sync pulse. Everything is seeded: the same command gives the
same bytes.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ingest.simrun import SimRecord  # noqa: E402
from ingest.witmotion import encode  # noqa: E402
from sims.campaign import run  # noqa: E402
from sims.scenario import FIELD_PRESETS, preset_scenario  # noqa: E402
from workbench.core.config import Config, config_from_dict  # noqa: E402
from workbench.core.rotations import quat_to_matrix  # noqa: E402
from workbench.results import fingerprint  # noqa: E402

# Field-like perturbations: a firmer, more frictional soil than Table IV (asphalt-like test
# ramp under dust), smooth belts, noisier and biased sensors, sonar dropouts. Everything else (the
# vehicle, its drive) is the simulator's default, so that a twin on rig-ground.toml differs from
# the rig log by the sensors' perturbations only (the demo's self-consistency check).
GROUND = Path(__file__).resolve().parent / "rig-ground.toml"  # the soil and the belts, in one place
PERTURBED = {
    **{k: v for k, v in tomllib.loads(GROUND.read_text()).items() if k in ("soil", "vehicle")},
    "sensors": {
        "imu": {"accel_noise_density": 0.008, "gyro_noise_density": 0.0006, "accel_bias": 0.05, "gyro_bias": 0.002},
        "sonar": {g: {"noise_std_m": 0.02, "dropout_prob": 0.03} for g in "abcde"},
    },
}
IMU_EPOCH_NS = 1_780_308_000 * 10**9  # the WitMotion clock: UTC, 2026-06-01 10:00:00
SONAR_BOOT_OFFSET_S = 183.250  # the sonar board booted this long before the IMU clock's t0
TRACK_OFFSET_S = 0.180  # the encoder logger's clock runs this far behind the IMU clock
NO_ECHO_CM = 0  # what the sonar board writes when there is no echo


def write_run(name: str, out: Path, seed: int) -> None:
    cfg = config_from_dict(PERTURBED)
    # the smooth ramp (the presets' ISO roughness is left out): a rig log the twin can replay
    # on known ground, so that a fit is checked where the truth is known
    sc = replace(preset_scenario(name, 0, cfg, seed=seed), roughness="")
    rec = run(sc, cfg, "physics")
    rng = np.random.default_rng([seed, 2026])
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    t0 = int(rec.imu_t[0])

    _imu_file(rec, t0, folder / "imu_witmotion.bin")

    # Sonar board: one line per reading cycle, boot milliseconds with jitter, 2% lines lost.
    t_son = rec.sonar_t[0]
    lines = ["t_ms,a_cm,b_cm,c_cm,d_cm,e_cm"]
    for k in range(t_son.size):
        if rng.random() < 0.02:
            continue
        t_ms = (int(t_son[k]) - t0) / 1e6 + SONAR_BOOT_OFFSET_S * 1000 + float(rng.normal(0.0, 2.0))
        cells = []
        for g in range(5):
            r = rec.sonar_range[g][min(k, rec.sonar_range[g].size - 1)]
            cells.append(str(NO_ECHO_CM) if not np.isfinite(r) else f"{r * 100:.1f}")
        lines.append(f"{t_ms:.0f}," + ",".join(cells))
        if k % 180 == 90:
            lines.append("ERR,sensor bus timeout")  # what the board prints on a bus glitch
    (folder / "sonar.csv").write_text("\n".join(lines) + "\n")

    # Track encoders on the logger: seconds since the epoch, 50 Hz.
    rows = ["time_s,left_rad_s,right_rad_s"]
    for k in range(rec.wheel_t.size):
        ts = (IMU_EPOCH_NS + int(rec.wheel_t[k]) - t0) / 1e9 - TRACK_OFFSET_S
        wl, wr = rec.wheel_speed[k] + rng.normal(0.0, 0.03, 2)
        rows.append(f"{ts:.3f},{wl:.4f},{wr:.4f}")
    (folder / "tracks.csv").write_text("\n".join(rows) + "\n")

    # The drive controller's commands, recorded by the same logger at the control rate.
    cmds = ["time_s,left_cmd_rad_s,right_cmd_rad_s"]
    for k in range(rec.cmd_t.size):
        ts = (IMU_EPOCH_NS + int(rec.cmd_t[k]) - t0) / 1e9 - TRACK_OFFSET_S
        cmds.append(f"{ts:.3f},{rec.cmd_speed[k, 0]:.4f},{rec.cmd_speed[k, 1]:.4f}")
    (folder / "commands.csv").write_text("\n".join(cmds) + "\n")

    (folder / "manifest.toml").write_text(_manifest(name, seed))
    print(
        f"{folder}: {rec.outcome}, {rec.imu_t.size} IMU samples, {len(lines) - 1} sonar lines, {len(rows) - 1} encoder lines"
    )


def _imu_file(rec: SimRecord, t0: int, path: Path) -> None:
    """The WitMotion's binary stream of the run, with a corrupted byte every 7 s."""
    # IMU: vectors and attitude in east-north-up (x east, y north, z up). The simulated course
    # heads north-east; the WitMotion reports world-frame vectors.
    heading = np.radians(40.0)
    ch, sh = np.cos(heading), np.sin(heading)
    world = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])  # ENU from the sim's world
    r_wb = world @ quat_to_matrix(rec.imu_quat)  # ENU from base_link
    acc_enu = np.einsum("nij,nj->ni", r_wb, rec.imu_accel)
    gyro_enu = np.einsum("nij,nj->ni", r_wb, rec.imu_gyro)
    roll = np.arctan2(r_wb[:, 2, 1], r_wb[:, 2, 2])
    pitch = -np.arcsin(np.clip(r_wb[:, 2, 0], -1, 1))
    yaw = np.arctan2(r_wb[:, 1, 0], r_wb[:, 0, 0])
    t_imu = IMU_EPOCH_NS + (rec.imu_t - t0)
    stream = bytearray(encode(t_imu, acc_enu, gyro_enu, np.column_stack([roll, pitch, yaw])))
    for k in range(250, t_imu.size, 700):  # serial line noise: a corrupted byte every 7 s
        stream[44 * k + 11 + 4] ^= 0x5A
    path.write_bytes(bytes(stream))


def _manifest(name: str, seed: int) -> str:
    """The run's manifest: its files, their mappings and clock offsets, the static frames."""
    cond, kind, slope, text = FIELD_PRESETS[name]
    return f'''# Synthetic field run: {text}. Made by sample_logs/make_sample_logs.py (seed {seed}).
# Not a real vehicle: the same simulator under other soil and sensor noise (see README.md).
run_id = "{name}-rig"
scenario = "{name}"
twin = "{name}"
synthetic = true
ground = "ramp"
condition = {cond}
slope_kind = "{kind}"
slope_deg = {slope}

[[file]]
path = "imu_witmotion.bin"
mapping = "rig_witmotion_enu.toml"

[[file]]
path = "sonar.csv"
mapping = "rig_sonar.toml"
clock_offset_s = {IMU_EPOCH_NS / 1e9 - SONAR_BOOT_OFFSET_S:.3f}  # sonar boot time on the IMU clock (sync pulse)

[[file]]
path = "tracks.csv"
mapping = "rig_tracks.toml"
clock_offset_s = {TRACK_OFFSET_S:.3f}  # the logger's clock runs behind the IMU's

[[file]]
path = "commands.csv"
mapping = "rig_commands.toml"
clock_offset_s = {TRACK_OFFSET_S:.3f}  # the same logger
''' + static_block(Config())


def static_block(cfg: Config) -> str:
    """The manifest's [static_tf] tables: the rig's sensor frames, from the sensor layout."""
    from workbench.core.frames import sensor_transforms  # noqa: PLC0415

    out = [
        "",
        "# The rig's sensor frames in base_link (REP-105), written as /tf_static: the IMU on the top plate,",
        "# the five sonar groups across the front, each x along its beam.",
    ]
    for tr in sensor_transforms(cfg):
        out += ["", f"[static_tf.{tr.child}]", f"xyz = [{tr.xyz[0]}, {tr.xyz[1]}, {tr.xyz[2]}]"]
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent), help="folder to write (default: this one)")
    args = ap.parse_args()
    for i, name in enumerate(FIELD_PRESETS):
        write_run(name, Path(args.out), seed=100 + i)
    # the simulator these logs were made with: 'workbench results check' fails when it changes
    made_with = {
        "fingerprint": fingerprint(Config()),
        "what": "the simulator fingerprint (workbench/results.py) these logs were made with",
    }
    (Path(args.out) / "fingerprint.json").write_text(json.dumps(made_with, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
