"""What ``workbench live`` prints: the sinks it opens, and the report at the end."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from workbench.core.config import Config
from workbench.core.text import table, to_json
from workbench.live.session import run_live
from workbench.live.sinks import FoxgloveSink, RerunSink
from workbench.live.sources import LiveError


def live_main(args: argparse.Namespace, cfg: Config) -> int:
    sinks: list[Any] = []
    try:
        if args.view:
            mode, url = args.view[0], (args.view[1] if len(args.view) > 1 else None)
            sink = RerunSink(mode, args.out, url, args.bind, args.port, args.grpc_port, cfg)
            sinks.append(sink)
            if mode == "serve":
                print(f"live view: open {sink.url}", flush=True)
        if args.foxglove:
            fox = FoxgloveSink(args.bind, args.foxglove_port)
            sinks.append(fox)
            print(f"Foxglove: open connection {fox.url}", flush=True)
    except LiveError:
        for s in sinks:
            s.close()
        raise
    rep = run_live(args.source, args.out, cfg, duration_s=args.duration, sinks=sinks, status=not args.quiet)
    if args.json:
        print(to_json(rep))
        return 0
    print(file=sys.stderr)
    rows = [
        {
            "topic": t,
            "written": n,
        }
        for t, n in sorted(rep["written"].items())
    ]
    print(f"{rep['output']}: {rep['source']}, {rep['seconds']:.1f} s, stopped by {rep['stopped_by']}")
    print(table(rows))
    q = {k: sum(v.values()) for k, v in rep["quarantined"].items()}
    if q:
        print("quarantined: " + ", ".join(f"{k} {n}" for k, n in q.items()))
    if rep["not_mapped"]:
        print("not mapped (not written): " + ", ".join(f"{k} {n}" for k, n in rep["not_mapped"].items()))
    c = rep["clock"]
    print(
        f"clock offset {c['offset_s'] if c['offset_s'] is not None else '-'} s, restarts {c['restarts']}; "
        f"DSE max {rep['stability']['dse_max']:.2f}, alarms {rep['stability']['alarms_raised']}"
    )
    return 0
