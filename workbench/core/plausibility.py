"""Physically implausible findings that are warnings, never quiet numbers: a topic whose time span
lies far outside the span the others share, a file that lasts far longer than its topics do, a
ground vehicle at rest far from level. Used by ingest (its report), doctor (not "OK") and the
analyses that read such a file."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_REST_TILT_DEG = 60.0  # a ground vehicle standing further from level than this is on its side or roof
SPAN_TOLERANCE_S = 5.0  # at least this far outside the shared span before a topic is flagged
SPAN_TOLERANCE_FRACTION = 0.25  # or this fraction of the shared span, whichever is larger


@dataclass(frozen=True)
class TopicSpan:
    topic: str
    count: int
    first_ns: int
    last_ns: int


def shared_span(spans: list[TopicSpan]) -> tuple[int, int] | None:
    """The span most topics agree on: the median first and the median last time of the topics with
    two or more messages (None when fewer than two such topics)."""
    many = [s for s in spans if s.count >= 2]
    if len(many) < 2:
        return None
    lo = int(np.median([s.first_ns for s in many]))
    hi = int(np.median([s.last_ns for s in many]))
    return (lo, hi) if hi > lo else None


def span_warnings(spans: list[TopicSpan]) -> list[str]:
    """A warning per topic whose messages lie mostly outside the shared span, and one when the
    whole file lasts far longer than that span."""
    core = shared_span(spans)
    if core is None:
        return []
    lo, hi = core
    tol = max(SPAN_TOLERANCE_S * 1e9, SPAN_TOLERANCE_FRACTION * (hi - lo))
    a, b = lo - tol, hi + tol
    out: list[str] = []
    outside: list[str] = []
    for s in spans:
        if s.count < 2:
            continue
        length = s.last_ns - s.first_ns
        overlap = max(0.0, min(b, s.last_ns) - max(a, s.first_ns))
        inside = overlap / length >= 0.5 if length > 0 else a <= s.first_ns <= b
        if not inside:
            outside.append(s.topic)
            out.append(
                f"{s.topic}: its {s.count} messages lie at {s.first_ns / 1e9:.3f}..{s.last_ns / 1e9:.3f} s, outside the "
                f"span the other topics share ({lo / 1e9:.3f}..{hi / 1e9:.3f} s): a clock of its own, or stamped "
                "before logging started"
            )
    first = min(s.first_ns for s in spans)
    last = max(s.last_ns for s in spans)
    if last - first > (hi - lo) + 2 * tol:
        out.append(
            f"the file spans {(last - first) / 1e9:.1f} s but its topics share {(hi - lo) / 1e9:.1f} s "
            f"({lo / 1e9:.3f}..{hi / 1e9:.3f} s)"
            + (f"; the rest comes from {', '.join(outside[:6])}" if outside else "")
        )
    return out


def rest_tilt_warning(tilt_deg: float | None, what: str) -> str | None:
    """A warning when a ground vehicle stands further than ``MAX_REST_TILT_DEG`` from level."""
    if tilt_deg is None or not math.isfinite(tilt_deg) or tilt_deg <= MAX_REST_TILT_DEG:
        return None
    return (
        f"{what}: at rest the vehicle is {tilt_deg:.0f} deg from level (a ground vehicle does not stand beyond "
        f"{MAX_REST_TILT_DEG:g} deg): check the IMU's mounting and sign convention (--imu-mount, --accel-convention)"
    )
