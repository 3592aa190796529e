"""Attention-LSTM in the manner of DA-RNN (Qin et al. 2017), without feedback of past outputs.

Input attention: at step t every feature k gets a score from the encoder state (h, c) and that
feature's whole window, ``e_tk = v_e . tanh(W_e [h; c] + U_e x_k)``; the softmax over the 12
features (``alpha``) weights the step's input before the LSTM cell sees it, scaled by the feature
count so that uniform attention passes the input unchanged (DA-RNN's unscaled weights shrink every
input twelvefold; validation loss was worse that way). Temporal attention:
the last hidden state queries all hidden states, ``l_i = v_d . tanh(W_d h_T + U_d h_i)``; the
softmax over steps (``beta``) forms a context vector, and the output layer reads ``[context; h_T]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class AttentionLSTMConfig:
    hidden: int = 64
    attention: int = 32  # width of both attention scorers
    dropout: float = 0.0  # on [context; h_T] before the output layer, in training only


class AttentionLSTM(nn.Module):
    def __init__(self, n_in: int, n_out: int, window: int, cfg: AttentionLSTMConfig) -> None:
        super().__init__()
        h, a = cfg.hidden, cfg.attention
        self.hidden = h
        self.n_in = n_in
        self.w_e = nn.Linear(2 * h, window)  # DA-RNN scores in the window's own width
        self.u_e = nn.Linear(window, window, bias=False)
        self.v_e = nn.Linear(window, 1, bias=False)
        self.cell = nn.LSTMCell(n_in, h)
        self.w_d = nn.Linear(h, a)
        self.u_d = nn.Linear(h, a, bias=False)
        self.v_d = nn.Linear(a, 1, bias=False)
        self.drop = nn.Dropout(cfg.dropout)
        self.out = nn.Linear(2 * h, n_out)

    def attend(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Outputs ``(B, n_out)``, input attention ``alpha (B, T, n_in)``, temporal ``beta (B, T)``."""
        b, t, _ = x.shape
        h = x.new_zeros(b, self.hidden)
        c = x.new_zeros(b, self.hidden)
        series = self.u_e(x.transpose(1, 2))  # (B, n_in, T): each feature's window, projected once
        hs, alphas = [], []
        for i in range(t):
            q = self.w_e(torch.cat([h, c], dim=1)).unsqueeze(1)  # (B, 1, T)
            alpha = torch.softmax(self.v_e(torch.tanh(q + series)).squeeze(2), dim=1)  # (B, n_in)
            h, c = self.cell(alpha * x[:, i] * self.n_in, (h, c))
            hs.append(h)
            alphas.append(alpha)
        states = torch.stack(hs, dim=1)  # (B, T, H)
        score = self.v_d(torch.tanh(self.w_d(h).unsqueeze(1) + self.u_d(states))).squeeze(2)
        beta = torch.softmax(score, dim=1)
        context = (beta.unsqueeze(2) * states).sum(dim=1)
        return self.out(self.drop(torch.cat([context, h], dim=1))), torch.stack(alphas, dim=1), beta

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.attend(x)[0]
