"""ONNX export of a ``Policy`` (raw features in, rad/s out) with the checkpoint's metadata, and
ONNX Runtime sessions pinned to one thread."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import torch

from workbench.model.checkpoint import Checkpoint


def export(ck: Checkpoint, path: Path) -> Path | None:
    """Write ``path`` (atomically); ``None`` when the onnx package is not installed."""
    try:
        import onnx  # noqa: PLC0415 - optional: the 'model' extra brings it
    except ImportError:
        return None
    policy = ck.policy()
    x = torch.zeros(1, ck.window, len(ck.features))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with warnings.catch_warnings():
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
    os.replace(tmp, path)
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
