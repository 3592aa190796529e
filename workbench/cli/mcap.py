"""``workbench mcap info|filter|merge|split|cat``: the flags beside their handlers
(workbench/core/mcaptools.py does the work)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from workbench.cli.options import Parents
from workbench.core import mcaptools as mt
from workbench.core.config import Config
from workbench.core.text import table


def _seconds_ns(value: str) -> int:
    try:
        s = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number of seconds") from None
    return round(s * 1e9)


def _shift(value: str) -> tuple[str, int]:
    path, sep, secs = value.rpartition("=")
    if not sep or not path:
        raise argparse.ArgumentTypeError(f"{value!r}: give FILE=SECONDS (a shift added to that file's times)")
    return path, _seconds_ns(secs)


def _selection(args: argparse.Namespace, paths: list[str]) -> mt.Selection:
    start, end = args.start_ns, args.end_ns
    if args.from_s is not None or args.to_s is not None:
        first_ns = mt.first_time(paths)  # --from/--to count from the first message (the files' index)
        if args.from_s is not None:
            start = first_ns + args.from_s
        if args.to_s is not None:
            end = first_ns + args.to_s
    if start is not None and end is not None and end <= start:
        raise mt.McapToolError("the time range is empty: the end must come after the start")
    return mt.Selection(tuple(args.topic or ()), args.regex, start, end)


def _report(rep: mt.ToolReport, as_json: bool, verb: str) -> int:
    if as_json:
        print(json.dumps(rep.to_json(), indent=1))
        return 0
    outs = rep.outputs[0] if len(rep.outputs) == 1 else f"{len(rep.outputs)} files ({rep.outputs[0]} ...)"
    print(
        f"{verb} {rep.messages:,} messages -> {outs}: {rep.chunks} chunks, {rep.attachments} attachments, "
        f"{rep.metadata} metadata records"
    )
    print(table([{"topic": t, "messages": n} for t, n in sorted(rep.per_topic.items())]))
    for n in rep.notes:
        print(f"note: {n}")
    return 0


def cmd_info(args: argparse.Namespace, cfg: Config) -> int:
    infos = [mt.info(p) for p in args.files]
    if args.json:
        print(json.dumps([i.to_json() for i in infos] if len(infos) > 1 else infos[0].to_json(), indent=1))
        return 0
    for i in infos:
        dur = (i.end_ns - i.start_ns) / 1e9
        print(
            f"{i.path}: {i.size / 1e6:.1f} MB, {i.messages:,} messages, {dur:.3f} s "
            f"({i.start_ns} .. {i.end_ns} ns), {i.chunks} chunks ({', '.join(i.compression) or 'none'}), "
            f"{len(i.attachments)} attachments, {len(i.metadata)} metadata records"
        )
        rows: list[dict[str, Any]] = [
            {
                "topic": t.topic,
                "type": t.msgtype,
                "messages": t.count,
                "rate Hz": "-" if t.rate_hz is None else round(t.rate_hz, 2),
                "first s": round((t.first_ns - i.start_ns) / 1e9, 3),
                "last s": round((t.last_ns - i.start_ns) / 1e9, 3),
                "MB": round(t.bytes / 1e6, 3),
            }
            for t in i.topics
        ]
        print(table(rows))
    return 0


def cmd_filter(args: argparse.Namespace, cfg: Config) -> int:
    sel = _selection(args, [args.file])
    return _report(mt.filter_file(args.file, args.out, sel, compression=args.compression), args.json, "kept")


def cmd_merge(args: argparse.Namespace, cfg: Config) -> int:
    shifts = dict(args.shift or [])
    unknown = set(shifts) - set(args.files)
    if unknown:
        raise mt.McapToolError(f"--shift names {', '.join(sorted(unknown))}, which is not among the files to merge")
    sel = _selection(args, args.files)
    rep = mt.merge(
        args.files,
        args.out,
        shifts_ns=[shifts.get(f, 0) for f in args.files],
        selection=sel,
        compression=args.compression,
    )
    return _report(rep, args.json, f"merged {len(args.files)} files:")


def cmd_split(args: argparse.Namespace, cfg: Config) -> int:
    rep = mt.split(
        args.file,
        args.out_dir,
        every_s=args.every,
        max_bytes=None if args.max_mb is None else int(args.max_mb * 1e6),
        compression=args.compression,
    )
    return _report(rep, args.json, "split")


def cmd_cat(args: argparse.Namespace, cfg: Config) -> int:
    sel = _selection(args, [args.file])
    if args.format == "parquet":
        if not args.out or len(sel.topics) != 1 or args.regex:
            raise mt.McapToolError(
                "--format parquet writes one topic to a file: give one --topic and --out FILE.parquet"
            )
        rows = mt.to_parquet(args.file, sel.topics[0], args.out, sel)
        print(f"wrote {rows:,} rows of {sel.topics[0]} -> {args.out}", file=sys.stderr)
        return 0
    if args.out:
        tmp = Path(args.out).with_name(f".{Path(args.out).name}.tmp")
        try:
            with open(tmp, "w", newline="") as f:
                n = mt.cat(args.file, f, sel, args.format)
            tmp.replace(args.out)
        finally:
            tmp.unlink(missing_ok=True)
        print(f"wrote {n:,} messages -> {args.out}", file=sys.stderr)
        return 0
    mt.cat(args.file, sys.stdout, sel, args.format)
    return 0


def _select_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--topic", action="append", metavar="NAME", help="a topic to keep (repeat for more; default: all)")
    q.add_argument("--regex", metavar="RE", help="keep the topics this regular expression finds")
    q.add_argument(
        "--from", dest="from_s", type=_seconds_ns, metavar="S", help="from S seconds after the first message"
    )
    q.add_argument("--to", dest="to_s", type=_seconds_ns, metavar="S", help="up to (not including) S seconds after it")
    q.add_argument("--start-ns", type=int, metavar="NS", help="from this log time (integer ns)")
    q.add_argument("--end-ns", type=int, metavar="NS", help="up to (not including) this log time (integer ns)")


EXAMPLES: dict[str, tuple[str, ...]] = {
    "mcap info": ("workbench mcap info run.mcap", "workbench mcap info a.mcap b.mcap --json"),
    "mcap filter": (
        "workbench mcap filter run.mcap -o imu.mcap --topic /imu",
        "workbench mcap filter run.mcap -o part.mcap --regex '^/sonar' --from 10 --to 20",
    ),
    "mcap merge": (
        "workbench mcap merge rec_0.mcap rec_1.mcap rec_2.mcap -o rec.mcap",
        "workbench mcap merge robot.mcap logger.mcap -o both.mcap --shift logger.mcap=-42.5",
    ),
    "mcap split": (
        "workbench mcap split run.mcap --out-dir pieces --every 60",
        "workbench mcap split run.mcap --out-dir pieces --max-mb 100",
    ),
    "mcap cat": (
        "workbench mcap cat run.mcap --topic /imu --to 1 | head",
        "workbench mcap cat run.mcap --topic /odom --format csv -o odom.csv",
        "workbench mcap cat run.mcap --topic /imu --format parquet -o imu.parquet",
    ),
}


def register(sub: Any, parents: Parents) -> None:
    common = parents.common
    p = sub.add_parser(
        "mcap",
        help="MCAP files as they are: info, filter, merge, split, cat (any valid MCAP, streaming)",
        description=(mt.__doc__ or "").split("\n\n")[0],
        parents=[common],
    )
    msub = p.add_subparsers(dest="mcap_command", metavar="ACTION", required=True)
    q = msub.add_parser("info", help="topics, counts, rates, time range, size per topic", parents=[common])
    q.add_argument("files", nargs="+", metavar="FILE.mcap", help="MCAP files")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_info)

    q = msub.add_parser("filter", help="topics by name or regex and a time range, to a new file", parents=[common])
    q.add_argument("file", metavar="IN.mcap", help="the file to filter")
    q.add_argument("-o", "--out", required=True, metavar="OUT.mcap", help="the new file")
    _select_args(q)
    q.add_argument("--compression", default="zstd", choices=["zstd", "lz4", ""], help="of rewritten chunks")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_filter)

    q = msub.add_parser(
        "merge",
        help="several files into one in log-time order (schemas and channels once, attachments and metadata kept)",
        parents=[common],
    )
    q.add_argument("files", nargs="+", metavar="IN.mcap", help="the files to merge (any order)")
    q.add_argument("-o", "--out", required=True, metavar="OUT.mcap", help="the merged file")
    q.add_argument(
        "--shift",
        action="append",
        type=_shift,
        metavar="FILE=SECONDS",
        help="add SECONDS to every time of FILE (repeat per file)",
    )
    _select_args(q)
    q.add_argument("--compression", default="zstd", choices=["zstd", "lz4", ""], help="of rewritten chunks")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_merge)

    q = msub.add_parser("split", help="a file cut by time or by size (OUT_DIR/<name>_<k>.mcap)", parents=[common])
    q.add_argument("file", metavar="IN.mcap", help="the file to split")
    q.add_argument("--out-dir", required=True, metavar="DIR", help="where the pieces go")
    how = q.add_mutually_exclusive_group(required=True)
    how.add_argument("--every", type=float, metavar="S", help="a new piece every S seconds of log time")
    how.add_argument("--max-mb", type=float, metavar="MB", help="a new piece when one reaches MB of messages")
    q.add_argument("--compression", default="zstd", choices=["zstd", "lz4", ""], help="of the pieces' chunks")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_split)

    q = msub.add_parser(
        "cat",
        help="messages as ndjson or CSV (flat field names, integer-ns times), or one topic to Parquet",
        parents=[common],
    )
    q.add_argument("file", metavar="IN.mcap", help="the file to print")
    _select_args(q)
    q.add_argument("--format", default="ndjson", choices=["ndjson", "csv", "parquet"], help="default ndjson")
    q.add_argument("-o", "--out", metavar="FILE", help="write here (default: standard output; parquet needs it)")
    q.set_defaults(func=cmd_cat)
