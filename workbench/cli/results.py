"""``workbench results run|render|check``: the flags beside their handlers (see workbench/results.py)."""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from workbench import results
from workbench.cli.options import Parents
from workbench.core.config import Config


def cmd_run(args: argparse.Namespace, cfg: Config) -> int:
    names = results.spec_names() if args.name == "all" else [args.name]
    for name in names:
        path = results.run(
            name,
            args.work,
            workers=args.workers,
            executor=args.executor,
            address=args.address,
            fresh=args.fresh,
            progress=not args.json,
        )
        meta = json.loads(path.read_text())["meta"]
        if args.json:
            print(json.dumps({"name": name, "json": str(path), **meta}))
        else:
            print(f"{name}: {path} (fingerprint {meta['fingerprint']}, {meta['wall_s']:.0f} s)")
    if not args.no_render:
        for p in results.render(names):
            if not args.json:
                print(f"rendered {p}")
    return 0


def cmd_render(args: argparse.Namespace, cfg: Config) -> int:
    for p in results.render(args.names or None):
        print(f"rendered {p}")
    return 0


def cmd_check(args: argparse.Namespace, cfg: Config) -> int:
    rep = results.check()
    if args.json:
        print(json.dumps(rep.to_json(), indent=1))
        return 0 if rep.ok else 1
    for f in rep.problems:
        print(f"{f.document}: {f.problem}")
    for f in rep.notes:
        print(f"note: {f.document}: {f.problem}")
    verdict = "OK" if rep.ok else f"{len(rep.problems)} problem(s)"
    print(f"results: {verdict}; {len(rep.current)} current, {len(rep.historical)} historical")
    return 0 if rep.ok else 1


def cmd_equivalence(args: argparse.Namespace, cfg: Config) -> int:
    res = results.record_equivalence(args.workers, progress=not args.json, at=args.at)
    if args.json:
        print(json.dumps(res.to_json(), indent=1))
        return 0
    same = f"; the same runs as fingerprint(s) {', '.join(res.same_as)}" if res.same_as else ""
    print(
        f"simulator fingerprint {res.fingerprint}: behaviour digest {res.digest} over {res.runs} runs "
        f"({res.wall_s:.0f} s){same}; recorded in {results.EQUIVALENCE.relative_to(results.ROOT)}"
    )
    return 0


EXAMPLES: dict[str, tuple[str, ...]] = {
    "results run": (
        "workbench results run expert-paper-500",
        "workbench results run all --executor ray --address auto",
    ),
    "results render": ("workbench results render", "workbench results render closed-loop-test"),
    "results check": ("workbench results check", "workbench results check --json"),
    "results equivalence": (
        "workbench results equivalence",
        "workbench results equivalence --at 8bb6487   # the code a document was made with",
    ),
}


def register(sub: Any, parents: Parents) -> None:
    common = parents.common
    p = sub.add_parser(
        "results",
        help="the documents of docs/results/: run their specs, render them, check they are current",
        description=results.__doc__.split("\n\n")[0] if results.__doc__ else None,
        parents=[common],
    )
    rsub = p.add_subparsers(dest="results_command", metavar="ACTION", required=True)
    q = rsub.add_parser(
        "run",
        help="run a spec's commands (resumable) and write docs/results/NAME.json, then render",
        parents=[common],
    )
    q.add_argument(
        "name", metavar="NAME", help=f"a spec of docs/results/specs/ ({', '.join(results.spec_names())}), or all"
    )
    q.add_argument("--work", default="results_work", metavar="DIR", help="where the runs go (default results_work/)")
    q.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N", help="parallel workers per step")
    q.add_argument("--executor", default="local", choices=["local", "ray"], help="process pool (default) or Ray")
    q.add_argument("--address", default=None, help="Ray cluster address")
    q.add_argument("--fresh", action="store_true", help="run every step again, even one already done")
    q.add_argument("--no-render", action="store_true", help="write the JSON only")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_run)
    q = rsub.add_parser(
        "render", help="write the documents (and the README's results block) from their JSON", parents=[common]
    )
    q.add_argument("names", nargs="*", metavar="NAME", help="default: every spec")
    q.set_defaults(func=cmd_render)
    q = rsub.add_parser(
        "check",
        help="exit 1 when a document is not current (fingerprint, render) and not marked historical",
        parents=[common],
    )
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_check)
    q = rsub.add_parser(
        "equivalence",
        help="digest what today's simulator writes on a fixed set of runs and record it with today's fingerprint",
        description="After a change to the simulator's code that should change no run (a refactor): run the fixed "
        "set of workbench/behaviour.py and record its digest under today's fingerprint in "
        "docs/results/equivalence.json. Documents made with a fingerprint of the same digest stay current.",
        parents=[common],
    )
    q.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N", help="runs in parallel")
    q.add_argument(
        "--at",
        metavar="COMMIT",
        help="the simulator at this commit instead of today's (a document's commit, from its header): the same "
        "fixed runs on that code, in a temporary git worktree",
    )
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_equivalence)
