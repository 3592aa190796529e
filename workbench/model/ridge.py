"""Ridge regression on the flattened window: a non-neural floor for Table V.

Fitted in closed form, ``W = (X'X + lambda I)^-1 X'Y`` on the training windows, with ``lambda``
chosen from a fixed grid on the validation runs; stored as the weights of one linear layer so it
shares the checkpoint, ONNX and controller paths with the networks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class RidgeConfig:
    lambdas: tuple[float, ...] = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)


class Ridge(nn.Module):
    def __init__(self, n_in: int, n_out: int, window: int, cfg: RidgeConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.linear = nn.Linear(n_in * window, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x.flatten(1))

    def fit(self, x: np.ndarray, y: np.ndarray, xv: np.ndarray, yv: np.ndarray) -> dict[str, float]:
        """Solve for every lambda, keep the one with the lowest validation MSE."""
        a = np.c_[x.reshape(len(x), -1).astype(np.float64), np.ones(len(x))]
        av = np.c_[xv.reshape(len(xv), -1).astype(np.float64), np.ones(len(xv))]
        gram, rhs = a.T @ a, a.T @ y.astype(np.float64)
        best: tuple[float, float, np.ndarray] | None = None
        for lam in self.cfg.lambdas:
            reg = lam * np.eye(gram.shape[0])
            reg[-1, -1] = 0.0  # the bias is not shrunk
            w = np.linalg.solve(gram + reg, rhs)
            mse = float(np.mean((av @ w - yv) ** 2))
            if best is None or mse < best[1]:
                best = (lam, mse, w)
        assert best is not None
        lam, mse, w = best
        with torch.no_grad():
            self.linear.weight.copy_(torch.from_numpy(w[:-1].T.astype(np.float32)))
            self.linear.bias.copy_(torch.from_numpy(w[-1].astype(np.float32)))
        return {"lambda": lam, "val_loss": mse}
