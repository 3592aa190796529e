"""ArduPilot DataFlash logs (.BIN) through pymavlink: IMU + ATT to /imu, RCOU and RCIN as JointState.

Both the old format (TimeMS) and the current one (TimeUS) are read. pymavlink skips bytes it
cannot frame; those are reported as a note.
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import numpy as np

from ingest.base import IngestError, Source
from ingest.mapping import Mapping, imu_from_frd, nearest_before

NAME = "dataflash"
HEAD = b"\xa3\x95"


def sniff(head: bytes) -> bool:
    return head[:2] == HEAD and len(head) > 3 and head[2] == 0x80  # the first record is a FMT


def _time(m: dict[str, float]) -> int | None:
    if "TimeUS" in m:
        return int(m["TimeUS"]) * 1000
    if "TimeMS" in m:
        return int(m["TimeMS"]) * 1_000_000
    return None


def _rot(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        1,
    )


def read(path: Path, mapping: Mapping | None) -> Source:
    try:
        from pymavlink import DFReader  # noqa: PLC0415 - optional ingest dependency
    except ImportError as err:
        raise IngestError("DataFlash ingest needs pymavlink: pip install 'tracked-workbench[ingest]'") from err
    if path.stat().st_size == 0:
        raise IngestError(f"{path}: empty file, nothing to ingest")
    chatter = io.StringIO()  # pymavlink prints what it skips; keep stdout clean for --json
    try:
        with contextlib.redirect_stdout(chatter):
            log = DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as err:  # pymavlink raises many kinds on damaged files
        raise IngestError(f"{path}: not a readable DataFlash log ({type(err).__name__}: {err})") from err
    src = Source(path, NAME, clock="autopilot boot time")
    imu: list[tuple[int, float, float, float, float, float, float]] = []
    att: list[tuple[int, float, float, float]] = []
    rc: dict[str, list[tuple[int, list[float]]]] = {"RCOU": [], "RCIN": []}
    bad = 0
    while True:
        try:
            with contextlib.redirect_stdout(chatter):
                m = log.recv_msg()
        except Exception:  # a damaged record: pymavlink cannot go on past it
            bad += 1
            src.notes.append("stopped at a record pymavlink could not decode")
            break
        if m is None:
            break
        kind = m.get_type()
        if kind not in ("IMU", "ATT", "RCOU", "RCIN"):
            continue
        d = m.to_dict()
        when = _time(d)
        if when is None:
            src.reject("/imu" if kind in ("IMU", "ATT") else f"/{kind.lower()}", kind, "record without a time field")
            continue
        if kind == "IMU":
            imu.append((when, d["GyrX"], d["GyrY"], d["GyrZ"], d["AccX"], d["AccY"], d["AccZ"]))
        elif kind == "ATT":
            att.append((when, d["Roll"], d["Pitch"], d["Yaw"]))
        else:
            chans = sorted(
                (k for k in d if k[:1] == "C" and k[1:].lstrip("h").isdigit()), key=lambda k: int(k.lstrip("Ch"))
            )
            rc[kind].append((when, [float(d[k]) for k in chans]))
    if not imu:
        raise IngestError(f"{path}: no IMU records in this DataFlash log")
    a = np.array(imu, dtype=np.float64)
    t = a[:, 0].astype(np.int64)
    r = None
    if att:
        b = np.array(att, dtype=np.float64)
        idx = nearest_before(b[:, 0].astype(np.int64), t)
        r = _rot(np.radians(b[idx, 1]), np.radians(b[idx, 2]), np.radians(b[idx, 3]))
    src.add("/imu", imu_from_frd(t, a[:, 1:4], a[:, 4:7], r), read=t.size)
    for kind, items in rc.items():
        if not items:
            continue
        width = max(len(v) for _, v in items)
        vals = np.array([v + [math.nan] * (width - len(v)) for _, v in items])
        tt = np.array([x for x, _ in items], dtype=np.int64)
        names = [f"ch{i + 1}" for i in range(width)]
        src.add(
            f"/{kind.lower()}",
            {"log_time": tt, "header.stamp": tt, "name": names, "position": np.nan_to_num(vals)},
            read=tt.size,
            msgtype="sensor_msgs/msg/JointState",
        )
    if bad:
        src.notes.append(f"{bad} undecodable records")
    skipped = [ln for ln in chatter.getvalue().splitlines() if ln.strip()]
    if skipped:
        src.notes.append(f"pymavlink reported {len(skipped)} damaged places, first: {skipped[0][:120]}")
    return src
