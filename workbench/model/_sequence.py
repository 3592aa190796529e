"""The recurrent baselines' shared body: a stacked RNN, GRU or LSTM read out at its last step."""

from __future__ import annotations

import torch
from torch import nn

CELLS = {"rnn": nn.RNN, "gru": nn.GRU, "lstm": nn.LSTM}


class Recurrent(nn.Module):
    def __init__(self, kind: str, n_in: int, n_out: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.rnn = CELLS[kind](n_in, hidden, num_layers=layers, batch_first=True)
        self.out = nn.Linear(hidden, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        seq, _ = self.rnn(x)
        return self.out(seq[:, -1])
