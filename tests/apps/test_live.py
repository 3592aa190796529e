"""workbench live: every sent message is in the MCAP or quarantined, a SIGKILL costs at most the
last second, a restarted sender is picked up, the alarms fire when they should and only then."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from workbench.core.config import Config
from workbench.core.logfile import LogReader

ROOT = Path(__file__).resolve().parents[2]
SENDER = ROOT / "tests" / "mavlink_sender.py"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def send(port: int, seconds: float, *extra: str) -> dict:
    p = subprocess.run(
        [sys.executable, str(SENDER), "127.0.0.1", str(port), str(seconds), *extra],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(p.stdout)


def live(port: int, out: Path, seconds: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "live",
            "--source",
            f"mavlink:udp:127.0.0.1:{port}",
            "--out",
            str(out),
            "--duration",
            str(seconds),
            "--quiet",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_listening(port: int) -> None:
    """The recorder is up once its UDP port is taken."""
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return
        time.sleep(0.05)
    raise AssertionError("the recorder never listened")


def test_live_fuzz_every_valid_packet_is_written(tmp_path: Path) -> None:
    """A vehicle that sends, after each of its packets, a hostile datagram half of the time
    (random bytes, truncated packets, flipped bits, garbage claiming a MAVLink length): every
    valid packet arrives and every IMU sample is in the MCAP (issue 36: one parser per datagram)."""
    port, out = free_port(), tmp_path / "fuzz.mcap"
    rec = live(port, out, 7.0)
    wait_listening(port)
    sent = send(port, 4.0, "--rate", "200", "--fuzz", "0.5")["sent"]
    stdout, stderr = rec.communicate(timeout=60)
    assert rec.returncode == 0, stderr
    rep = json.loads(stdout)
    valid = {k: v for k, v in sent.items() if k != "FUZZ"}
    assert sent["FUZZ"] > 1000 and sum(valid.values()) > 2000
    assert {k: rep["arrived"].get(k, 0) for k in valid} == valid  # every valid packet, none lost
    with LogReader(out) as r:
        assert r.topics()["/imu"].count == sent["HIGHRES_IMU"]


def test_every_sent_message_is_written_or_quarantined(tmp_path: Path) -> None:
    port, out = free_port(), tmp_path / "rover.mcap"
    rec = live(port, out, 6.0)
    wait_listening(port)
    sent = send(port, 3.0, "--garbage", "7")["sent"]
    stdout, stderr = rec.communicate(timeout=60)
    assert rec.returncode == 0, stderr
    rep = json.loads(stdout)
    assert rep["arrived"] == {k: v for k, v in sent.items()}  # every datagram's messages arrived
    assert sum(rep["quarantined"]["BAD_DATA"].values()) == sent["BAD_DATA"] == 7
    assert rep["not_mapped"] == {"HEARTBEAT": sent["HEARTBEAT"], "ATTITUDE": sent["ATTITUDE"]}
    assert rep["balanced"]
    with LogReader(out) as r:
        topics = {t: i.count for t, i in r.topics().items()}
        imu = r.read_columns("/imu")
        meta = r.metadata()["run"]
        report = json.loads(r.attachments()["integrity_report.json"])
    # /stability: one per IMU sample but the half-windows at either end
    window = Config().analysis.window_samples(0.01)
    assert topics["/imu"] == sent["HIGHRES_IMU"] and topics["/stability"] == sent["HIGHRES_IMU"] - (window - 1)
    assert sum(topics[f"/sonar/{g}"] for g in "abcde") == sent["DISTANCE_SENSOR"]
    assert topics["/tracks/cmd"] == sent["SERVO_OUTPUT_RAW"] and topics["/gps"] == sent["GLOBAL_POSITION_INT"]
    assert report["written"]["/imu"] == sent["HIGHRES_IMU"] and meta["live_source"].startswith("mavlink:udp")
    # FRD -> FLU: the vehicle at rest reads +g up; boot-clock spacing kept (10 ms at 100 Hz)
    assert np.median(imu["linear_acceleration.z"]) == pytest.approx(9.81)
    assert np.median(np.diff(imu["log_time"])) == pytest.approx(10_000_000, abs=1000)
    assert (
        subprocess.run(
            [sys.executable, "-m", "workbench.cli", "doctor", str(out)], check=False, capture_output=True
        ).returncode
        == 0
    )


def test_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    port, out = free_port(), tmp_path / "cut.mcap"
    rec = live(port, out, 30.0)
    wait_listening(port)
    sender = subprocess.Popen(
        [sys.executable, str(SENDER), "127.0.0.1", str(port), "5.0", "--say-start"], stdout=subprocess.PIPE, text=True
    )
    assert sender.stdout is not None and sender.stdout.readline().strip() == "sending"  # (its imports take a while)
    time.sleep(3.0)
    killed_at = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)
    sender.wait(timeout=30)
    part = out.with_name(out.name + ".part")
    assert part.is_file() and not out.exists()
    saved = tmp_path / "saved.mcap"
    p = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "recover", str(part), str(saved)],
        check=False,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    with LogReader(saved) as r:
        t = r.read_columns("/imu")["log_time"]
    # about 3 s were received before the kill; the file keeps all but the chunk that was open
    assert t.size >= 100 * (3.0 - 1.0) - 20, t.size
    assert (killed_at - int(t[-1])) / 1e9 < 1.0 + 0.3


def test_a_sender_that_restarts_is_picked_up(tmp_path: Path) -> None:
    port, out = free_port(), tmp_path / "restart.mcap"
    rec = live(port, out, 6.0)
    wait_listening(port)
    a = send(port, 1.0, "--boot-s", "500")["sent"]
    time.sleep(0.5)
    b = send(port, 1.0, "--boot-s", "3")["sent"]  # the vehicle rebooted: its clock starts again
    stdout, _ = rec.communicate(timeout=60)
    rep = json.loads(stdout)
    assert rep["clock"]["restarts"] == 1 and len(rep["clock"]["offsets_s"]) == 2
    with LogReader(out) as r:
        t = r.read_columns("/imu")["log_time"]
    assert t.size == a["HIGHRES_IMU"] + b["HIGHRES_IMU"]
    assert np.all(np.diff(t) > 0)  # one receive clock across the reboot
    gap = np.max(np.diff(t)) / 1e9
    assert 0.3 < gap < 1.5  # the half-second pause, not 497 s


def test_alarms_fire_on_a_tip_over_and_not_on_a_calm_drive(tmp_path: Path) -> None:
    for tip, expect in ((False, 0), (True, 1)):
        port, out = free_port(), tmp_path / f"tip{tip}.mcap"
        rec = live(port, out, 5.0)
        wait_listening(port)
        send(port, 2.0, *(["--tip"] if tip else []))
        rep = json.loads(rec.communicate(timeout=60)[0])
        with LogReader(out) as r:
            alarms = r.read_columns("/stability/alarm") if "/stability/alarm" in r.topics() else {"level": np.zeros(0)}
        assert (rep["stability"]["alarms_raised"]["critical"] >= 1) == bool(expect), rep["stability"]
        assert (alarms["level"].size > 0) == bool(expect)
        if expect:
            assert 2 in alarms["level"].tolist() and 1 in alarms["level"].tolist()  # warning, then critical


def test_online_dse_agrees_with_the_offline_one(tmp_path: Path, sim_run: Path) -> None:
    """A replayed physics run: the online DSE is the analysis's Savitzky-Golay DSE, known 4 IMU
    periods late (40 ms at 100 Hz), stamped at the sample it belongs to: the same samples (the
    offline DSE leaves the first and last half-windows empty, where no window is centred) and the
    same numbers."""
    from analysis.stability import stability_series  # noqa: PLC0415
    from workbench.live.session import run_live  # noqa: PLC0415

    cfg = Config()
    out = tmp_path / "replay.mcap"
    rep = run_live(f"replay:{sim_run}@10", out, cfg, status=False)
    assert rep.stopped_by == "end of replay"
    assert rep.stability.lag_s == pytest.approx(0.01 * (cfg.analysis.window_samples(0.01) // 2))  # 100 Hz
    with LogReader(out) as r:
        on = r.read_columns("/stability")
        n_imu = r.topics()["/imu"].count
    assert on["log_time"].size == n_imu - (cfg.analysis.window_samples(0.01) - 1)
    frame, _ = stability_series(out, cfg)
    off = {t: d for t, d in zip(frame["log_time"].to_list(), frame["dse"].to_list(), strict=True) if not math.isnan(d)}
    assert sorted(off) == sorted(int(t) for t in on["log_time"])
    diff = np.array([abs(d - off[int(t)]) for t, d in zip(on["log_time"], on["dse"], strict=True)])
    assert diff.max() < 1e-9


def test_the_sim_source_and_foxglove(tmp_path: Path) -> None:
    pytest.importorskip("foxglove")
    from workbench.live.session import run_live  # noqa: PLC0415
    from workbench.live.sinks import FoxgloveSink  # noqa: PLC0415

    fox = FoxgloveSink("127.0.0.1", 0)
    with socket.create_connection(("127.0.0.1", fox.port), timeout=5):
        pass  # the WebSocket server listens on 127.0.0.1
    rep = run_live("sim:field-1@50", tmp_path / "sim.mcap", Config(), status=False, sinks=[fox])
    assert rep.written["/imu"] > 1000 and "/stability" in fox.channels
    from workbench.viz.data import load  # noqa: PLC0415

    run = load(tmp_path / "sim.mcap", Config())  # the recording carries the sim's scene, so `view` draws it
    assert run.scenario is not None and run.scenario["obstacles"]


def test_the_rerun_view_gets_batches_the_vehicle_and_the_critical_line(
    sim_run: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("rerun")
    from workbench.live.sinks import RerunSink  # noqa: PLC0415
    from workbench.live.sources import ReplaySource  # noqa: PLC0415

    sink = RerunSink("serve", "t", grpc_port=free_port(), web_port=free_port(), cfg=Config())
    sent: dict[str, int] = {}
    real = sink.rr.send_columns

    def counting(entity: str, **kw: object) -> None:
        sent[entity] = sent.get(entity, 0) + 1
        real(entity, **kw)

    monkeypatch.setattr(sink.rr, "send_columns", counting)
    sink.FLUSH_S = 3600.0  # one batch, at the end
    src = ReplaySource(sim_run)
    rows = src.rows
    assert src.scenario is not None and src.scenario["obstacles"]
    try:
        sink.scene(src.scenario)
        for t, topic, msg in rows:
            sink.message(topic, t, msg)
    finally:
        sink.close()
    imu = sum(1 for _, topic, _ in rows if topic == "/imu")
    assert imu > 100 and sent["/plots/attitude/roll/live"] == 1  # one batch, not one call per sample
    assert sent["/world/live/vehicle"] == 1 and sent["/world/live/trajectory"] == 1
    assert sent["/plots/dse/critical"] == 1 and sent["/plots/expert/condition/live"] == 1


def test_the_savgol_differentiator_is_scipys() -> None:
    """The differentiator of the analysis and the live DSE (numpy, so that no command waits 2-3 s
    for scipy.signal to import) gives scipy's Savitzky-Golay derivative, ends included."""
    from scipy.signal import savgol_coeffs, savgol_filter  # noqa: PLC0415

    from workbench.core.stats import savgol_derivative, savgol_weights  # noqa: PLC0415

    rng = np.random.default_rng(3)
    for window, order, delta in ((9, 2, 0.01), (9, 3, 0.01), (5, 1, 0.02), (11, 4, 0.005), (5, 2, 0.004)):
        want = savgol_coeffs(window, order, deriv=1, delta=delta, use="dot")
        assert np.allclose(savgol_weights(window, order, delta)[window // 2], want, rtol=1e-7, atol=1e-9 / delta)
        v = np.cumsum(rng.normal(size=(200, 3)), axis=0)
        got = savgol_derivative(v, window, order, delta)
        ref = savgol_filter(v, window, order, deriv=1, delta=delta, axis=0)
        assert np.allclose(got, ref, rtol=1e-9, atol=1e-9 / delta)
        assert np.allclose(savgol_derivative(v[:, 0], window, order, delta), ref[:, 0], rtol=1e-9, atol=1e-9 / delta)


def test_differentiating_does_not_import_scipy_signal() -> None:
    """scipy.signal takes 2-3 s to import: neither the analysis's derivatives (which the data set,
    the closed loop and most analyses import) nor the live DSE may pull it in."""
    code = "import sys, analysis.dataset, workbench.live.online; print('scipy.signal' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"
