"""The paper's RNN baseline: a RNN over the window, read out at its last step."""

from __future__ import annotations

from dataclasses import dataclass

from workbench.model._sequence import Recurrent


@dataclass(frozen=True)
class RNNConfig:
    hidden: int = 64
    layers: int = 1


def build(n_in: int, n_out: int, window: int, cfg: RNNConfig) -> Recurrent:
    return Recurrent("rnn", n_in, n_out, cfg.hidden, cfg.layers)
