"""The ``workbench`` command: parses arguments, calls the Python API, prints tables or JSON.

One module per command group (``basics``, ``sim``, ``ingest``, ``analyze``, ``twin``, ``data``,
``model``, ``evaluate``, ``view``, ``mcap``, ``results``), each registering its flags beside its
handlers; the options several commands share are defined once in ``options``. Expected failures
(bad input, damaged files) are ``WorkbenchError``s: one line on stderr, exit code 2, no
traceback; an error about one parameter is shown with its flag. Logic lives in the packages.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Sequence

from workbench import __version__
from workbench.cli import analyze, basics, data, evaluate, ingest, mcap, model, results, sim, twin, view
from workbench.cli.options import ExamplesHelp, Parents, Parser
from workbench.core.config import load_config, vehicle_config
from workbench.core.errors import WorkbenchError
from workbench.core.records import Limits, limits_in_force

# in the order `workbench --help` lists them
GROUPS = (basics, sim, ingest, analyze, twin, data, model, evaluate, view, mcap, results)
EXAMPLES: dict[str, tuple[str, ...]] = {k: v for g in GROUPS for k, v in g.EXAMPLES.items()}


def _add_examples(parser: argparse.ArgumentParser, path: str = "") -> None:
    """Give every command its examples block (and keep the line breaks of descriptions)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                key = f"{path} {name}".strip()
                if key in EXAMPLES:
                    sub.formatter_class = ExamplesHelp
                    sub.epilog = "examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES[key])
                _add_examples(sub, key)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="workbench",
        description="Tracked-vehicle stability workbench: simulate, log, check and analyse stable obstacle avoidance.",
        epilog="Every command takes --config FILE; 'workbench COMMAND --help' explains each one.",
    )
    parser.add_argument(
        "--config", metavar="FILE", default=None, help="TOML file overriding the paper's values (see 'config show')"
    )
    parser.add_argument("--version", action="version", version=f"workbench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    parents = Parents.make()
    for group in GROUPS:
        group.register(sub, parents)
    _add_examples(parser)
    return parser


def reference() -> str:
    """docs/cli.md: every command's --help, in the parser's order (a test keeps the file current)."""
    os.environ["COLUMNS"] = "100"  # the same wrapping wherever it is made
    lines = [
        "# Command reference",
        "",
        "Every command's `--help`, generated from the parser: `python -m workbench.cli --reference > docs/cli.md`",
        f"(`tests/apps/test_cli.py` fails when this file is not what the parser says; made with Python "
        f"{sys.version_info.major}.{sys.version_info.minor}, whose argparse wraps it so).",
        "",
    ]

    def walk(parser: argparse.ArgumentParser, path: str) -> None:
        lines.extend([f"## `{path}`", "", "```text", parser.format_help().rstrip(), "```", ""])
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, f"{path} {name}")

    walk(build_parser(), "workbench")
    return "\n".join(lines).rstrip() + "\n"


def _flag(err: WorkbenchError) -> str:
    """An error about a parameter, with the parameter shown as its flag."""
    return err.shown_as("--" + err.param.replace("_", "-")) if err.param else str(err)


MMAP_THRESHOLD_BYTES = 1024 * 1024


def _return_freed_buffers() -> None:
    """Have glibc serve buffers of 1 MiB and more by mmap, so that memory freed is given back.

    glibc raises its mmap threshold each time a mapped buffer is freed (up to 32 MiB), after
    which a long log's chunk and batch buffers come from its heaps and stay resident once freed:
    reading an hour of 1 kHz /imu peaked at 0.90 GB of RSS for 0.53 GB in use, 0.65-0.69 GB with
    a fixed threshold, at the same speed (docs/decisions.md item 42). Elsewhere (another C
    library) nothing changes."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes  # noqa: PLC0415 - only here

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, MMAP_THRESHOLD_BYTES)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        return


def main(argv: Sequence[str] | None = None) -> int:
    _return_freed_buffers()
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops every command, also one started where SIGINT was ignored (a shell's
        # background job, a service manager): Python then installs no handler of its own
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if list(argv if argv is not None else sys.argv[1:]) == ["--reference"]:
        sys.stdout.write(reference())
        return 0
    args = build_parser().parse_args(argv)
    try:
        cfg = load_config(args.config, vehicle_config(getattr(args, "vehicle", None)))
        lf = cfg.logfile
        # [logfile]: the bounds every MCAP read of this command keeps
        with limits_in_force(Limits.of(lf.max_chunk_mib, lf.max_ratio, lf.floor_mib, lf.max_memory_mib)):
            return int(args.func(args, cfg))
    except WorkbenchError as err:
        print(f"workbench: error: {_flag(err)}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("workbench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as err:  # a missing file, a full disk, a folder we may not write: one line, no traceback
        where = f"{err.filename}: " if err.filename else ""
        print(f"workbench: error: {where}{err.strerror or err} (check the path and its permissions)", file=sys.stderr)
        return 2


__all__ = ["EXAMPLES", "build_parser", "main", "reference"]
