"""The ingest report as a terminal shows it, and the JSON form ``workbench ingest --json`` prints:
every line of the text has its field there (counts, time bases, choices, mounting, notes,
warnings; tested field by field); the full report is also attached to the run's MCAP."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from workbench.core.text import table

if TYPE_CHECKING:
    from ingest.runner import IngestedRun


def json_rows(rows: list[IngestedRun]) -> list[dict[str, Any]]:
    """Per run: status, output, sources, per-topic counts, damage, choices and what was not written."""
    out = []
    for r in rows:
        topics = {
            t: {
                k: v.get(k)
                for k in ("kind", "source", "time_base", "read", "written", "quarantined", "reasons", "rate_hz", "gaps")
            }
            for rep in r.reports
            for t, v in rep["topics"].items()
        }
        out.append(
            {
                "run_id": r.run_id,
                "status": r.status,
                "output": r.path,
                "error": r.error,
                "sources": [rep["source_file"] for rep in r.reports],
                "topics": topics,
                "damage": [rep["damage"] for rep in r.reports],
                "choices": [c for rep in r.reports for c in rep["choices"]],
                "not_written": [c for rep in r.reports for c in rep["not_written"]],
                "mounting": [rep.get("mounting") for rep in r.reports],
                "notes": [n for rep in r.reports for n in rep["notes"]],
                "warnings": [w for rep in r.reports for w in rep.get("warnings", [])],
                "redone": r.redone,
                "id_note": r.id_note,
            }
        )
    return out


def render(rows: list[IngestedRun]) -> str:
    """Every run of an ingest: its status, output and each source's report."""
    lines: list[str] = []
    for r in rows:
        if r.status == "error":
            lines.append(f"{r.run_id}: error: {r.error}")
            continue
        if r.status == "skipped":
            lines.append(f"{r.run_id}: already in the campaign (same sha256, output sound), skipped")
            continue
        if r.redone:
            lines.append(f"{r.run_id}: re-ingested, the earlier output could not be trusted ({r.redone})")
        if r.id_note:
            lines.append(f"WARNING: {r.id_note}")
        lines.append(f"\n{r.run_id} -> {r.path}")
        for rep in r.reports:
            lines += report_lines(rep)
    return "\n".join(lines)


def report_lines(rep: dict[str, Any]) -> list[str]:
    """One source's integrity report as the terminal shows it."""
    out: list[str] = []
    offset = f", clock offset {rep['clock_offset_s']:+.3f} s" if rep.get("clock_offset_s") is not None else ""
    out.append(f"  {rep['source_file']} ({rep['format']}, sha256 {rep['sha256'][:12]}, clock: {rep['clock']}{offset})")
    trows = [
        {
            "topic": t,
            "from": (v.get("source") or "")[:38] if v.get("kind") == "contract" else "(source stream)",
            "read": v["read"],
            "written": v["written"],
            "quarantined": v["quarantined"],
            "rate_hz": v["rate_hz"],
            "gaps": v["gaps"],
            "why": "; ".join(f"{k} x{c}" for k, c in v["reasons"].items()),
        }
        for t, v in rep["topics"].items()
    ]
    out.append("  " + table(trows).replace("\n", "\n  "))
    bases = sorted({v.get("time_base", "") for v in rep["topics"].values() if v.get("time_base")})
    if bases:
        out.append(f"  time bases: {'; '.join(bases)}")
    d = rep.get("damage") or {}
    if d.get("skipped") or d.get("truncated"):
        lost = d.get("records_lost_estimated")
        ranges = ", ".join(f"{x['start']}..{x['end']}" for x in d["skipped"][:5]) + (
            " ..." if len(d["skipped"]) > 5 else ""
        )
        out.append(
            f"  DAMAGE: {sum(x['bytes'] for x in d['skipped'])} bytes skipped ({ranges or 'none'})"
            f"{'; ' + d['truncated'] if d.get('truncated') else ''}; records lost: "
            f"{'unknown' if lost is None else f'about {lost}'}{' (' + d['estimate_basis'] + ')' if d.get('estimate_basis') else ''}"
        )
    for c in rep.get("choices", []):
        if c["alternatives"] or c["how"] == "override":
            scores = ", ".join(f"{k} {v['score']:.2f}" for k, v in c["scores"].items())
            out.append(f"  choice: {c['contract']} <- {c['chosen']} ({c['how']}; scores {scores}); {c['hint']}")
        else:
            out.append(f"  choice: {c['contract']} <- {c['chosen']} ({c['how']})")
    out += mounting_lines(rep.get("mounting"))
    if rep.get("vehicle"):
        out.append("  vehicle: " + ", ".join(f"{k} {v}" for k, v in rep["vehicle"].items()))
    by_reason: dict[str, list[str]] = {}
    for nw in rep.get("not_written", []):
        by_reason.setdefault(nw["reason"], []).append(nw["source"])
    for reason, names in by_reason.items():
        shown = ", ".join(names[:12]) + (f" and {len(names) - 12} more" if len(names) > 12 else "")
        out.append(f"  not written ({reason}): {shown}")
    for note in rep["notes"]:
        out.append(f"  note: {note}")
    for w in rep.get("warnings", []):
        out.append(f"  WARNING: {w}")
    return out


def mounting_lines(m: dict[str, Any] | None) -> list[str]:
    """How /imu reached base_link, as the report prints it (every field of ``ingest.imu.MountDecision``
    that says something)."""
    if not m:
        return []
    out = []
    if m.get("found"):
        out.append(
            f"  imu mounting: gravity at rest {m['gravity_off_z_deg']} deg from +z, rotation {m['rotation_rpy_deg']} deg; "
            f"applied: {m['applied'] or 'no (within 10 deg of level)'}"
        )
    else:
        out.append(
            f"  imu mounting: not estimated ({m.get('why') or 'no phase at rest'}); applied: {m.get('applied') or 'no'}"
        )
    out.append(
        f"  imu conventions: accelerometer {m['accel_convention']} ({m['accel_how']}); frames {m['frames']}; "
        f"gyro z {m['gyro_z']}; orientation {m['orientation']}"
        + (f"; at rest {m['rest_tilt_deg']} deg from level" if m.get("rest_tilt_deg") is not None else "")
    )
    for e in m.get("evidence", []):
        out.append(f"  imu evidence: {e}")
    return out
