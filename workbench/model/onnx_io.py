"""ONNX export of a ``Policy`` (raw features in, rad/s out) with the checkpoint's metadata, and
ONNX Runtime sessions pinned to one thread."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from workbench.core.files import atomic_file
from workbench.model.checkpoint import Checkpoint
from workbench.model.registry import ModelError


def export(ck: Checkpoint, path: Path) -> Path | None:
    """Write ``path`` (atomically); ``None`` when the onnx package is not installed."""
    try:
        import onnx  # noqa: PLC0415 - optional: the 'model' extra brings it
    except ImportError:
        return None
    policy = ck.policy()
    x = torch.zeros(1, ck.window, len(ck.features))
    with atomic_file(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter announces its successor
        torch.onnx.export(
            policy,
            (x,),
            str(tmp),
            dynamo=False,
            input_names=["features"],
            output_names=["omega"],
            dynamic_axes={"features": {0: "batch"}, "omega": {0: "batch"}},
        )
        proto = onnx.load(str(tmp))
        meta = {"format": "tracked-workbench/onnx", "model": ck.model, "config": ck.config, **ck.meta}
        for k, v in meta.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = k, v if isinstance(v, str) else json.dumps(v)
        onnx.save(proto, str(tmp))
    return path


def session(path: Path) -> Any:
    """An ONNX Runtime session on one thread, or ``None`` without onnxruntime."""
    try:
        import onnxruntime as ort  # noqa: PLC0415 - optional
    except ImportError:
        return None
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def metadata(path: Path) -> dict[str, Any]:
    sess = session(path)
    if sess is None:
        return {}
    out: dict[str, Any] = {}
    for k, v in sess.get_modelmeta().custom_metadata_map.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def verified_session(ck: Checkpoint, path: Path) -> Any:
    """A session for the ``model.onnx`` beside a checkpoint, only if it is that checkpoint's export:
    its metadata must name the same model, features, window, statistics and training runs, and
    its outputs on a fixed probe input must match the checkpoint's own (torch) to 1e-3 rad/s.
    ``None`` without onnxruntime; anything else is one ``ModelError`` line."""
    try:
        sess = session(path)
    except Exception as err:  # onnxruntime raises its own types for a damaged file
        first = str(err).strip().splitlines()[0][:160] if str(err).strip() else type(err).__name__
        raise ModelError(f"{path}: not a readable ONNX model ({first}); delete it or train again") from None
    if sess is None:
        return None
    meta: dict[str, Any] = {}
    for k, v in sess.get_modelmeta().custom_metadata_map.items():
        try:
            meta[k] = json.loads(v)
        except ValueError:
            meta[k] = v
    want = {"format": "tracked-workbench/onnx", "model": ck.model, "features": ck.features, "window": ck.window}
    for key in ("train_runs", "seed", "slope_class", "rate_hz"):
        if key in ck.meta:
            want[key] = ck.meta[key]
    for key, value in want.items():
        if meta.get(key) != value:
            raise ModelError(
                f"{path}: this ONNX model is not the export of {ck.path} ({key} differs); delete it or train again"
            )
    # the same numbers: a probe window spread around the training statistics
    mu, sd = ck.stats["x_mean"].numpy(), ck.stats["x_std"].numpy()
    steps = np.arange(ck.window, dtype=np.float32)[:, None]
    probe = (mu + sd * np.sin(0.7 * steps + np.arange(mu.size, dtype=np.float32))).astype(np.float32)[None]
    inputs, outputs = sess.get_inputs(), sess.get_outputs()
    shape = list(inputs[0].shape) if len(inputs) == 1 else []
    if len(inputs) != 1 or inputs[0].name != "features" or len(outputs) != 1 or len(shape) != 3:
        names = ", ".join(f"{i.name}{list(i.shape)}" for i in inputs)
        raise ModelError(
            f"{path}: its graph does not match its metadata (inputs {names or 'none'}, {len(outputs)} outputs; the "
            "export has one input 'features' [batch, window, features] and one output); delete it or train again"
        )
    for got_dim, want_dim in zip(shape[1:], (ck.window, len(ck.features)), strict=True):
        if isinstance(got_dim, int) and got_dim != want_dim:
            raise ModelError(
                f"{path}: its input is {shape}, the checkpoint's windows are [batch, {ck.window}, {len(ck.features)}]; "
                "delete it or train again"
            )
    with torch.inference_mode():
        ref = ck.policy()(torch.from_numpy(probe)).numpy()
    try:
        got = np.asarray(sess.run(None, {"features": probe})[0])
    except Exception as err:  # onnxruntime's own error types for a graph that cannot run on the probe
        first = str(err).strip().splitlines()[0][:160] if str(err).strip() else type(err).__name__
        raise ModelError(
            f"{path}: this ONNX model does not run on the checkpoint's inputs ({first}); delete it"
        ) from None
    if got.shape != ref.shape or not np.allclose(got, ref, atol=1e-3, rtol=1e-4):
        raise ModelError(
            f"{path}: this ONNX model's outputs differ from {ck.path}'s on a probe input; delete it or train again"
        )
    return sess
