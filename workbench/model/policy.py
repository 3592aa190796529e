"""A checkpoint as a ``Controller``: the learned model drives the simulator like the expert does.

The controller keeps its own window of observations, turned into the data set's features by the
same function the data set export uses (``workbench.core.features``): no echo -> the group's
maximum range, yaw relative to the course given at ``reset``, slope signed (downhill negative) in
rad, specific force in m/s^2. Until the
window fills, the first observation is repeated. Inference runs through ONNX Runtime when the
checkpoint has its ONNX export and onnxruntime is installed (it is several times faster at batch
1), else through torch.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from workbench.core.config import Config
from workbench.core.controller import Observation, TrackCommand
from workbench.core.features import ALL_FEATURES, FeatureStream
from workbench.model import onnx_io
from workbench.model.checkpoint import Checkpoint, ModelError, load

# What the simulator observes: the paper's 12 and the echo-memory extras.
KNOWN = ALL_FEATURES


class LearnedController:
    """Implements ``Controller`` with a trained checkpoint."""

    def __init__(self, checkpoint: str | Path | Checkpoint, config: Config | None = None, engine: str = "auto") -> None:
        self.ck = checkpoint if isinstance(checkpoint, Checkpoint) else load(checkpoint)
        unknown = [f for f in self.ck.features if f not in KNOWN]
        if unknown:
            raise ModelError(f"the checkpoint wants features {unknown} that the simulator does not observe")
        cfg = config or Config()
        self.max_ranges = tuple(g.max_range_m for g in cfg.sensors.sonar.groups())
        trigger = float(self.ck.meta.get("trigger_distance_m", cfg.expert.trigger_distance_m))
        self.stream = FeatureStream(self.ck.features, self.max_ranges, trigger)
        self.window = self.ck.window
        self.session: Any = None
        self.torch_policy: Any = None
        onnx_path = self.ck.path.with_name("model.onnx") if self.ck.path is not None else None
        if engine in ("auto", "onnx") and onnx_path is not None and onnx_path.is_file():
            self.session = onnx_io.verified_session(self.ck, onnx_path)
        if self.session is None:
            if engine == "onnx":
                raise ModelError("ONNX inference needs model.onnx beside the checkpoint and onnxruntime installed")
            self.torch_policy = self.ck.policy()
        self.engine = "onnx" if self.session is not None else "torch"
        self.buf: deque[np.ndarray] = deque(maxlen=self.window)

    def reset(self, initial_heading: float) -> None:
        self.stream.reset(initial_heading)
        self.buf.clear()

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Raw features ``(B, T, 12)`` float32 -> drive-wheel speeds ``(B, 2)``."""
        if self.session is not None:
            return np.asarray(self.session.run(None, {"features": x})[0])
        with torch.inference_mode():
            return np.asarray(self.torch_policy(torch.from_numpy(x)).numpy())

    def step(self, obs: Observation) -> TrackCommand:
        self.buf.append(self.stream.row(obs))
        while len(self.buf) < self.window:
            self.buf.appendleft(self.buf[0])
        y = self.predict(np.asarray(self.buf, dtype=np.float32)[None])[0]
        return TrackCommand(float(y[0]), float(y[1]), None)
