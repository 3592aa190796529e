"""A MAVLink vehicle for the live tests: sends IMU, attitude, rangefinders, servos, GPS and a
heartbeat over UDP, paced in real time, and prints what it sent as JSON at the end.

    python tests/mavlink_sender.py HOST PORT SECONDS [--boot-s B] [--garbage N] [--tip] [--rate HZ]
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time

from pymavlink.dialects.v20 import ardupilotmega as mav


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("host")
    ap.add_argument("port", type=int)
    ap.add_argument("seconds", type=float)
    ap.add_argument("--boot-s", type=float, default=100.0, help="the vehicle's boot clock at the start")
    ap.add_argument("--garbage", type=int, default=0, help="malformed datagrams to send among the rest")
    ap.add_argument("--tip", action="store_true", help="tip over after half the time (large angular accelerations)")
    ap.add_argument("--rate", type=float, default=100.0, help="IMU rate, Hz")
    ap.add_argument("--burst", action="store_true", help="no pacing: as fast as possible (rate test)")
    ap.add_argument(
        "--fuzz",
        type=float,
        default=0.0,
        help="after each valid datagram, with this probability, a hostile one: random bytes, a truncated "
        "packet, a flipped bit, or garbage that starts with a MAVLink magic byte and claims a length (seeded)",
    )
    ap.add_argument("--say-start", action="store_true", help="print 'sending' when the first message goes out")
    a = ap.parse_args()
    import random  # noqa: PLC0415

    rng = random.Random(36)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent: dict[str, int] = {}
    n = int(a.seconds * a.rate)
    start = time.perf_counter()
    if a.say_start:
        print("sending", flush=True)
    garbage_every = max(1, n // a.garbage) if a.garbage else 0

    def send(msg: object, kind: str) -> None:
        data = msg.pack(m)  # type: ignore[attr-defined]
        sock.sendto(data, (a.host, a.port))
        sent[kind] = sent.get(kind, 0) + 1
        if a.fuzz and rng.random() < a.fuzz:
            sock.sendto(hostile(data), (a.host, a.port))
            sent["FUZZ"] = sent.get("FUZZ", 0) + 1

    def hostile(data: bytes) -> bytes:
        kind = rng.randrange(4)
        if kind == 0:
            return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        if kind == 1:
            return data[: rng.randrange(1, len(data) - 1)]
        if kind == 2:
            b = bytearray(data)
            b[rng.randrange(1, len(b))] ^= 1 << rng.randrange(8)
            return bytes(b)
        return bytes([rng.choice([0xFE, 0xFD]), 255]) + bytes(rng.randrange(256) for _ in range(rng.randrange(40)))

    wz = 0.0
    for k in range(n):
        t = k / a.rate
        if not a.burst:
            wait = start + t - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        usec = int((a.boot_s + t) * 1e6)
        if a.tip and t > a.seconds / 2:
            wz = 40.0 * (t - a.seconds / 2)  # 40 rad/s^2 about x: a roll-over
            roll_rate = wz
        else:
            roll_rate = 0.01 * math.sin(t)
        send(
            mav.MAVLink_highres_imu_message(usec, 0.1, 0.0, -9.81, roll_rate, 0.0, 0.02, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0),
            "HIGHRES_IMU",
        )
        if k % 4 == 0:
            send(mav.MAVLink_attitude_message(int((a.boot_s + t) * 1000), 0.01, 0.02, 0.5, 0.0, 0.0, 0.0), "ATTITUDE")
        if k % 5 == 0:
            for sid in range(5):
                send(
                    mav.MAVLink_distance_sensor_message(int((a.boot_s + t) * 1000), 20, 450, 100 + sid, 0, sid, 0, 0),
                    "DISTANCE_SENSOR",
                )
            send(
                mav.MAVLink_servo_output_raw_message(usec & 0xFFFFFFFF, 0, 1700, 1500, 1600, 1500, 0, 0, 0, 0),
                "SERVO_OUTPUT_RAW",
            )
        if k % 20 == 0:
            send(mav.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3), "HEARTBEAT")
            send(
                mav.MAVLink_global_position_int_message(
                    int((a.boot_s + t) * 1000), 473977420, 85455940, 500000, 0, 0, 0, 0, 0
                ),
                "GLOBAL_POSITION_INT",
            )
        if garbage_every and k % garbage_every == garbage_every // 2:
            raw = bytearray(mav.MAVLink_highres_imu_message(usec, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(m))
            raw[-1] ^= 0xFF  # a flipped CRC byte: the checksum no longer matches
            sock.sendto(bytes(raw), (a.host, a.port))
            sent["BAD_DATA"] = sent.get("BAD_DATA", 0) + 1
    print(json.dumps({"sent": sent, "seconds": time.perf_counter() - start}))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
