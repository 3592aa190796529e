"""Contract topics from source streams: when several streams could feed one contract topic (two
IMU topics, IMU and IMU2, several odometries), each is scored on its data, the best is taken, and
the choice, the scores and the alternatives go into the report with how to override it (the
mapping's ``[topics]`` table, or ``workbench ingest --topic CONTRACT=SOURCE``). /imu then gets
its mounting checked and, where the log has none, an orientation (``ingest.imu``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ingest import imu
from ingest.base import IngestError, ReadOptions, Source, parse_accel, parse_mount

OVERRIDE_HINT = 'override: workbench ingest --topic {c}=SOURCE, or "SOURCE" = "{c}" in the [topics] table of a mapping'


@dataclass
class Candidate:
    source: str  # the source stream's own name
    contract: str  # the contract topic it could feed
    msgtype: str  # the contract topic's type
    columns: dict[str, Any]  # contract field names, log_time (and publish_time) included
    read: int
    time_base: str
    stamp_offset_ns: int | None = None
    identical: bool = False  # same name and type as the contract topic: written once, as it
    payloads: Sequence[bytes] | None = None  # with ``identical``: the source's own bytes, one per row


def _generic_score(cols: dict[str, Any]) -> dict[str, float]:
    t = np.asarray(cols["log_time"], dtype=np.int64)
    n = t.size
    if n < 2:
        return {"score": 0.0, "alive": 0.0, "rate": 0.0, "time": 0.0}
    floats = [
        np.asarray(v, dtype=np.float64)
        for k, v in cols.items()
        if k not in ("log_time", "publish_time", "header.stamp")
        and isinstance(v, np.ndarray)
        and v.dtype.kind == "f"
        and v.shape[:1] == (n,)
    ]
    alive = float(any(np.nanstd(v) > 1e-9 for v in floats if np.isfinite(v).any())) if floats else 0.0
    dt = np.diff(t)
    rate_hz = 1e9 / float(np.median(dt[dt > 0])) if (dt > 0).any() else 0.0
    rate = min(1.0, rate_hz / 20.0)
    time = max(0.0, 1.0 - int((dt <= 0).sum()) / n)
    return {
        "score": round(0.5 * alive + 0.25 * rate + 0.25 * time, 4),
        "alive": alive,
        "rate": round(rate, 3),
        "time": round(time, 3),
        "rate_hz": round(rate_hz, 2),
    }


def score(c: Candidate) -> dict[str, float]:
    parts = imu.score(c.columns) if c.contract == "/imu" else _generic_score(c.columns)
    if c.contract == "/tracks/state":
        names = [str(x).lower() for x in np.atleast_1d(c.columns.get("name", []))]
        parts["left_right"] = float(any("left" in x for x in names) and any("right" in x for x in names))
        parts["score"] = round(0.7 * parts["score"] + 0.3 * parts["left_right"], 4)
    if c.contract == "/cmd_vel":
        parts["named_cmd_vel"] = float("cmd_vel" in c.source)
        parts["score"] = round(0.7 * parts["score"] + 0.3 * parts["named_cmd_vel"], 4)
    return parts


def choose(src: Source, contract: str, cands: list[Candidate], override: str | None) -> Candidate | None:
    """The candidate that feeds ``contract`` (the override's, else the best score), recorded in
    the report with every score."""
    if not cands:
        if override:
            raise IngestError(f"{src.path}: --topic {contract}={override}: nothing in the file can feed {contract}")
        return None
    scores = {c.source: score(c) for c in cands}
    if override:
        picked = [c for c in cands if c.source == override]
        if not picked:
            names = ", ".join(sorted(c.source for c in cands))
            raise IngestError(
                f"{src.path}: --topic {contract}={override}: not a stream that can feed {contract} (candidates: {names})"
            )
        chosen, how = picked[0], "override"
    else:
        chosen = max(cands, key=lambda c: (scores[c.source]["score"], c.read, -cands.index(c)))
        how = "best score" if len(cands) > 1 else "only candidate"
    src.choices.append(
        {
            "contract": contract,
            "chosen": chosen.source,
            "how": how,
            "scores": scores,
            "alternatives": [c.source for c in cands if c is not chosen],
            "hint": OVERRIDE_HINT.format(c=contract),
        }
    )
    if len(cands) > 1:
        alts = ", ".join(f"{c.source} ({scores[c.source]['score']:.2f})" for c in cands if c is not chosen)
        src.notes.append(
            f"{contract} <- {chosen.source} (score {scores[chosen.source]['score']:.2f}, {how}); alternatives: {alts}"
        )
    return chosen


def derive(
    src: Source, cands: list[Candidate], opts: ReadOptions | None = None, overrides: dict[str, str] | None = None
) -> None:
    """Feed every contract topic that has candidates from its chosen source stream (/imu last, so
    that its mounting can be checked against the odometry's and the GNSS's yaw). ``overrides``
    (contract topic -> source stream) default to ``opts.topics``."""
    overrides = dict((getattr(opts, "topics", None) if overrides is None else overrides) or {})
    by_contract: dict[str, list[Candidate]] = {}
    for c in cands:
        by_contract.setdefault(c.contract, []).append(c)
    for contract, items in sorted(by_contract.items(), key=lambda kv: kv[0] == "/imu"):
        chosen = choose(src, contract, items, overrides.get(contract))
        if chosen is None:
            continue
        cols = dict(chosen.columns)
        modified = False
        if contract == "/imu":
            modified = mount_and_orient(src, cols, opts)
        st = src.add(
            contract, cols, read=chosen.read, msgtype=chosen.msgtype, source=chosen.source, time_base=chosen.time_base
        )
        st.stamp_offset_ns = chosen.stamp_offset_ns
        if chosen.identical and not modified and src.source_topic(chosen.source) in src.raw:
            del src.raw[src.source_topic(chosen.source)]  # written once, as the contract topic
            st.source = f"{chosen.source} (written as is)"
            st.payloads = chosen.payloads
        lost = chosen.read - st.n
        for _ in range(max(0, lost)):
            src.reject(contract, "", "in the file but lost to damaged bytes (no decoder could read it)")
    for contract in set(overrides) - set(by_contract):
        choose(src, contract, [], overrides[contract])


def mount_and_orient(src: Source, cols: dict[str, Any], opts: ReadOptions | None = None) -> bool:
    """Bring /imu to base_link from all the evidence (``ingest.imu.decide``: the accelerometer's
    convention, the mounting per ``--imu-mount``, the gyro's sign, the orientation) and fill a
    missing orientation; returns whether the columns changed."""
    mode, given = parse_mount(getattr(opts, "imu_mount", None))
    accel_text = getattr(opts, "accel_convention", None)
    refs = imu.yaw_references({k: st.columns for k, st in src.streams.items()})
    before = {k: cols.get(k) for k in cols}
    d = imu.decide(cols, mode, given, parse_accel(accel_text), refs)
    changed = set(cols) != set(before) or any(cols[k] is not before[k] for k in cols)
    if d.applied and d.applied not in {imu.NOT_APPLIED, imu.GIVEN}:
        src.notes.append(
            f"/imu: the sensor is not level-mounted (gravity at rest {d.gravity_off_z_deg:.1f} deg from +z): "
            f"rotated by roll/pitch/yaw {d.rotation_rpy_deg} deg to base_link; --imu-mount none keeps it as logged"
        )
    if d.accel_convention != "specific force":
        src.notes.append(
            f"/imu: {d.accel_how}; the accelerometer was negated (--accel-convention specific-force keeps it as logged)"
        )
    if d.frames != "ENU/FLU (REP-103)":
        src.notes.append(f"/imu: {d.accel_how}; converted to ENU/FLU (rotated 180 deg about x)")
    src.warnings.extend(d.warnings)
    src.mounting = d.to_dict()
    note = imu.fill_orientation(cols)
    if note:
        src.notes.append(f"/imu: {note}")
        src.derived["/imu"] = ("orientation",)  # computed here: not compared when duplicates are screened
    return changed or note is not None
