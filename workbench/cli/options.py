"""What every command group of the ``workbench`` command shares: the parser class, argument
types, the options several commands take (defined once here), and the shape of a group.

A group module (``workbench/cli/sim.py`` ...) has ``EXAMPLES`` (command -> example lines, shown
at the end of its ``--help``) and ``register(sub, parents)``, which adds its commands with their
flags beside the handlers. A handler parses, calls one API function and prints.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from workbench.core.config import Config
from workbench.core.errors import WorkbenchError

Handler = Callable[[argparse.Namespace, Config], int]


class Parser(argparse.ArgumentParser):
    """argparse, with a usage error on one line that says where the help is."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class ExamplesHelp(argparse.HelpFormatter):
    """Wraps descriptions as argparse does, keeps an examples block line by line."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith("examples:"):
            return "".join(indent + line + "\n" for line in text.splitlines()).rstrip("\n")
        return super()._fill_text(text, width, indent)


@dataclass(frozen=True)
class Parents:
    """The parent parsers a command inherits: ``common`` (``--config``, accepted after the
    command too) and ``vehicle`` (``--vehicle`` on the commands that simulate or fit)."""

    common: argparse.ArgumentParser
    vehicle: argparse.ArgumentParser

    @classmethod
    def make(cls) -> Parents:
        common = Parser(add_help=False)
        # default=SUPPRESS: a sub-parser must not reset a --config given before the command
        common.add_argument(
            "--config", metavar="FILE", default=argparse.SUPPRESS, help="TOML file overriding the paper's values"
        )
        vehicle = Parser(add_help=False)
        vehicle.add_argument(
            "--vehicle",
            metavar="NAME|FILE",
            default=None,
            help="the vehicle: a shipped description (paper-tracked, the default; turtlebot3-burger) or a TOML file "
            "such as one 'twin fit' wrote",
        )
        return cls(common, vehicle)

    def plain(self) -> list[argparse.ArgumentParser]:
        return [self.common]

    def simulating(self) -> list[argparse.ArgumentParser]:
        return [self.common, self.vehicle]


# ------------------------------------------------------------------------------ argument types


def at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low`` (argparse names the flag in its error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def metres(text: str) -> float:
    """An argparse type: a range in metres, ``inf`` (or ``-``, ``none``) for no echo."""
    t = text.strip().lower()
    if t in ("inf", "+inf", "none", "-"):
        return math.inf
    try:
        value = float(t)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"not a range in metres: {text!r} (use a number or 'inf')") from err
    if math.isnan(value) or value < 0:
        raise argparse.ArgumentTypeError(f"a range must be a non-negative number of metres, got {text!r}")
    return value


# ------------------------------------------------------------------------------ shared options


def json_flag(q: argparse.ArgumentParser, text: str = "print JSON") -> None:
    q.add_argument("--json", action="store_true", help=text)


def cluster(q: argparse.ArgumentParser, address_note: str = "") -> None:
    """--executor and --address: a local process pool, or a Ray cluster."""
    q.add_argument(
        "--executor", default="local", choices=("local", "ray"), help="process pool (default) or a Ray cluster"
    )
    q.add_argument(
        "--address",
        default=None,
        help="Ray cluster address to join (default: start a local Ray)" + (f"; {address_note}" if address_note else ""),
    )


def workers(q: argparse.ArgumentParser, default: int | None, what: str) -> None:
    """--workers N; ``default`` None means every core."""
    shown = "all cores" if default is None else str(default)
    q.add_argument(
        "--workers",
        type=at_least(1),
        default=default if default is not None else (os.cpu_count() or 1),
        metavar="N",
        help=f"{what} in parallel (default {shown})",
    )


def backend(q: argparse.ArgumentParser, default: str = "physics", text: str | None = None) -> None:
    q.add_argument(
        "--backend",
        default=default,
        choices=("physics", "kinematic") if default == "physics" else ("kinematic", "physics"),
        help=text
        or f"simulator backend: physics (pybullet on soil) or kinematic (fast, no soil forces; default {default})",
    )


def slope_class(q: argparse.ArgumentParser) -> None:
    q.add_argument("--slope-class", default="pooled", choices=("updown", "cross", "pooled"), help="default pooled")


def viewer(q: argparse.ArgumentParser, bind_when: str, when: str) -> None:
    """--bind, --port and --grpc-port of a served web viewer (viz/serve.py's defaults)."""
    q.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDR",
        help=f"{bind_when}: address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)",
    )
    q.add_argument("--port", type=int, default=9090, metavar="N", help=f"{when}: web viewer port (default 9090)")
    q.add_argument(
        "--grpc-port",
        type=int,
        default=9876,
        metavar="N",
        help=f"{when}: port of the data server the viewer reads (default 9876)",
    )


def dataset(q: argparse.ArgumentParser) -> None:
    q.add_argument("--dataset", required=True, metavar="DIR", help="a folder written by 'dataset export'")


def training(q: argparse.ArgumentParser) -> None:
    """The training options of train, tune and evaluate table-v (the paper's values by default)."""
    q.add_argument("--epochs", type=at_least(1), default=2000, metavar="N", help="at most N epochs (paper: 2000)")
    q.add_argument("--lr", type=float, default=0.005, help="Adam's initial learning rate (paper: 0.005)")
    q.add_argument("--batch", type=at_least(1), default=20, help="batch size (paper: 20)")
    q.add_argument(
        "--patience",
        type=at_least(1),
        default=20,
        metavar="N",
        help="stop after N epochs without a better validation loss",
    )
    q.add_argument(
        "--stride",
        type=at_least(1),
        default=1,
        metavar="K",
        help="an epoch visits every K-th training window (default 1: all)",
    )
    q.add_argument("--threads", type=at_least(1), default=1, help="torch threads per fit (default 1)")


def settings(text: str, flag: str) -> dict[str, str]:
    """``hidden=128,dropout=0.1`` -> ``{"hidden": "128", "dropout": "0.1"}``."""
    out: dict[str, str] = {}
    for part in (p.strip() for p in text.split(",")):
        key, sep, value = part.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise WorkbenchError(f"{flag} {text!r}: write KEY=VALUE[,KEY=VALUE...] (say hidden=128,dropout=0.1)")
        out[key.strip()] = value.strip()
    return out


__all__ = [
    "ExamplesHelp",
    "Handler",
    "Parents",
    "Parser",
    "at_least",
    "backend",
    "cluster",
    "dataset",
    "json_flag",
    "metres",
    "settings",
    "slope_class",
    "training",
    "viewer",
    "workers",
]
