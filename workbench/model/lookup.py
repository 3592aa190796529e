"""The expert's own Table I lookup from the sonar features: what a memoryless rule scores.

From the window's last step: the groups whose range is <= L_T form a 5-bit pattern; the pattern's
condition (Table I, or its covering run) gives the row's track speeds, and a clear pattern gives
omega_s on both tracks. Algorithm I's phases (the turn's extension, the pass, the return) and the
stability derating are what this rule cannot see. Written as tensors (a 32-row table gathered by
the pattern) so it exports to ONNX like the networks.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from workbench.core.config import ExpertConfig
from workbench.core.expert import DECISIONS

_PAPER = ExpertConfig()


@dataclass(frozen=True)
class LookupConfig:
    trigger_distance_m: float = _PAPER.trigger_distance_m  # L_T
    omega_s: float = _PAPER.omega_s


class Lookup(nn.Module):
    def __init__(self, n_in: int, n_out: int, window: int, cfg: LookupConfig) -> None:
        super().__init__()
        rows = [
            (row.omega_l, row.omega_r) if row is not None else (cfg.omega_s, cfg.omega_s)
            for row in (DECISIONS[m] for m in range(32))
        ]
        self.register_buffer("table", torch.tensor(rows, dtype=torch.float32))
        self.register_buffer("bits", torch.tensor([1, 2, 4, 8, 16], dtype=torch.float32))
        self.trigger = cfg.trigger_distance_m
        # Set by ``calibrate``: how to undo the input normalisation and apply the output one.
        self.register_buffer("x_mean", torch.zeros(5))
        self.register_buffer("x_std", torch.ones(5))
        self.register_buffer("y_mean", torch.zeros(n_out))
        self.register_buffer("y_std", torch.ones(n_out))

    def calibrate(self, x_mean: torch.Tensor, x_std: torch.Tensor, y_mean: torch.Tensor, y_std: torch.Tensor) -> None:
        with torch.no_grad():
            self.get_buffer("x_mean").copy_(x_mean[:5])
            self.get_buffer("x_std").copy_(x_std[:5])
            self.get_buffer("y_mean").copy_(y_mean)
            self.get_buffer("y_std").copy_(y_std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = self.get_buffer
        ranges = x[:, -1, :5] * b("x_std") + b("x_mean")
        pattern = ((ranges <= self.trigger).float() * b("bits")).sum(dim=1).long()
        return (b("table")[pattern] - b("y_mean")) / b("y_std")
