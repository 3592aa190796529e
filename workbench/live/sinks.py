"""Where a live recording is watched: rerun (the same entity paths and blueprint as
``workbench view``) and, optionally, Foxglove through foxglove-sdk's WebSocket server, publishing
the same ROS 2 schemas as the MCAP."""

from __future__ import annotations

import math
from typing import Any

from workbench.core import cdr
from workbench.core.contract import TOPIC_BY_NAME, schema_text
from workbench.live.online import LEVELS
from workbench.live.sources import LiveError

LABEL = "live"


class RerunSink:
    """``mode``: "spawn" (a local viewer), "connect" (a running viewer at ``url``) or "serve"
    (a web viewer on ``bind`` only, 127.0.0.1 by default; the URL is printed)."""

    def __init__(
        self,
        mode: str,
        title: str,
        url: str | None = None,
        bind: str = "127.0.0.1",
        web_port: int = 9090,
        grpc_port: int = 9876,
    ) -> None:
        from workbench.viz.recording import APP_ID, _rr, blueprint  # noqa: PLC0415

        self.rr = rr = _rr()
        self.rec = rr.RecordingStream(APP_ID, recording_id=f"live-{title}")
        bp = blueprint(title, [LABEL])
        self.server: Any = None
        self.url = url
        if mode == "spawn":
            self.rec.spawn(default_blueprint=bp)
        elif mode == "connect":
            if not url:
                raise LiveError("--view connect needs a URL, e.g. --view connect rerun+http://127.0.0.1:9876/proxy")
            self.rec.connect_grpc(url, default_blueprint=bp)
        elif mode == "serve":
            from workbench.viz.serve import serve  # noqa: PLC0415

            self.server, self.url = serve(None, bind, web_port, grpc_port)
            host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
            self.rec.connect_grpc(f"rerun+http://{host}:{grpc_port}/proxy", default_blueprint=bp)
        else:
            raise LiveError(f"--view {mode!r}: use spawn, connect URL or serve")

    def _scalar(self, path: str, t: int, v: float) -> None:
        self.rr.set_time("source_time", timestamp=t * 1e-9, recording=self.rec)
        self.rr.log(path, self.rr.Scalars(v), recording=self.rec)

    def message(self, topic: str, t: int, m: dict[str, Any]) -> None:
        P = "/plots"
        if topic == "/imu":
            qx, qy, qz, qw = (float(m.get(f"orientation.{k}", 0.0 if k != "w" else 1.0)) for k in "xyzw")
            roll = math.degrees(math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)))
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx)))))
            yaw = math.degrees(math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
            self._scalar(f"{P}/attitude/roll/{LABEL}", t, roll)
            self._scalar(f"{P}/attitude/pitch/{LABEL}", t, pitch)
            self._scalar(f"{P}/heading/yaw/{LABEL}", t, yaw)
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

    def stability(self, t: int, st: dict[str, Any], alarm: dict[str, Any] | None) -> None:
        self._scalar(f"/plots/dse/index/{LABEL}", t, float(st["dse"]))
        if alarm is not None:
            self.rr.log(
                "/stability/alarm",
                self.rr.TextLog(alarm["text"], level="WARN" if alarm["level"] else "INFO"),
                recording=self.rec,
            )

    def close(self) -> None:
        self.rec.flush()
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
            raise LiveError("--foxglove needs foxglove-sdk: pip install 'tracked-workbench[live]'") from None
        self.fg = foxglove
        try:
            self.server = foxglove.start_server(name="tracked-workbench live", host=bind, port=port)
        except Exception as err:  # the SDK raises its own error types
            raise LiveError(
                f"--foxglove: cannot serve on {bind}:{port} ({err}); choose another --foxglove-port"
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

    def message(self, topic: str, t: int, m: dict[str, Any]) -> None:
        self._channel(topic).log(cdr.encode(TOPIC_BY_NAME[topic].msgtype, m), log_time=t)

    def stability(self, t: int, st: dict[str, Any], alarm: dict[str, Any] | None) -> None:
        self.message("/stability", t, st)
        if alarm is not None:
            self.message("/stability/alarm", t, alarm)

    def close(self) -> None:
        self.server.stop()


__all__ = ["LEVELS", "FoxgloveSink", "RerunSink"]
