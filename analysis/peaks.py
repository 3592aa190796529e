"""The paper's Table VI for a run: slope, signed peak angular accelerations and accelerations, DSE max.

Axis naming is the paper's (SPEC section 4), through ``[stability] channel_map``, the same
mapping the DSE uses: paper x is base_link y (lateral), y is base_link x (forward), z is z; and
"around x" is the heading (yaw, about base_link z), "around y" roll (about x), "around z" pitch
(about y), as the paper's own text for experiment 3 reads its Table VI ("yaw -12.1, roll 11.8").
A signed peak is the sample of largest magnitude, with its sign. Accelerations are specific force
in g (gravity included, as in the paper). The slope is signed as Table VI signs it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from analysis.stability import stability_series
from workbench.core.config import Config, G, paper_axes


def rows(config: Config) -> list[tuple[str, str]]:
    """Table VI's rows (label, source) in the paper's order, from the config's axis mapping."""
    ax = {ch: (src, words) for ch, src, words in paper_axes(config.stability)}
    out = [("slope angle (deg)", "slope_deg")]
    for axis, ch in (("x", "a_rx"), ("y", "a_ry"), ("z", "a_rz")):
        src, words = ax[ch]
        out.append((f"around the {axis}-axis ({words}) (rad/s^2)", src))
    for axis, ch in (("x", "a_x"), ("y", "a_y"), ("z", "a_z")):
        src, words = ax[ch]
        out.append((f"{axis}-axis ({words}) (g)", src))
    out.append(("DSE (max)", "dse_max"))
    return out


def mapping_note(config: Config) -> str:
    return "; ".join(f"paper {ch} = base_link {src} ({words})" for ch, src, words in paper_axes(config.stability))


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
        "values": {label: vals[key] for label, key in rows(config)},
        "slope_source": info["slope_source"],
        "axes": mapping_note(config),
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
    body = [
        f"| {label} | " + " | ".join(number(c["values"][label], 2) for c in cols) + " |" for label in cols[0]["values"]
    ]
    return "\n".join([head, sep, *body, "", f"Axes: {cols[0]['axes']}."])


def table_csv(cols: list[dict[str, Any]]) -> str:
    lines = ["indicator," + ",".join(Path(c["run"]).stem for c in cols)]
    lines += [f"{label}," + ",".join(number(c["values"][label], 4) for c in cols) for label in cols[0]["values"]]
    return "\n".join(lines)
