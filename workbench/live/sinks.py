"""Where a live recording is watched: rerun (the same entity paths and blueprint as
``workbench view``) and, optionally, Foxglove through foxglove-sdk's WebSocket server, publishing
the same ROS 2 schemas as the MCAP."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from workbench.core import cdr
from workbench.core.cdr import schema_text
from workbench.core.config import Config
from workbench.core.contract import TOPIC_BY_NAME
from workbench.core.frames import rpy_of_quat
from workbench.live.online import LEVELS
from workbench.live.sources import LiveError

LABEL = "live"


class RerunSink:
    """``mode``: "spawn" (a local viewer), "connect" (a running viewer at ``url``) or "serve"
    (a web viewer on ``bind`` only, 127.0.0.1 by default; the URL is printed).

    Samples are buffered and sent as columns every ``FLUSH_S`` seconds (one ``rr.log`` per sample
    left a software-rendered web viewer a minute behind a 200 Hz IMU); the scene shows the
    vehicle from /odom where the source has it (the simulator, replays) with its trajectory."""

    FLUSH_S = 0.1

    def __init__(
        self,
        mode: str,
        title: str,
        url: str | None = None,
        bind: str = "127.0.0.1",
        web_port: int = 9090,
        grpc_port: int = 9876,
        cfg: Config | None = None,
    ) -> None:
        from workbench.viz.recording import APP_ID, _rr, blueprint  # noqa: PLC0415

        self.rr = rr = _rr()
        self.cfg = cfg or Config()
        self.rec = rr.RecordingStream(APP_ID, recording_id=f"live-{title}")
        bp = blueprint(title, [LABEL])
        self.server: Any = None
        self.url = url
        if mode == "spawn":
            self.rec.spawn(default_blueprint=bp)
        elif mode == "connect":
            if not url:
                raise LiveError(
                    " connect needs a URL, e.g. --view connect rerun+http://127.0.0.1:9876/proxy", param="view"
                )
            self.rec.connect_grpc(url, default_blueprint=bp)
        elif mode == "serve":
            from workbench.viz.serve import serve  # noqa: PLC0415

            self.server, self.url = serve(None, bind, web_port, grpc_port)
            host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
            self.rec.connect_grpc(f"rerun+http://{host}:{grpc_port}/proxy", default_blueprint=bp)
        else:
            raise LiveError(f" {mode!r}: use spawn, connect URL or serve", param="view")
        self.t0: int | None = None
        self.scalars: dict[str, tuple[list[int], list[float]]] = {}
        self.poses: tuple[list[int], list[list[float]], list[list[float]]] = ([], [], [])
        self.phase: tuple[int, str] | None = None
        self.last_flush = time.monotonic()
        self._static()

    def _static(self) -> None:
        """What does not change: the axes, the vehicle's body, and the names and colours of the lines."""
        from workbench.viz.recording import CRITICAL_COLOUR  # noqa: PLC0415

        rr, rec, v = self.rr, self.rec, self.cfg.vehicle
        rr.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, recording=rec)
        base, hz = f"/world/{LABEL}/vehicle", v.track_height_m
        half = [[v.chassis_length_m / 2, v.body_width_m / 2, hz / 2]]
        rr.log(
            f"{base}/body",
            rr.Boxes3D(centers=[[0, 0, hz]], half_sizes=half, fill_mode="solid"),
            static=True,
            recording=rec,
        )
        arrow = rr.Arrows3D(origins=[[0, 0, 1.6 * hz]], vectors=[[0.9, 0, 0]], colors=[(250, 200, 0)])
        rr.log(f"{base}/heading", arrow, static=True, recording=rec)
        rr.log(f"/world/{LABEL}/trajectory", rr.Points3D.from_fields(radii=[0.03]), static=True, recording=rec)
        crit = self.cfg.stability.dse_critical
        line = rr.SeriesLines(colors=[CRITICAL_COLOUR], names=[f"critical {crit:.2f}"], widths=[1.5])
        rr.log("/plots/dse/critical", line, static=True, recording=rec)

    def scene(self, scenario: dict[str, Any]) -> None:
        """The simulator's terrain and obstacles (sim: and replay: sources of simulated runs)."""
        from workbench.viz.recording import _log_terrain, log_obstacles  # noqa: PLC0415

        _log_terrain(self.rec, scenario, "/world/terrain")
        log_obstacles(self.rec, scenario, f"/world/{LABEL}/obstacles")

    def _scalar(self, path: str, t: int, v: float) -> None:
        ts, vs = self.scalars.setdefault(path, ([], []))
        ts.append(t)
        vs.append(v)

    def _times(self, t: list[int]) -> list[Any]:
        from workbench.viz.recording import _times  # noqa: PLC0415

        return _times(self.rr, np.asarray(t, dtype=np.int64), self.t0 or 0)

    def flush(self) -> None:
        """Send what was buffered, one column batch per entity."""
        rr, rec = self.rr, self.rec
        if self.t0 is None:
            return
        last = max((ts[-1] for ts, _ in self.scalars.values() if ts), default=None)
        if last is not None:
            self._scalar("/plots/dse/critical", last, self.cfg.stability.dse_critical)
        for path, (ts, vs) in self.scalars.items():
            if ts:
                rr.send_columns(path, indexes=self._times(ts), columns=rr.Scalars.columns(scalars=vs), recording=rec)
                ts.clear()
                vs.clear()
        t, pos, quat = self.poses
        if t:
            base = f"/world/{LABEL}"
            cols = rr.Transform3D.columns(translation=pos, quaternion=quat)
            rr.send_columns(f"{base}/vehicle", indexes=self._times(t), columns=cols, recording=rec)
            points = rr.Points3D.columns(positions=pos)
            rr.send_columns(f"{base}/trajectory", indexes=self._times(t), columns=points, recording=rec)
            for part in self.poses:
                part.clear()
        self.last_flush = time.monotonic()

    def message(self, topic: str, t: int, m: dict[str, Any]) -> None:
        P = "/plots"
        if self.t0 is None:
            self.t0 = t
        if topic == "/imu":
            q = (float(m.get(f"orientation.{k}", 0.0 if k != "w" else 1.0)) for k in "xyzw")
            roll, pitch, yaw = rpy_of_quat(*q)
            self._scalar(f"{P}/attitude/roll/{LABEL}", t, math.degrees(roll))
            self._scalar(f"{P}/attitude/pitch/{LABEL}", t, math.degrees(pitch))
            self._scalar(f"{P}/heading/yaw/{LABEL}", t, math.degrees(yaw))
            for a in "xyz":
                self._scalar(f"{P}/rates/{a}/{LABEL}", t, float(m.get(f"angular_velocity.{a}", 0.0)))
                self._scalar(f"{P}/acceleration/{a}/{LABEL}", t, float(m.get(f"linear_acceleration.{a}", 0.0)))
        elif topic in ("/tracks/state", "/tracks/cmd"):
            kind = "measured" if topic == "/tracks/state" else "cmd"
            for side, v in zip(("left", "right"), m.get("velocity", [])[:2], strict=False):
                self._scalar(f"{P}/tracks/{kind}_{side}/{LABEL}", t, float(v))
        elif topic.startswith("/sonar/"):
            r = float(m.get("range", math.inf))
            if math.isfinite(r):
                self._scalar(f"{P}/sonar/{topic[-1]}/{LABEL}", t, r)
        elif topic == "/odom":
            pose = "pose.pose."
            self.poses[0].append(t)
            self.poses[1].append([float(m.get(f"{pose}position.{k}", 0.0)) for k in "xyz"])
            self.poses[2].append([float(m.get(f"{pose}orientation.{k}", 1.0 if k == "w" else 0.0)) for k in "xyzw"])
        elif topic == "/expert/decision":
            self._scalar(f"{P}/expert/condition/{LABEL}", t, float(m.get("condition", 0)))
            now = (int(m.get("condition", 0)), str(m.get("phase", "")))
            if self.phase != now:
                self.phase = now
                self.rr.set_time("source_time", timestamp=t * 1e-9, recording=self.rec)
                text = self.rr.TextLog(f"phase {now[1]} (condition {now[0]})", level="INFO")
                self.rr.log(f"/expert/{LABEL}", text, recording=self.rec)
        if time.monotonic() - self.last_flush >= self.FLUSH_S:
            self.flush()

    def stability(self, t: int, st: dict[str, Any], alarm: dict[str, Any] | None) -> None:
        self._scalar(f"/plots/dse/index/{LABEL}", t, float(st["dse"]))
        if alarm is not None:
            self.rr.set_time("source_time", timestamp=t * 1e-9, recording=self.rec)
            self.rr.log(
                "/stability/alarm",
                self.rr.TextLog(alarm["text"], level="WARN" if alarm["level"] else "INFO"),
                recording=self.rec,
            )

    def close(self) -> None:
        self.flush()
        self.rec.flush(timeout_sec=10.0)
        self.rec.disconnect()  # before the server goes: no "transport error" at the end
        if self.server is not None:
            from workbench.viz.serve import stop_server  # noqa: PLC0415

            stop_server(self.server)


class FoxgloveSink:
    """foxglove-sdk's WebSocket server on ``bind:port``: one channel per topic, CDR with the
    ros2msg schema the MCAP carries (Foxglove decodes both the same way)."""

    def __init__(self, bind: str = "127.0.0.1", port: int = 8765) -> None:
        try:
            import foxglove  # noqa: PLC0415
        except ImportError:
            raise LiveError(" needs foxglove-sdk: pip install 'tracked-workbench[live]'", param="foxglove") from None
        self.fg = foxglove
        try:
            self.server = foxglove.start_server(name="tracked-workbench live", host=bind, port=port)
        except Exception as err:  # the SDK raises its own error types
            raise LiveError(
                f": cannot serve on {bind}:{port} ({err}); choose another --foxglove-port", param="foxglove"
            ) from None
        self.channels: dict[str, Any] = {}
        self.port = self.server.port
        self.url = f"ws://{bind}:{self.port}"

    def _channel(self, topic: str) -> Any:
        ch = self.channels.get(topic)
        if ch is None:
            msgtype = TOPIC_BY_NAME[topic].msgtype
            schema = self.fg.Schema(name=msgtype, encoding="ros2msg", data=schema_text(msgtype).encode())
            ch = self.channels[topic] = self.fg.Channel(topic, schema=schema, message_encoding="cdr")
        return ch

    def scene(self, scenario: dict[str, Any]) -> None:
        """Foxglove gets the ROS 2 topics only; the simulator's scene has none."""

    def message(self, topic: str, t: int, m: dict[str, Any]) -> None:
        self._channel(topic).log(cdr.encode(TOPIC_BY_NAME[topic].msgtype, m), log_time=t)

    def stability(self, t: int, st: dict[str, Any], alarm: dict[str, Any] | None) -> None:
        self.message("/stability", t, st)
        if alarm is not None:
            self.message("/stability/alarm", t, alarm)

    def close(self) -> None:
        self.server.stop()


def open_sinks(
    config: Config,
    out: str | Path,
    view: list[str] | None = None,
    bind: str = "127.0.0.1",
    port: int = 9090,
    grpc_port: int = 9876,
    foxglove_port: int | None = None,
) -> list[RerunSink | FoxgloveSink]:
    """The viewers a live session feeds: rerun (``view``: ``["spawn"]``, ``["connect", URL]`` or
    ``["serve"]``) and Foxglove's WebSocket (``foxglove_port``); all or none (one that fails
    closes those already open)."""
    sinks: list[RerunSink | FoxgloveSink] = []
    try:
        if view:
            url = view[1] if len(view) > 1 else None
            sinks.append(RerunSink(view[0], str(out), url, bind, port, grpc_port, config))
        if foxglove_port is not None:
            sinks.append(FoxgloveSink(bind, foxglove_port))
    except BaseException:
        for s in sinks:
            s.close()
        raise
    return sinks


__all__ = ["LEVELS", "FoxgloveSink", "RerunSink", "open_sinks"]
