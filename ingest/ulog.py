"""PX4 ULog files through pyulog: sensor_combined and vehicle_attitude to /imu; dropouts reported."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from ingest.base import IngestError, Source
from ingest.mapping import Mapping, imu_from_frd, nearest_before, quat_to_matrix

NAME = "ulog"
MAGIC = b"ULog\x01\x12\x35"


def sniff(head: bytes) -> bool:
    return head.startswith(MAGIC)


def read(path: Path, mapping: Mapping | None) -> Source:
    try:
        from pyulog import ULog  # noqa: PLC0415 - optional ingest dependency
    except ImportError as err:
        raise IngestError("ULog ingest needs pyulog: pip install 'tracked-workbench[ingest]'") from err
    chatter = io.StringIO()  # pyulog prints what it skips; keep stdout clean for --json
    try:
        with contextlib.redirect_stdout(chatter):
            ulog = ULog(str(path))
    except Exception as err:  # pyulog raises many kinds on damaged files
        raise IngestError(f"{path}: not a readable ULog ({type(err).__name__}: {err})") from err
    src = Source(path, NAME, clock="autopilot boot time")
    topics = {d.name: d for d in ulog.data_list if d.multi_id == 0}
    if "sensor_combined" not in topics:
        raise IngestError(f"{path}: no sensor_combined topic; logged: {', '.join(sorted(topics))}")
    sc = topics["sensor_combined"].data
    t = sc["timestamp"].astype(np.int64) * 1000
    gyro = np.column_stack([sc[f"gyro_rad[{i}]"] for i in range(3)]).astype(np.float64)
    acc = np.column_stack([sc[f"accelerometer_m_s2[{i}]"] for i in range(3)]).astype(np.float64)
    r = None
    if "vehicle_attitude" in topics:
        va = topics["vehicle_attitude"].data
        ta = va["timestamp"].astype(np.int64) * 1000
        q_wxyz = np.column_stack([va[f"q[{i}]"] for i in range(4)]).astype(np.float64)
        idx = nearest_before(ta, t)
        q = q_wxyz[idx][:, [1, 2, 3, 0]]
        r = quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    else:
        src.notes.append("no vehicle_attitude: orientation left unknown")
    src.add("/imu", imu_from_frd(t, gyro, acc, r), read=t.size)
    for d in ulog.dropouts:
        src.notes.append(f"logger dropout at {d.timestamp / 1e6:.3f} s for {d.duration} ms")
    src.notes.append(f"{len(ulog.dropouts)} logger dropouts in all")
    said = [ln for ln in chatter.getvalue().splitlines() if ln.strip()]
    if said:
        src.notes.append(f"pyulog reported: {said[0][:120]}")
    return src
