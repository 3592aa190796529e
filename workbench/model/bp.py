"""The paper's BP baseline: a multilayer perceptron on the flattened window."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class BPConfig:
    hidden: int = 64
    layers: int = 2


class BP(nn.Module):
    def __init__(self, n_in: int, n_out: int, window: int, cfg: BPConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = n_in * window
        for _ in range(cfg.layers):
            layers += [nn.Linear(width, cfg.hidden), nn.Tanh()]
            width = cfg.hidden
        self.net = nn.Sequential(*layers, nn.Linear(width, n_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.flatten(1))
