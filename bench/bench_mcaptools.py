"""Benchmark: the MCAP tools (workbench/core/mcaptools.py) against the same operations written with
the `mcap` package (its reader and writer; `mcap_ros2` decoding for Parquet), in the same run.

- merge: the pieces of a recording split in time (as a recorder writes them) back into one file;
- filter: one topic of two, in a time range;
- cat to Parquet: one topic's messages decoded into columns, written as Parquet.

Target (issue 30): each at least 10x the peer. Messages per second of input, median of repeats.

    python bench/bench_mcaptools.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from workbench.core import mcaptools as mt  # noqa: E402
from workbench.core.logfile import LogWriter  # noqa: E402


def make(path: Path, n: int) -> int:
    """A recording of n /imu messages at 200 Hz with /odom at 50 Hz beside them."""
    rng = np.random.default_rng(0)
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000
    with LogWriter(path) as w:
        w.write_columns(
            "/imu",
            t,
            {
                "angular_velocity.x": rng.normal(size=n),
                "angular_velocity.z": rng.normal(size=n),
                "linear_acceleration.z": 9.8 + rng.normal(size=n),
            },
        )
        w.write_columns("/odom", t[::4] + 1, {"twist.twist.linear.x": rng.normal(size=n // 4)})
        w.add_metadata("run", {"run_id": "bench"})
    return n + n // 4


def peer_copy(srcs: list[Path], out: Path, keep: Callable[[str, int], bool] = lambda t, lt: True) -> int:
    """What a user writes with the mcap package: read every message in log-time order, write the
    kept ones (schemas and channels registered once), copy metadata."""
    n = 0
    files = [open(p, "rb") for p in srcs]  # noqa: SIM115
    try:
        readers = [make_reader(f) for f in files]
        with open(out, "wb") as g:
            w = Writer(g)
            w.start()
            schemas: dict[tuple[str, bytes], int] = {}
            chans: dict[str, int] = {}
            for r in readers:
                for schema, ch, msg in r.iter_messages(log_time_order=True):
                    if not keep(ch.topic, msg.log_time):
                        continue
                    if ch.topic not in chans:
                        assert schema is not None
                        key = (schema.name, schema.data)
                        if key not in schemas:
                            schemas[key] = w.register_schema(schema.name, schema.encoding, schema.data)
                        chans[ch.topic] = w.register_channel(ch.topic, ch.message_encoding, schemas[key], ch.metadata)
                    w.add_message(chans[ch.topic], msg.log_time, msg.data, msg.publish_time, msg.sequence)
                    n += 1
                for m in r.iter_metadata():
                    w.add_metadata(m.name, m.metadata)
            w.finish()
    finally:
        for f in files:
            f.close()
    return n


def peer_parquet(src: Path, topic: str, out: Path) -> int:
    import polars as pl  # noqa: PLC0415
    from mcap_ros2.decoder import DecoderFactory  # noqa: PLC0415

    rows = []
    with open(src, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, msg, ros in r.iter_decoded_messages(topics=[topic]):
            rows.append(
                {
                    "log_time": msg.log_time,
                    "angular_velocity.x": ros.angular_velocity.x,
                    "angular_velocity.y": ros.angular_velocity.y,
                    "angular_velocity.z": ros.angular_velocity.z,
                    "linear_acceleration.x": ros.linear_acceleration.x,
                    "linear_acceleration.y": ros.linear_acceleration.y,
                    "linear_acceleration.z": ros.linear_acceleration.z,
                    "orientation.w": ros.orientation.w,
                }
            )
    pl.DataFrame(rows).write_parquet(out)
    return len(rows)


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n = 20_000 if args.quick else 200_000
    rows = []
    with tempfile.TemporaryDirectory() as d:
        dd = Path(d)
        src = dd / "rec.mcap"
        total = make(src, n)
        pieces = list(mt.split(src, dd / "pieces", every_s=n * 0.005 / 5).outputs)
        t0 = 1_700_000_000_000_000_000
        lo, hi = t0 + int(n * 0.005 * 1e9 * 0.25), t0 + int(n * 0.005 * 1e9 * 0.75)
        sel = mt.Selection(topics=("/odom",), start_ns=lo, end_ns=hi)
        cases: list[tuple[str, Callable[[], object], Callable[[], object]]] = [
            (
                f"merge {len(pieces)} split pieces",
                lambda: mt.merge(pieces, dd / "ours-merge.mcap"),
                lambda: peer_copy([Path(p) for p in pieces], dd / "peer-merge.mcap"),
            ),
            (
                "filter one topic of two, middle half of the time",
                lambda: mt.filter_file(src, dd / "ours-filter.mcap", sel),
                lambda: peer_copy([src], dd / "peer-filter.mcap", lambda t, lt: t == "/odom" and lo <= lt < hi),
            ),
            (
                "cat /imu to Parquet",
                lambda: mt.to_parquet(src, "/imu", dd / "ours.parquet"),
                lambda: peer_parquet(src, "/imu", dd / "peer.parquet"),
            ),
        ]
        for name, ours, peer in cases:
            o = statistics.median(timed(ours) for _ in range(args.repeat))
            p = statistics.median(timed(peer) for _ in range(max(1, args.repeat - 2 if not args.quick else 1)))
            rows.append(
                {
                    "metric": name,
                    "unit": "input msg/s",
                    "ours": round(total / o),
                    "peer": round(total / p),
                    "peer_name": "mcap "
                    + ("reader + mcap_ros2 decoder + polars" if "Parquet" in name else "reader + writer"),
                    "ratio": round(p / o, 1),
                }
            )
        # the same content both ways
        assert mt.info(dd / "ours-merge.mcap").messages == total
        assert mt.info(dd / "ours-filter.mcap").messages == mt.info(dd / "peer-filter.mcap").messages
    if args.json:
        print(json.dumps({"rows": rows}, indent=2))
        return 0
    print(f"{total:,} messages (/imu 200 Hz, /odom 50 Hz); median of {args.repeat} runs (peer: fewer, it is slow)")
    for r in rows:
        print(f"{r['metric']:48} {r['ours']:>10,} vs {r['peer']:>8,} {r['unit']}  ({r['peer_name']}): {r['ratio']}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
