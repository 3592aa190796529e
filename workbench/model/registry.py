"""The models by name: their config dataclasses, constructors, and how each is fitted."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any

from torch import nn

from workbench.core.errors import WorkbenchError
from workbench.model import bp, gru, lookup, lstm, lstm_cnn, ridge, rnn
from workbench.model.attention_lstm import AttentionLSTM, AttentionLSTMConfig


@dataclass(frozen=True)
class Spec:
    name: str
    label: str  # as Table V names it
    config: type
    build: Callable[[int, int, int, Any], nn.Module]
    fit: str  # "gradient" | "closed-form" | "rule"


SPECS: dict[str, Spec] = {
    s.name: s
    for s in (
        Spec("attention_lstm", "Attention-LSTM", AttentionLSTMConfig, AttentionLSTM, "gradient"),
        Spec("gru", "GRU", gru.GRUConfig, gru.build, "gradient"),
        Spec("lstm", "LSTM", lstm.LSTMConfig, lstm.build, "gradient"),
        Spec("lstm_cnn", "LSTM-CNN", lstm_cnn.LSTMCNNConfig, lstm_cnn.LSTMCNN, "gradient"),
        Spec("rnn", "RNN", rnn.RNNConfig, rnn.build, "gradient"),
        Spec("bp", "BP (MLP)", bp.BPConfig, bp.BP, "gradient"),
        Spec("ridge", "Ridge (window)", ridge.RidgeConfig, ridge.Ridge, "closed-form"),
        Spec("lookup", "Expert Table I lookup", lookup.LookupConfig, lookup.Lookup, "rule"),
    )
}


class ModelError(WorkbenchError):
    """A model, data set or checkpoint problem the user can fix; one line, no traceback."""


NETWORKS = tuple(n for n, s in SPECS.items() if s.fit == "gradient")


def spec(name: str) -> Spec:
    if name not in SPECS:
        raise ModelError(f"unknown model {name!r}; available: {', '.join(SPECS)}")
    return SPECS[name]


def config_to_dict(cfg: Any) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}


def config_from_dict(name: str, values: dict[str, Any]) -> Any:
    cls = spec(name).config
    known = {f.name for f in fields(cls)}
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in known})


def make_config(name: str, overrides: dict[str, Any] | None = None) -> Any:
    """The model's config with ``overrides`` (say ``{"hidden": 128}``) checked against its fields
    and cast to their types; an unknown key or a bad value is one clear error."""
    cls = spec(name).config
    if not overrides:
        return cls()
    kinds = {f.name: f.type for f in fields(cls)}
    values: dict[str, Any] = {}
    for key, raw in overrides.items():
        if key not in kinds:
            known = ", ".join(kinds) or "none"
            raise ModelError(f"{name} has no setting {key!r}; its settings: {known}")
        kind = str(kinds[key])
        try:
            value = float(raw) if "float" in kind else int(raw) if "int" in kind else raw
        except (TypeError, ValueError):
            raise ModelError(f"{name}: {key}={raw!r} is not a {kind}") from None
        if isinstance(value, int | float) and value < 0:
            raise ModelError(f"{name}: {key}={raw!r} must be >= 0")
        values[key] = value
    return cls(**values)


def build(name: str, n_in: int, n_out: int, window: int, cfg: Any = None) -> nn.Module:
    s = spec(name)
    return s.build(n_in, n_out, window, cfg if cfg is not None else s.config())
