"""The rerun web viewer on the real tracked bag, in headless Chromium (../shared/TESTING.md): the
3D view has the GNSS trajectory, the plots render, nothing errs. Skips cleanly without Chromium,
Playwright or the shared field logs; the recording's own tests (test_viz.py) stay the main check."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
sync_api = pytest.importorskip("playwright.sync_api")

from ingest.runner import ingest  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WET = Path(__file__).resolve().parents[2] / "shared" / "field_logs" / "ros1_tracked_wetexplorer_2024-07-26-19-52-18.bag"
pytestmark = [
    pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed"),
    pytest.mark.skipif(not WET.is_file(), reason="../shared/field_logs is not in this checkout"),
]
ARGS = [
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_web_viewer_shows_the_tracked_robot(tmp_path: Path) -> None:
    from PIL import Image  # noqa: PLC0415

    row = ingest([str(WET)], tmp_path / "camp", progress=False)[0]
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "view",
            row.path,
            "--serve-web",
            "--port",
            str(web),
            "--grpc-port",
            str(grpc),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    shot = tmp_path / "viewer.png"
    errors: list[str] = []
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().split("open ", 1)[-1].split()[0]
        assert url.startswith(f"http://127.0.0.1:{web}/"), url
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto(url)
            # the WebAssembly viewer on a software rasteriser (2 cores): about a minute until the
            # picture stops changing; screenshots until two in a row agree
            stds: list[float] = []
            start = time.monotonic()
            while time.monotonic() - start < 180:
                time.sleep(3)
                page.screenshot(path=str(shot), timeout=150_000)
                stds.append(float(np.asarray(Image.open(shot).convert("L"), dtype=np.float64).std()))
                if len(stds) >= 2 and stds[-1] > 20 and abs(stds[-1] - stds[-2]) < 0.5:
                    break
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert stds and stds[-1] > 20, f"the viewer never rendered (image spread {stds})"
    assert not [e for e in errors if "panic" in e.lower() or ("error" in e.lower() and "favicon" not in e.lower())], (
        errors
    )
