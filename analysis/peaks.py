"""The paper's Table VI for a run: slope, signed peak angular accelerations and accelerations, DSE max.

Axis naming is the paper's (SPEC section 4): x lateral, y forward, z vertical. From base_link
(REP-103: x forward, y left, z up): paper x = base_link y, paper y = base_link x, z = z. So
"around x" is the angular acceleration about base_link y (pitch), "around y" about base_link x
(roll), "around z" about base_link z (yaw). A signed peak is the sample of largest magnitude,
with its sign. Accelerations are specific force in g (gravity included, as in the paper).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from analysis.stability import stability_series
from workbench.core.config import Config, G

ROWS = (
    ("slope angle (deg)", "slope_deg"),
    ("around the x-axis (rad/s^2)", "alpha_y"),
    ("around the y-axis (rad/s^2)", "alpha_x"),
    ("around the z-axis (rad/s^2)", "alpha_z"),
    ("x-axis (g)", "accel_y"),
    ("y-axis (g)", "accel_x"),
    ("z-axis (g)", "accel_z"),
    ("DSE (max)", "dse_max"),
)
MAPPING_NOTE = "paper x = base_link y (lateral), paper y = base_link x (forward), z = z; around x = pitch, around y = roll, around z = yaw"


def _signed_peak(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(v[np.argmax(np.abs(v))]) if v.size else float("nan")


def peaks(path: str | Path, config: Config) -> dict[str, Any]:
    """Table VI's column for one run."""
    from analysis.derived import with_derivatives  # noqa: PLC0415
    from analysis.frames import topic_frame  # noqa: PLC0415

    frame, info = stability_series(path, config)
    imu = with_derivatives(topic_frame(path, "/imu"), config.analysis)
    vals = {
        "slope_deg": round(float(info["slope_deg"]), 2),  # type: ignore[arg-type]
        "alpha_x": _signed_peak(imu["alpha_x"].to_numpy()),
        "alpha_y": _signed_peak(imu["alpha_y"].to_numpy()),
        "alpha_z": _signed_peak(imu["alpha_z"].to_numpy()),
        "accel_x": _signed_peak(imu["linear_acceleration.x"].to_numpy() / G),
        "accel_y": _signed_peak(imu["linear_acceleration.y"].to_numpy() / G),
        "accel_z": _signed_peak(imu["linear_acceleration.z"].to_numpy() / G),
        "dse_max": float(np.nanmax(frame["dse"].to_numpy())),
    }
    return {
        "run": str(path),
        "values": {label: vals[key] for label, key in ROWS},
        "slope_source": info["slope_source"],
        "axes": MAPPING_NOTE,
    }


def number(v: float, digits: int) -> str:
    """``v`` with ``digits`` decimals: never "-0.00", and "n/a" where a value could not be computed."""
    if not math.isfinite(v):
        return "n/a" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    text = f"{v:.{digits}f}"
    return f"{0:.{digits}f}" if float(text) == 0 else text


def table_md(cols: list[dict[str, Any]]) -> str:
    head = "| indicator | " + " | ".join(Path(c["run"]).stem for c in cols) + " |"
    sep = "|---|" + "---|" * len(cols)
    body = [f"| {label} | " + " | ".join(number(c["values"][label], 2) for c in cols) + " |" for label, _ in ROWS]
    return "\n".join([head, sep, *body, "", f"Axes: {MAPPING_NOTE}."])


def table_csv(cols: list[dict[str, Any]]) -> str:
    lines = ["indicator," + ",".join(Path(c["run"]).stem for c in cols)]
    lines += [f"{label}," + ",".join(number(c["values"][label], 4) for c in cols) for label, _ in ROWS]
    return "\n".join(lines)
