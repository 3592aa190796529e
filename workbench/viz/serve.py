"""Serving a recording to a browser: the rerun web viewer and its gRPC server, bound where asked.

The rerun CLI that ships with rerun-sdk serves an .rrd (``--serve-web FILE``) on a bind address
of our choosing (the SDK's own ``serve_web_viewer`` always listens on every interface). The URL
printed is the one that works from the bound address.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote

from workbench.viz.data import ViewError

DEFAULT_BIND = "127.0.0.1"
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876


def _free(bind: str, port: int) -> bool:
    with socket.socket(socket.AF_INET6 if ":" in bind else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind, port))
        except OSError:
            return False
    return True


def _viewer_binary() -> str:
    """The rerun binary that rerun-sdk ships (what ``python -m rerun_cli`` would start)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        raise ViewError(" needs the rerun CLI: pip install 'tracked-workbench[viz]'", param="serve_web")
    exe = Path(next(iter(spec.submodule_search_locations))) / (
        "rerun.exe" if sys.platform.startswith("win") else "rerun"
    )
    if not exe.is_file():
        raise ViewError(f": the rerun binary is missing ({exe}); reinstall rerun-sdk", param="serve_web")
    return str(exe)


def _death_signal() -> Any:
    """A ``preexec_fn`` that has the kernel SIGTERM the child when this process ends (Linux
    prctl PR_SET_PDEATHSIG), or None elsewhere. Everything is looked up here, before the fork:
    the child only makes one C call before exec."""
    if not sys.platform.startswith("linux"):
        return None

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    term = int(signal.SIGTERM)
    return lambda: prctl(1, term)


def url_for(bind: str, web_port: int, grpc_port: int) -> str:
    """The viewer URL a browser opens: the bound address, or this machine's name for a wildcard."""
    host = socket.gethostname() if bind in ("0.0.0.0", "::") else bind
    host = f"[{host}]" if ":" in host else host
    return f"http://{host}:{web_port}/?url=" + quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")


def serve(
    rrd: Path | None, bind: str = DEFAULT_BIND, web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT
) -> tuple[subprocess.Popen[bytes], str]:
    """Start serving ``rrd`` (or, with None, an empty server a live recording connects to at
    ``rerun+http://BIND:GRPC_PORT/proxy``); returns the server process (terminate it to stop)
    and the URL."""
    for what, port in (("--port", web_port), ("--grpc-port", grpc_port)):
        if not 1 <= port <= 65535:
            raise ViewError(f"{what} {port}: give a port in 1..65535")
        if not _free(bind, port):
            raise ViewError(f"{what} {port} on {bind} is in use (or the address is not this machine's): choose another")
    cmd = [
        _viewer_binary(),
        "--serve-web",
        *([str(rrd)] if rrd is not None else []),
        "--bind",
        bind,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
    ]
    # The viewer binary itself, in its own process group, told by the kernel to stop when this
    # process ends however it ends (a server left behind would hold the ports).
    # (the preexec_fn makes one prepared C call, no Python locks)
    on_fork = _death_signal()
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
        preexec_fn=on_fork,  # noqa: PLW1509
    )
    probe = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = (proc.stderr.read() if proc.stderr else b"").decode(errors="replace").strip().splitlines()
            raise ViewError(f"the rerun web viewer did not start ({err[-1] if err else 'no message'})")
        try:
            with socket.create_connection((probe, web_port), timeout=0.5):
                return proc, url_for(bind, web_port, grpc_port)
        except OSError:
            time.sleep(0.2)
    stop_server(proc)
    raise ViewError(f"the rerun web viewer did not answer on {bind}:{web_port} within 30 s")


def serve_until_interrupted(
    rrd: Path, bind: str = DEFAULT_BIND, web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT
) -> None:
    """Serve ``rrd``, print the URL that works, and block until Ctrl-C or SIGTERM; the server
    process stops with this one (never left behind holding the ports)."""

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    proc, url = serve(rrd, bind, web_port, grpc_port)
    print(f"serving {rrd}: open {url} (Ctrl-C stops)", flush=True)
    try:
        while proc.poll() is None:  # a bounded wait: Ctrl-C runs its handler within 0.2 s (a
            time.sleep(0.2)  # blocking wait never returns when a native thread took the signal)
    except KeyboardInterrupt:
        pass
    finally:
        stop_server(proc)
        signal.signal(signal.SIGTERM, previous)


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    """Stop a server from ``serve`` and the viewer process it started."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            # the group may outlive its leader for a moment
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            return
        except subprocess.TimeoutExpired:
            continue
        return
