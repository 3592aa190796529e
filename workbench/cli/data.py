"""``dataset export``, ``report`` and ``campaign pull``: what a campaign becomes."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from workbench.cli.options import Parents, at_least, json_flag
from workbench.core.config import Config
from workbench.core.errors import WorkbenchError
from workbench.core.text import table, to_json

EXAMPLES: dict[str, tuple[str, ...]] = {
    "dataset export": (
        "workbench dataset export --campaign camp --name v1",
        "workbench dataset export --campaign camp --name v1 --window 10 --rate 20 --format lerobot",
        "workbench dataset export --campaign camp --name w40x --window 40 --extras since_echo_s,turned_since_echo_rad",
        "workbench dataset export --campaign field --name tb3 --spec examples/datasets/turtlebot3.toml --format lerobot",
        "workbench dataset export --campaign field --name quick --observe /odom:twist.twist.linear.x,/imu:angular_velocity.z "
        "--act /cmd_vel:twist.linear.x,/cmd_vel:twist.angular.z --rate 10 --split-by episode --episode-s 10",
    ),
    "report": ("workbench report --campaign camp",),
    "campaign pull": ("workbench campaign pull file:///mnt/shared/camp camp",),
    "campaign compact": ("workbench campaign compact s3://bucket/camp",),
}


def cmd_dataset_export(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.dataset import export, read_info  # noqa: PLC0415
    from workbench.core.catalog import staged  # noqa: PLC0415

    spec: Any = args.spec
    if args.observe or args.act:
        from analysis.dataspec import flag_spec  # noqa: PLC0415

        if args.spec:
            raise WorkbenchError("--observe/--act build a spec: give them or --spec, not both")
        observe, act = ([x for x in (v or "").split(",") if x.strip()] for v in (args.observe, args.act))
        spec = flag_spec(observe, act, args.rate, args.split_by, args.episode_s or 0.0)
    with staged(args.campaign, progress=not args.json) as st:  # a URI campaign: through its copy
        out = export(
            st.local,
            args.name,
            window=args.window,
            rate_hz=args.rate,
            seed=args.seed,
            fmt=args.format,
            progress=not args.json,
            extras=tuple(e for e in (args.extras or "").split(",") if e),
            spec=spec,
        )
        info, episodes = read_info(out), episode_rows(out)
    if args.json:
        print(
            to_json(
                {
                    "dataset": str(out),
                    **({"uri": st.url(out)} if st.uri else {}),
                    **{k: v for k, v in info.items() if k != "columns"},
                    "episode_table": episodes,
                }
            )
        )
        return 0
    if st.uri:
        print(f"written to {st.url(out)} (through its copy here)")
    ep = info["episodes"]
    kind = "real" if not ep["synthetic"] else "synthetic" if not ep["real"] else "real and synthetic"
    print(
        f"data set {out} (spec {info['spec']['name']}): {ep['total']} {kind} episodes of {len(info['sources'])} runs, "
        f"window {info['window']} steps at {info['rate_hz']:g} Hz"
    )
    miss = info["missing"]
    if miss["masked"] or miss["dropped"] or any(miss["steps"].values()):
        per = ", ".join(f"{k} {v}" for k, v in miss["steps"].items() if v)
        print(f"steps without a sample: {per or 'none'}; {miss['masked']} masked, {miss['dropped']} dropped")
    reasons: dict[str, list[str]] = {}
    for run, why in info["not_used"].items():
        reasons.setdefault(why, []).append(run)
    for why, names in reasons.items():
        more = f" and {len(names) - 2} more" if len(names) > 2 else ""
        print(f"not used: {', '.join(names[:2])}{more}: {why}")
    unit = "episodes" if "episode_id" in info["columns"] else "runs"
    rows = [
        {
            "set": k,
            **{f"{s} {unit}": len(v["runs"][s]) for s in ("train", "val", "test")},
            **{f"{s} windows": v["windows"][s] for s in ("train", "val", "test")},
        }
        for k, v in info["sets"].items()
    ]
    print(table(rows))
    print(f"columns, units and files: {out / 'info.json'}; data card: {out / 'README.md'}")
    if "lerobot" in info["files"]:
        print(f"LeRobot v3.0 data set: {out / 'lerobot'}")
    return 0


def episode_rows(folder: Any) -> list[dict[str, Any]]:
    """The episodes of a data set as rows: id, split, steps, start (s from its run's first
    episode), length, steps masked and dropped, real or synthetic."""
    import polars as pl  # noqa: PLC0415

    eps = pl.read_parquet(folder / "episodes.parquet")
    first = eps.group_by("run_id").agg(pl.col("start_ns").min().alias("t0"))
    eps = eps.join(first, on="run_id", how="left", maintain_order="left")
    return [
        {
            "episode": r["episode_id"],
            "split": r["split"],
            "steps": r["steps"],
            "from_s": round((r["start_ns"] - r["t0"]) / 1e9, 2),
            "length_s": round((r["end_ns"] - r["start_ns"]) / 1e9, 2),
            "masked": r["masked_steps"],
            "dropped": r["dropped_steps"],
            "real": not r["synthetic"],
        }
        for r in eps.iter_rows(named=True)
    ]


def cmd_report(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.report import report_summary, write_report  # noqa: PLC0415
    from workbench.core.catalog import staged  # noqa: PLC0415

    with staged(args.campaign) as st:  # a URI campaign: through its copy, the report uploaded
        out = report_summary(write_report(st.local, cfg, args.name))
    if st.uri and not args.json:
        print(f"written to {st.url(Path(out.report_md).parent)}")
    if args.json:
        print(to_json(out))
    else:
        print(f"wrote {out.report_md} and {out.report_html} ({len(out.figures)} figures)")
    return 0


def cmd_campaign_pull(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.catalog import pull  # noqa: PLC0415

    res = pull(args.uri, args.dest, progress=not args.json)
    if args.json:
        print(to_json(res))
        return 1 if res.problems else 0
    print(f"{res.uri} -> {res.dest}: {res.copied} runs copied ({res.bytes / 1e6:.1f} MB), {res.kept} already there")
    for p in res.problems:
        print(f"not copied: {p.run_id}: {p.reason}")
    return 1 if res.problems else 0


def cmd_campaign_compact(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.catalog import compact  # noqa: PLC0415

    res = compact(args.uri)
    if args.json:
        print(to_json(res))
    elif res.into is None or not res.merged:
        print(f"{res.uri}: {res.rows} catalogue rows in one object already; nothing to compact")
    else:
        print(f"{res.uri}: {res.merged} catalogue objects ({res.rows} rows) merged into {res.into}")
    return 0


def register(sub: Any, parents: Parents) -> None:
    common = parents.plain()
    p = sub.add_parser("dataset", help="training data sets from a campaign", parents=common)
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "export",
        help="observations and actions of any campaign's runs as a data set spec says (default: the paper's 12 "
        "inputs and the expert's track speeds of simulated runs)",
        parents=common,
    )
    q.add_argument(
        "--campaign",
        required=True,
        metavar="DIR|URI",
        help="a campaign (simulated or ingested runs; a URI is written through a checked copy)",
    )
    q.add_argument("--name", required=True, help="the data set's folder name under CAMPAIGN/datasets/")
    q.add_argument("--window", type=at_least(1), default=10, metavar="T", help="steps per window (default 10)")
    q.add_argument(
        "--spec",
        metavar="FILE.toml",
        help="the data set spec: observations, actions, rate, alignment, episodes, splits (default: the shipped "
        "expert spec, analysis/specs/expert.toml; examples for real logs in examples/datasets/)",
    )
    q.add_argument(
        "--observe",
        metavar="TOPIC:FIELD,...",
        help="the common case without a spec file: observations, each TOPIC:FIELD (an element: FIELD[0]) or a "
        "derived quantity (attitude.roll, alpha.z, dse, ...), held onto the grid",
    )
    q.add_argument("--act", metavar="TOPIC:FIELD,...", help="with --observe: the actions (say /cmd_vel:twist.linear.x)")
    q.add_argument(
        "--split-by",
        default="run",
        choices=("run", "episode", "day", "vehicle"),
        help="with --observe: what the train/val/test split keeps together (default run)",
    )
    q.add_argument("--episode-s", type=float, metavar="S", help="with --observe: cut runs into episodes of S seconds")
    q.add_argument("--rate", type=float, default=None, metavar="HZ", help="control grid rate (default: the spec's)")
    q.add_argument("--seed", type=at_least(0), default=0, help="seed of the train/val/test split (default 0)")
    q.add_argument(
        "--extras",
        metavar="NAME,...",
        help="inputs beyond the paper's 12: since_echo_s (time since a group last read within L_T) and "
        "turned_since_echo_rad (heading change since then), the history Algorithm I acts on (default: none)",
    )
    q.add_argument(
        "--format",
        default="native",
        choices=("native", "lerobot"),
        help="native (parquet, info.json, episodes.parquet, data card; default), or lerobot: the same plus a "
        "LeRobot v3.0 data set in DIR/lerobot/",
    )
    json_flag(q)
    q.set_defaults(func=cmd_dataset_export)

    p = sub.add_parser("campaign", help="campaigns on a URI (a shared mount, s3://, gs://)", parents=common)
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "pull",
        help="copy a URI campaign into a local folder, every run checked against its catalogue digest",
        description="'sim sweep --campaign URI' lets the workers write the runs to a URI every node reaches; "
        "the other tools read a local campaign: pull copies the runs and the catalogue (again: only what is "
        "new or changed), and names what it could not copy.",
        parents=common,
    )
    q.add_argument("uri", help="the campaign, say file:///mnt/shared/camp or s3://bucket/camp")
    q.add_argument("dest", help="a local folder (created if missing)")
    json_flag(q)
    q.set_defaults(func=cmd_campaign_pull)
    q = psub.add_parser(
        "compact",
        help="merge a URI campaign's catalogue objects (catalog.d/) into one, without a lock",
        description="Every write to a URI campaign's catalogue is an object of its own (catalog.d/), so that "
        "writers at once lose no row; a long sweep leaves one per 100 runs. compact merges them into one "
        "object and removes the merged ones; a sweep, an ingest or another compact may run meanwhile.",
        parents=common,
    )
    q.add_argument("uri", help="the campaign, say file:///mnt/shared/camp or s3://bucket/camp")
    json_flag(q)
    q.set_defaults(func=cmd_campaign_compact)

    p = sub.add_parser("report", help="report.md and a self-contained report.html with figures", parents=common)
    p.add_argument(
        "--campaign", required=True, metavar="DIR|URI", help="the campaign to report on (a URI: the report goes to it)"
    )
    p.add_argument("--name", default="report", help="CAMPAIGN/reports/NAME/ (default report)")
    json_flag(p)
    p.set_defaults(func=cmd_report)
