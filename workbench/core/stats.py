"""Small statistics shared by the stages and apps."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # the percentiles a data set's stats give


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (95% by default) of a binomial proportion ``k / n``."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, mid - half), min(1.0, mid + half))


def summary_stats(v: np.ndarray) -> dict[str, Any]:
    """min, max, mean, std (sample), count and the 1/10/50/90/99th percentiles of ``v``
    (``(n,)`` or ``(n, k)``: then lists of k), as both data set formats store them."""
    a = np.asarray(v, dtype=np.float64)
    if a.shape[0] == 0:
        return {"count": 0}
    sd = np.std(a, axis=0, ddof=1) if a.shape[0] > 1 else np.zeros(a.shape[1:])
    out: dict[str, Any] = {
        "min": np.min(a, axis=0),
        "max": np.max(a, axis=0),
        "mean": np.mean(a, axis=0),
        "std": sd,
        "count": a.shape[0],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(a, q, axis=0)
    return {k: (x.tolist() if isinstance(x, np.ndarray) else x) for k, x in out.items()}


def allan_deviation(x: np.ndarray, rate_hz: float, taus_s: np.ndarray) -> np.ndarray:
    """The overlapping Allan deviation of the evenly sampled rate signal ``x`` at averaging
    times ``taus_s`` (IEEE Std 952): per tau of m samples, sqrt(sum (theta[k+2m] - 2 theta[k+m]
    + theta[k])^2 / (2 tau^2 (N - 2m))) over the integral theta; NaN where 2m exceeds the record."""
    theta = np.concatenate([[0.0], np.cumsum(np.asarray(x, dtype=np.float64))]) / rate_hz
    n = theta.size - 1
    out = np.full(len(taus_s), np.nan)
    for j, tau in enumerate(taus_s):
        m = round(float(tau) * rate_hz)
        if m < 1 or 2 * m > n:
            continue
        d = theta[2 * m :] - 2.0 * theta[m:-m] + theta[: -2 * m]
        t = m / rate_hz
        out[j] = math.sqrt(float(np.sum(d * d)) / (2.0 * t * t * d.size))
    return out


def savgol_weights(window: int, order: int, delta_s: float) -> np.ndarray:
    """(window, window) weights: row j, dotted with ``window`` evenly spaced samples (oldest
    first, ``delta_s`` apart), gives the first derivative at sample j of their least-squares
    polynomial of ``order`` (a Savitzky-Golay differentiator; row ``window // 2`` is scipy's
    ``savgol_coeffs(window, order, deriv=1, delta=delta_s, use="dot")``). Numpy only: scipy.signal
    takes 2-3 s to import, which every command that differentiates paid."""
    if window % 2 == 0 or window <= order:
        raise ValueError(f"a Savitzky-Golay window must be odd and longer than the order, got {window}, {order}")
    x = (np.arange(window) - window // 2) * delta_s
    coef = np.linalg.pinv(np.vander(x, order + 1, increasing=True))  # samples -> polynomial coefficients
    powers = np.arange(1, order + 1)
    slope = np.zeros((window, order + 1))
    slope[:, 1:] = powers * x[:, None] ** (powers - 1)  # coefficients -> derivative at each x
    return np.asarray(slope @ coef)


SAVGOL_BLOCK_ROWS = 262_144  # rows filtered at once (a long log's product is never held whole)


def savgol_derivative(
    v: np.ndarray, window: int, order: int, delta_s: float, out: np.ndarray | None = None
) -> np.ndarray:
    """d(v)/dt along axis 0 of ``v`` ((n,) or (n, k), n >= window): scipy's
    ``savgol_filter(v, window, order, deriv=1, delta=delta_s, axis=0)`` in its default mode
    ('interp': the first and last ``window // 2`` samples take the derivative of the polynomial
    fitted to the first or last window). Written to ``out`` (v's shape) where given. Computed
    ``SAVGOL_BLOCK_ROWS`` rows at a time: each row's value is the same floats as in one pass."""
    a = np.asarray(v, dtype=np.float64)
    n, h = a.shape[0], window // 2
    if n < window:
        raise ValueError(f"{n} samples are fewer than the window of {window}")
    w = savgol_weights(window, order, delta_s)
    out = np.empty_like(a) if out is None else out
    windows = np.lib.stride_tricks.sliding_window_view(a, window, axis=0)  # row i: samples i .. i + window - 1
    for start in range(0, n - 2 * h, SAVGOL_BLOCK_ROWS):
        stop = min(start + SAVGOL_BLOCK_ROWS, n - 2 * h)
        out[start + h : stop + h] = windows[start:stop] @ w[h]
    out[:h] = np.tensordot(w[:h], a[:window], axes=(1, 0))
    out[n - h :] = np.tensordot(w[window - h :], a[n - window :], axes=(1, 0))
    return out


def t95(dof: int) -> float:
    """The two-sided 95% quantile of Student's t with ``dof`` degrees of freedom (scipy.special's
    ``stdtrit``: the same number as ``scipy.stats.t.ppf(0.975, dof)`` without the 2 s of importing
    scipy.stats)."""
    from scipy.special import stdtrit  # noqa: PLC0415 - about 1 s to import, for the few callers

    return float(stdtrit(dof, 0.975))


def block_bootstrap_means(
    values: np.ndarray, block: int, reps: int = 2000, seed: int = 0, groups: np.ndarray | None = None
) -> np.ndarray:
    """The column means of ``reps`` moving-block resamples of the ordered rows of ``values``
    (``(n,)`` or ``(n, m)``; ``(reps,)`` or ``(reps, m)`` back): each resample is ``ceil(n /
    block)`` blocks of ``block`` consecutive rows drawn with replacement, the last cut to make ``n``
    rows, so that neighbours' correlation stays inside a block. ``groups``: a label per row; no
    block crosses two. Block sums come from one cumulative sum: memory ``reps x n / block``."""
    v = np.asarray(values, dtype=np.float64)
    flat = v.reshape(v.shape[0], -1)
    n = flat.shape[0]
    if n == 0:
        return np.full((reps, *v.shape[1:]), np.nan)
    g = np.zeros(n, dtype=np.int64) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    block = max(1, min(block, n))
    starts = np.nonzero(g[: n - block + 1] == g[block - 1 :])[0]
    if starts.size == 0:  # every group shorter than a block: single rows
        starts, block = np.arange(n, dtype=np.int64), 1
    k = -(-n // block)
    last = n - (k - 1) * block  # rows of the last, cut block
    c = np.vstack([np.zeros((1, flat.shape[1])), np.cumsum(flat, axis=0)])
    full, part = c[starts + block] - c[starts], c[starts + last] - c[starts]
    pick = np.random.default_rng(seed).choice(starts.size, size=(reps, k))
    out = np.stack([full[pick[:, :-1], j].sum(axis=1) + part[pick[:, -1], j] for j in range(flat.shape[1])], axis=1)
    return (out / n).reshape(reps, *v.shape[1:])
