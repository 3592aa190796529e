"""Serving a recording to a browser: the rerun web viewer and its gRPC server, bound where asked.

The rerun CLI that ships with rerun-sdk serves an .rrd (``--serve-web FILE``) on a bind address
of our choosing (the SDK's own ``serve_web_viewer`` always listens on every interface). The URL
printed is the one that works from the bound address.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path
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


def url_for(bind: str, web_port: int, grpc_port: int) -> str:
    """The viewer URL a browser opens: the bound address, or this machine's name for a wildcard."""
    host = socket.gethostname() if bind in ("0.0.0.0", "::") else bind
    host = f"[{host}]" if ":" in host else host
    return f"http://{host}:{web_port}/?url=" + quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")


def serve(
    rrd: Path, bind: str = DEFAULT_BIND, web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT
) -> tuple[subprocess.Popen[bytes], str]:
    """Start serving ``rrd``; returns the server process (terminate it to stop) and the URL."""
    for what, port in (("--port", web_port), ("--grpc-port", grpc_port)):
        if not 1 <= port <= 65535:
            raise ViewError(f"{what} {port}: give a port in 1..65535")
        if not _free(bind, port):
            raise ViewError(f"{what} {port} on {bind} is in use (or the address is not this machine's): choose another")
    cmd = [
        sys.executable,
        "-m",
        "rerun_cli",
        "--serve-web",
        str(rrd),
        "--bind",
        bind,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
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
    proc.terminate()
    raise ViewError(f"the rerun web viewer did not answer on {bind}:{web_port} within 30 s")
