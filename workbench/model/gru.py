"""The paper's GRU baseline: a GRU over the window, read out at its last step."""

from __future__ import annotations

from dataclasses import dataclass

from workbench.model._sequence import Recurrent


@dataclass(frozen=True)
class GRUConfig:
    hidden: int = 64
    layers: int = 1


def build(n_in: int, n_out: int, window: int, cfg: GRUConfig) -> Recurrent:
    return Recurrent("gru", n_in, n_out, cfg.hidden, cfg.layers)
