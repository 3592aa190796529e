"""Benchmark: ingest throughput. A ROS 1 bag to MCAP with this ingester and with rosbags-convert
(messages per second, measured in the same run), and a large CSV to MCAP (rows per second).

Targets (issues 4 and 11): the bag ingest, with every topic kept (each converted to ROS 2 CDR
with its schema, the contract topics written beside them), at least 2x rosbags-convert, which also
converts every topic; the CSV rate is reported (no peer).

    python bench/bench_ingest.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rosbags.rosbag1 import Writer as Bag1  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from ingest.runner import ingest  # noqa: E402


def make_bag(path: Path, n: int) -> int:
    """A ROS 1 bag of n Imu messages at 200 Hz, with Odometry (50 Hz), Twist (20 Hz) and a
    diagnostic string (1 Hz) beside them, the way a robot logs: returns the message count."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    Header, Time, Vec, Quat = (
        T[k]
        for k in (
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
            "geometry_msgs/msg/Vector3",
            "geometry_msgs/msg/Quaternion",
        )
    )
    Imu, Odom, Twist, String = (
        T[k] for k in ("sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry", "geometry_msgs/msg/Twist", "std_msgs/msg/String")
    )
    Pose, PoseCov, TwistCov, Point = (
        T[k]
        for k in (
            "geometry_msgs/msg/Pose",
            "geometry_msgs/msg/PoseWithCovariance",
            "geometry_msgs/msg/TwistWithCovariance",
            "geometry_msgs/msg/Point",
        )
    )
    rng = np.random.default_rng(0)
    z9, z36 = np.zeros(9), np.zeros(36)
    count = 0
    with Bag1(path) as w:
        imu = w.add_connection("/imu/data", Imu.__msgtype__, typestore=ts)
        odom = w.add_connection("/odom", Odom.__msgtype__, typestore=ts)
        cmd = w.add_connection("/cmd_vel", Twist.__msgtype__, typestore=ts)
        diag = w.add_connection("/status", String.__msgtype__, typestore=ts)
        for i in range(n):
            t = 1_700_000_000 * 10**9 + i * 5_000_000
            a = rng.normal(size=3)
            hdr = Header(seq=i, stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="imu")
            msg = Imu(
                header=hdr,
                orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=z9,
                angular_velocity=Vec(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                angular_velocity_covariance=z9,
                linear_acceleration=Vec(x=float(a[2]), y=float(a[0]), z=9.8),
                linear_acceleration_covariance=z9,
            )
            w.write(imu, t, bytes(ts.serialize_ros1(msg, Imu.__msgtype__)))
            count += 1
            if i % 4 == 0:
                o = Odom(
                    header=Header(seq=i, stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="odom"),
                    child_frame_id="base_link",
                    pose=PoseCov(
                        pose=Pose(
                            position=Point(x=i * 0.001, y=0.0, z=0.0), orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)
                        ),
                        covariance=z36,
                    ),
                    twist=TwistCov(
                        twist=Twist(linear=Vec(x=0.9, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=float(a[1]))),
                        covariance=z36,
                    ),
                )
                w.write(odom, t, bytes(ts.serialize_ros1(o, Odom.__msgtype__)))
                count += 1
            if i % 10 == 0:
                c = Twist(linear=Vec(x=0.9, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=0.1))
                w.write(cmd, t, bytes(ts.serialize_ros1(c, Twist.__msgtype__)))
                count += 1
            if i % 200 == 0:
                w.write(diag, t, bytes(ts.serialize_ros1(String(data=f"ok {i}"), String.__msgtype__)))
                count += 1
    return count


def make_csv(path: Path, n: int) -> Path:
    rng = np.random.default_rng(1)
    t = np.arange(n) * 0.005
    a = rng.normal(size=(n, 3))
    with open(path, "w") as f:
        f.write("t,ax,ay,az,wx,wy,wz\n")
        for i in range(n):
            f.write(
                f"{t[i]:.3f},{a[i, 0]:.5f},{a[i, 1]:.5f},{a[i, 2] + 9.8:.5f},{a[i, 1]:.5f},{a[i, 2]:.5f},{a[i, 0]:.5f}\n"
            )
    mp = path.with_suffix(".toml")
    fields = "".join(f'"linear_acceleration.{x}" = "a{x}"\n"angular_velocity.{x}" = "w{x}"\n' for x in "xyz")
    mp.write_text(
        f'format = "csv"\n[time]\ncolumn = "t"\nunit = "s"\n[[topic]]\nname = "/imu"\n[topic.fields]\n{fields}'
    )
    return mp


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n_bag = 20_000 if args.quick else 100_000
    n_csv = 100_000 if args.quick else 1_000_000
    convert = shutil.which("rosbags-convert") or str(Path(sys.executable).with_name("rosbags-convert"))
    ours, peer, csv_rates = [], [], []
    with tempfile.TemporaryDirectory() as d:
        dd = Path(d)
        bag = dd / "in.bag"
        n_msgs = make_bag(bag, n_bag)
        csv = dd / "big.csv"
        mp = make_csv(csv, n_csv)
        for k in range(args.repeat):
            t0 = time.perf_counter()
            rows = ingest([str(bag)], dd / f"camp{k}", progress=False)
            ours.append(n_msgs / (time.perf_counter() - t0))
            assert rows[0].status == "ingested", rows[0]
            kept = {
                t: v["written"]
                for t, v in rows[0].reports[0]["topics"].items()
                if v["kind"] == "source" or v["source"].endswith("(written as is)")
            }
            assert sum(kept.values()) == n_msgs, kept  # every topic kept
            out = dd / f"conv{k}"
            t0 = time.perf_counter()
            subprocess.run(
                [convert, "--src", str(bag), "--dst", str(out), "--dst-storage", "mcap"],
                check=True,
                capture_output=True,
            )
            peer.append(n_msgs / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            rows = ingest([str(csv)], dd / f"csv{k}", mapping=str(mp), progress=False)
            csv_rates.append(n_csv / (time.perf_counter() - t0))
            assert rows[0].status == "ingested", rows[0]
    o, p = statistics.median(ours), statistics.median(peer)
    table = [
        {
            "metric": "ROS 1 bag (4 topics, every one kept) to MCAP",
            "unit": "msg/s",
            "ours": round(o),
            "peer": round(p),
            "peer_name": "rosbags-convert --dst-storage mcap",
            "ratio": round(o / p, 2),
        },
        {
            "metric": "CSV (7 columns) to MCAP",
            "unit": "rows/s",
            "ours": round(statistics.median(csv_rates)),
            "peer": None,
            "peer_name": None,
            "ratio": None,
        },
    ]
    if args.json:
        print(json.dumps({"rows": table}, indent=2))
        return 0
    print(
        f"bag: {n_msgs:,} messages ({n_bag:,} Imu, Odometry, Twist, String), every topic converted by both; "
        f"CSV: {n_csv:,} rows; median of {args.repeat} runs (process start of rosbags-convert included)"
    )
    for r in table:
        extra = f"   peer {r['peer']:,} ({r['peer_name']}), ratio {r['ratio']}x" if r["peer"] else ""
        print(f"{r['metric']:40} {r['ours']:>10,} {r['unit']}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
