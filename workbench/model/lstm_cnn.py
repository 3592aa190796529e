"""The paper's LSTM-CNN baseline: Conv1d layers over time, then an LSTM read out at its last step."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class LSTMCNNConfig:
    channels: int = 32
    kernel: int = 3
    conv_layers: int = 2
    hidden: int = 64


class LSTMCNN(nn.Module):
    def __init__(self, n_in: int, n_out: int, window: int, cfg: LSTMCNNConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = n_in
        for _ in range(cfg.conv_layers):
            layers += [nn.Conv1d(width, cfg.channels, cfg.kernel, padding=cfg.kernel // 2), nn.ReLU()]
            width = cfg.channels
        self.conv = nn.Sequential(*layers)
        self.lstm = nn.LSTM(width, cfg.hidden, batch_first=True)
        self.out = nn.Linear(cfg.hidden, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.conv(x.transpose(1, 2)).transpose(1, 2)
        seq, _ = self.lstm(z)
        return self.out(seq[:, -1])
