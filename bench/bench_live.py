"""Benchmark: workbench live on MAVLink over UDP (issue 17).

Targets, in the issue's order:
1. delay from a datagram's arrival to the DSE value it completes (and the alarm decision), p50
   and p99, at the paper's rates (IMU at 100 and 200 Hz, five rangefinders at 20 Hz): goal p99
   <= 20 ms. (The DSE of a sample needs the two samples after it: the Savitzky-Golay window's
   lag, 20 ms at 100 Hz with the default 5-sample window, comes on top and is stated, not hidden.)
2. the highest sustained MAVLink rate recorded with no message lost, the recorder pinned to one
   core (the sender on the other): goal >= 5,000 msg/s.
No peer: no other tool computes a stability index live (peer columns are null).

    python bench/bench_live.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._table import print_rows  # noqa: E402
from workbench.core.config import Config  # noqa: E402
from workbench.live.session import percentiles, run_live  # noqa: E402
from workbench.live.sources import MavlinkSource  # noqa: E402

SENDER = ROOT / "tests" / "mavlink_sender.py"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def latency(rate: float, seconds: float, folder: Path) -> dict[str, float]:
    port = free_port()
    src = MavlinkSource(Config(), udp=("127.0.0.1", port))
    lat: list[float] = []
    sender = threading.Thread(
        target=lambda: subprocess.run(
            [sys.executable, str(SENDER), "127.0.0.1", str(port), str(seconds), "--rate", str(rate)],
            capture_output=True,
            check=True,
        )
    )
    sender.start()
    run_live(
        "udp", folder / f"lat{rate:g}.mcap", Config(), duration_s=seconds + 1.5, status=False, source=src, latency=lat
    )
    sender.join()
    return percentiles(lat)


def sustained(rate: float, seconds: float, folder: Path) -> tuple[float, bool]:
    """msg/s offered and whether all of them were written, the recorder on core 0 only."""
    port = free_port()
    out = folder / f"rate{rate:g}.mcap"
    cmd = [
        "taskset",
        "-c",
        "0",
        sys.executable,
        "-m",
        "workbench.cli",
        "live",
        "--source",
        f"mavlink:udp:127.0.0.1:{port}",
        "--out",
        str(out),
        "--duration",
        str(seconds + 2.0),
        "--quiet",
        "--json",
    ]
    rec = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    p = subprocess.run(
        ["taskset", "-c", "1", sys.executable, str(SENDER), "127.0.0.1", str(port), str(seconds), "--rate", str(rate)],
        capture_output=True,
        text=True,
        check=True,
    )
    sent = json.loads(p.stdout)
    rep = json.loads(rec.communicate(timeout=120)[0])
    offered = sum(sent["sent"].values()) / sent["seconds"]
    return offered, rep["arrived"] == sent["sent"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    args = ap.parse_args()
    seconds = 3.0 if args.quick else 10.0
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        lat = {r: latency(r, seconds, folder) for r in (100.0, 200.0)}
        best = 0.0
        tried = []
        for rate in (1000, 2000, 4000) if args.quick else (1000, 2000, 3000, 4000, 5000, 6000):
            offered, ok = sustained(float(rate), seconds, folder)
            tried.append((rate, round(offered), ok))
            if not ok:
                break
            best = max(best, offered)
    rows = [
        {
            "metric": f"datagram arrival to its DSE and alarm decision, p99, IMU {r:g} Hz + 5 rangefinders 20 Hz",
            "unit": "ms",
            "ours": round(v["p99"], 3),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        }
        for r, v in lat.items()
    ]
    rows.append(
        {
            "metric": "highest sustained MAVLink rate recorded with no message lost, recorder on one core",
            "unit": "msg/s",
            "ours": round(best),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        }
    )
    if args.json:
        print(
            json.dumps(
                {"rows": rows, "p50_ms": {str(k): v["p50"] for k, v in lat.items()}, "rates_tried": tried}, indent=2
            )
        )
        return 0
    print(
        "p50: " + ", ".join(f"{k:g} Hz {v['p50']:.3f} ms" for k, v in lat.items()) + "; "
        f"rates tried (IMU Hz, msg/s offered, none lost): {tried}; Savitzky-Golay lag 20 ms at 100 Hz on top"
    )
    print_rows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
