"""``config show``, ``expert classify``, ``stability limits``, ``doctor`` and ``recover``: the
paper's values and the soundness of a file."""

from __future__ import annotations

import argparse
from typing import Any

from workbench.cli.options import Parents, json_flag, metres
from workbench.core.config import Config
from workbench.core.text import table, to_json

EXAMPLES: dict[str, tuple[str, ...]] = {
    "config show": ("workbench config show", "workbench --config my.toml config show --json"),
    "expert classify": (
        "workbench expert classify 0.4 inf inf inf inf",
        "workbench expert classify 0.5 0.6 inf 2 inf --json",
    ),
    "stability limits": ("workbench stability limits",),
    "doctor": ("workbench doctor camp/runs/run-00004.mcap", "workbench doctor field.mcap --json"),
    "recover": ("workbench recover cut.mcap saved.mcap",),
}


def cmd_config_show(args: argparse.Namespace, cfg: Config) -> int:
    data = cfg.to_dict()
    if args.json:
        print(to_json(data))
        return 0

    def show(prefix: str, values: dict[str, Any]) -> None:
        print(f"[{prefix}]")
        nested = {k: v for k, v in values.items() if isinstance(v, dict)}
        for key, value in values.items():
            if key not in nested:
                shown = to_json(value) if isinstance(value, list | tuple) else value
                print(f"{key} = {shown}".replace("\n", "").replace("  ", ""))
        for key, value in nested.items():
            print()
            show(f"{prefix}.{key}", value)

    for section, values in data.items():
        show(section, values)
        print()
    return 0


def cmd_expert_classify(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.expert import classify  # noqa: PLC0415

    c = classify(args.ranges, cfg.expert.trigger_distance_m)
    row = c.row
    out = {
        "ranges_m": list(args.ranges),
        "trigger_distance_m": cfg.expert.trigger_distance_m,
        "group_mask": c.mask,
        "detecting": "".join("ABCDE"[i] for i in range(5) if c.mask >> i & 1),
        "condition": c.condition,
        "covered_by_rule": c.covered,
        "theta_m_deg": row.theta_m_deg if row else 0.0,
        "omega_l": row.omega_l if row else cfg.expert.omega_s,
        "omega_r": row.omega_r if row else cfg.expert.omega_s,
        "omega_o": row.omega_o if row else cfg.expert.omega_s,
    }
    if args.json:
        print(to_json(out))
        return 0
    if c.condition == 0:
        print(
            f"clear: no group within L_T = {cfg.expert.trigger_distance_m:g} m; keep course at "
            f"omega_s = {cfg.expert.omega_s:g} rad/s"
        )
        return 0
    note = " (pattern not in Table I: mapped to the condition of its covering span)" if c.covered else ""
    print(f"condition {c.condition}: groups {out['detecting']} detect{note}")
    assert row is not None
    side = "left" if row.theta_m_deg > 0 else "right"
    print(
        f"theta_m = {row.theta_m_deg:+g} deg ({side}), "
        f"omega_L = {row.omega_l:g}, omega_R = {row.omega_r:g}, omega_O = {row.omega_o:g} rad/s"
    )
    return 0


def cmd_stability_limits(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.stability import limits_table  # noqa: PLC0415

    rows = limits_table(cfg.stability)
    st = cfg.stability
    if args.json:
        print(to_json({"limits": rows, "dse_critical": st.dse_critical, "slope_factor": st.slope_factor}))
        return 0
    print(table(rows, ["indicator", "limit", "unit", "weight", "source", "meaning"]))
    print(
        f"\nslope factor: {st.slope_factor} (docs/decisions.md, the slope factor of Eq. 5); "
        f"critical DSE = {st.dse_critical:.4g}"
    )
    return 0


def cmd_doctor(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.doctor import doctor  # noqa: PLC0415

    rep = doctor(args.file)
    if args.json:
        print(to_json(rep.to_dict()))
        return 0 if rep.ok else 1
    print(rep.verdict)
    if rep.topics:
        rows = [
            {
                "topic": tp.topic,
                "type": tp.msgtype,
                "count": tp.count,
                "rate_hz": tp.rate_hz,
                "span_s": (tp.last_ns - tp.first_ns) / 1e9,
                "gaps": tp.gaps,
                "out_of_order": tp.out_of_order,
            }
            for tp in rep.topics
        ]
        print(table(rows))
    for w in rep.implausible:
        print(f"WARNING (implausible): {w}")
    for w in rep.warnings:
        print(f"warning: {w}")
    for p in rep.problems[1:]:
        print(f"problem: {p}")
    if rep.attachments or rep.metadata:
        print(f"attachments: {', '.join(rep.attachments) or '-'}; metadata: {', '.join(rep.metadata) or '-'}")
    return 0 if rep.ok else 1


def cmd_recover(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.doctor import recover  # noqa: PLC0415

    rep = recover(args.input, args.output)
    if args.json:
        print(to_json(rep.to_dict()))
        return 0
    rows = [
        {
            "topic": t,
            "saved": n,
            "lost": "unknown" if rep.lost.get(t) is None else rep.lost[t],
            "duplicates dropped": rep.duplicates.get(t, 0),
        }
        for t, n in rep.saved.items()
    ]
    print(f"recovered {rep.total_saved} messages from {rep.source} into {rep.output}")
    print(table(rows))
    if rep.skipped:
        print("skipped byte ranges: " + ", ".join(f"{a}..{b}" for a, b in rep.skipped))
    print(f"attachments kept: {', '.join(rep.attachments) or '-'}; metadata kept: {', '.join(rep.metadata) or '-'}")
    for note in rep.notes:
        print(f"note: {note}")
    return 0


def register(sub: Any, parents: Parents) -> None:
    common = parents.plain()
    p = sub.add_parser("config", help="the effective configuration", parents=common)
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser("show", help="print every value in force (paper defaults plus --config)", parents=common)
    json_flag(q)
    q.set_defaults(func=cmd_config_show)

    p = sub.add_parser("expert", help="the expert controller of Table I", parents=common)
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "classify",
        help="classify five fused group ranges into a Table I condition",
        description="Classify five group ranges A..E (metres, 'inf' for no echo) into condition 0..15.",
        parents=common,
    )
    q.add_argument("ranges", nargs=5, type=metres, metavar="R", help="ranges of groups A B C D E in metres")
    json_flag(q)
    q.set_defaults(func=cmd_expert_classify)

    p = sub.add_parser("stability", help="the stability index (Eq. 5, Table II)", parents=common)
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser("limits", help="print the Table II limits and the critical DSE", parents=common)
    json_flag(q)
    q.set_defaults(func=cmd_stability_limits)

    p = sub.add_parser("doctor", help="validate an MCAP file (exit 0 only when sound)", parents=common)
    p.add_argument(
        "file", metavar="FILE.mcap", help="the MCAP file to check (or a run on a URI: the object itself is read)"
    )
    json_flag(p, "print the full report as JSON")
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("recover", help="salvage a truncated or corrupt MCAP file into a new one", parents=common)
    p.add_argument("input", metavar="IN", help="the damaged MCAP file (read only)")
    p.add_argument("output", metavar="OUT", help="where the recovered MCAP goes (must differ from IN)")
    json_flag(p, "print the recovery report as JSON")
    p.set_defaults(func=cmd_recover)
