"""Clock alignment from shared motion: the offset and drift between two clocks that saw one motion.

Two signals of the same motion (a gyro's yaw rate and an odometry's, a wheel-speed difference, a
GNSS course rate) are put on one grid, each detrended (a 2 s moving mean removed) and scaled to
unit variance, and cross-correlated over every lag up to ``max_offset_s`` (FFT, normalised by
the overlap at each lag). The best lag, refined with a parabola through the peak, is the coarse
offset; then the overlap is cut into windows, each window's lag is found the same way near the
coarse one, and a straight line through the window lags (Huber-weighted: a stray window counts less) gives the offset and the drift, with
95% intervals from the line's residuals.

It refuses, and says why, where the motion is too weak to time anything (a vehicle at rest), where
the signals do not look alike at any lag (no shared motion: another vehicle, or another day), and
where a second lag correlates almost as well as the best one (periodic motion: the offset is
ambiguous).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from workbench.core.stats import t95

GRID_S = 0.01  # the common grid: 100 Hz
DETREND_S = 2.0  # moving mean removed before correlating
MIN_OVERLAP_S = 10.0
MIN_R = 0.5  # below this no lag is believed (chance matches reached 0.34, true ones 0.98: docs/decisions.md)
Z_NEEDED = 6.0  # the best correlation must be this many standard errors (1 / sqrt(independent samples)): the best of ~10^5 lags of unrelated signals reaches about 5
PROMINENCE = 1.5  # and this many times the next peak
AMBIGUOUS = 0.9  # a second peak this close to the best (and 1 s or more away): periodic
WINDOW_S = 20.0  # windows for the drift
CLIP = 5.0  # robust z-scores beyond this are clipped
HUBER_K = 1.345  # the drift line's Huber threshold, in robust standard deviations (95% efficient)
HUBER_ROUNDS = 10


@dataclass(frozen=True)
class Signal:
    """One clock's view of a motion: times (int64 ns on that clock), values, and what it is."""

    t: np.ndarray
    v: np.ndarray
    name: str
    strength: float = 0.0  # the motion's size (std of the values), for the "at rest" test
    at_rest_below: float = 0.02  # std under which this kind of signal shows no motion

    @property
    def period_s(self) -> float:
        return float(np.median(np.diff(self.t))) / 1e9 if self.t.size > 1 else math.inf


@dataclass(frozen=True)
class Alignment:
    """``t_ref = t_other + offset_ns + drift_ppm * 1e-6 * (t_other - origin_ns)``, or a refusal."""

    ok: bool
    reason: str
    ref: str
    other: str
    offset_ns: int = 0
    offset_ci_ns: int = 0
    drift_ppm: float = 0.0
    drift_ci_ppm: float | None = None
    origin_ns: int = 0  # the other clock's first time: the drift acts from there
    r: float = 0.0
    second_r: float = 0.0
    windows: int = 0
    overlap_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    def apply(self, t_other: np.ndarray) -> np.ndarray:
        t = np.asarray(t_other, dtype=np.int64)
        drift = np.round((t - self.origin_ns).astype(np.float64) * self.drift_ppm * 1e-6).astype(np.int64)
        return t + self.offset_ns + drift

    def to_json(self) -> dict[str, object]:
        return {
            "ok": self.ok,
            "reason": self.reason,
            "reference": self.ref,
            "signal": self.other,
            "offset_s": self.offset_ns / 1e9,
            "offset_ci_s": self.offset_ci_ns / 1e9,
            "drift_ppm": self.drift_ppm,
            "drift_ci_ppm": self.drift_ci_ppm,
            "origin_ns": self.origin_ns,
            "correlation": self.r,
            "second_peak": self.second_r,
            "windows": self.windows,
            "overlap_s": self.overlap_s,
            "notes": list(self.notes),
        }


def _grid(sig: Signal, t0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The signal on the grid t0 + k GRID_S (k < n): detrended, unit variance, 0 outside its
    samples and across gaps; and the mask of grid points it covers."""
    tg = t0 + np.arange(n, dtype=np.int64) * int(GRID_S * 1e9)
    ts = (sig.t - t0).astype(np.float64)
    x = np.interp((tg - t0).astype(np.float64), ts, sig.v.astype(np.float64))
    inside = (tg >= sig.t[0]) & (tg <= sig.t[-1])
    # a grid point farther than 0.5 s (or 3 sample periods) from any sample is a gap
    gap = max(0.5, 3 * sig.period_s)
    k = np.searchsorted(sig.t, tg)
    near = np.minimum(
        np.abs(tg - sig.t[np.clip(k, 0, sig.t.size - 1)]), np.abs(tg - sig.t[np.clip(k - 1, 0, sig.t.size - 1)])
    )
    mask = inside & (near <= gap * 1e9)
    w = max(1, int(DETREND_S / GRID_S))
    x = np.where(mask, x, 0.0)
    m = mask.astype(np.float64)
    c = np.convolve(x, np.ones(w), "same") / np.maximum(np.convolve(m, np.ones(w), "same"), 1.0)
    x = np.where(mask, x - c, 0.0)
    # robust scale (a median absolute deviation), outliers clipped: one wild sample (a glitch
    # of 100 rad/s in an odometry) must not decide the correlation
    mad = 1.4826 * float(np.median(np.abs(x[mask]))) if mask.any() else 0.0
    if mad <= 0:
        sd = float(x[mask].std()) if mask.any() else 0.0
        return (x / sd if sd > 0 else x), m
    return np.clip(x / mad, -CLIP, CLIP), m


def _xcorr(
    a: np.ndarray, ma: np.ndarray, b: np.ndarray, mb: np.ndarray, max_lag: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Normalised cross-correlation r[lag] = corr(a[i], b[i - lag]) for lags -max_lag..max_lag,
    and the overlap (grid points) at each lag."""
    n = a.size + b.size
    size = 1 << (n - 1).bit_length()
    fa, fb = np.fft.rfft(a, size), np.fft.rfft(b, size)
    fma, fmb = np.fft.rfft(ma, size), np.fft.rfft(mb, size)
    num = np.fft.irfft(fa * np.conj(fb), size)
    cnt = np.fft.irfft(fma * np.conj(fmb), size)
    saa = np.fft.irfft(np.fft.rfft(a * a, size) * np.conj(fmb), size)
    sbb = np.fft.irfft(fma * np.conj(np.fft.rfft(b * b, size)), size)
    max_lag = min(max_lag, a.size - 1, b.size - 1)  # beyond that nothing overlaps (and the FFT would wrap)
    lags = np.arange(-max_lag, max_lag + 1)
    idx = lags % size
    cnt_l = np.round(cnt[idx])
    den = np.sqrt(np.maximum(saa[idx], 1e-12) * np.maximum(sbb[idx], 1e-12))
    r = np.where(cnt_l > 0, num[idx] / den, 0.0)
    return r, cnt_l, max_lag


def _decorrelation(x: np.ndarray, m: np.ndarray) -> float:
    """Grid points until the signal's autocorrelation falls below 1/2 (at least 1)."""
    size = 1 << (2 * x.size - 1).bit_length()
    f = np.fft.rfft(x, size)
    ac = np.fft.irfft(f * np.conj(f), size)[: min(x.size, int(30 / GRID_S))]
    if ac[0] <= 0:
        return 1.0
    below = np.flatnonzero(ac / ac[0] < 0.5)
    return float(max(1, below[0])) if below.size else float(ac.size)


def _peak(r: np.ndarray, i: int) -> float:
    """Sub-sample position of the peak at i (a parabola through i - 1, i, i + 1)."""
    if 0 < i < r.size - 1:
        y0, y1, y2 = r[i - 1], r[i], r[i + 1]
        d = y0 - 2 * y1 + y2
        if d != 0:
            return i + 0.5 * (y0 - y2) / d
    return float(i)


def align(ref: Signal, other: Signal, max_offset_s: float = 900.0) -> Alignment:
    """The offset and drift that put ``other``'s clock on ``ref``'s (see the module)."""
    base = Alignment(False, "", ref.name, other.name)
    for s in (ref, other):
        if s.t.size < 20:
            return _refuse(base, f"{s.name} has {s.t.size} samples: too few to time anything")
        if s.strength < s.at_rest_below:
            return _refuse(
                base,
                f"{s.name} shows no motion to align on (std {s.strength:.4f} < {s.at_rest_below}): "
                "a vehicle at rest; give the offset in the manifest ([[file]] clock_offset_s)",
            )
    # Clocks of one kind (both on the epoch) are searched around zero offset; clocks far apart (a
    # boot clock against the epoch) are first placed start to start and searched over the
    # reference's whole span.
    prior = 0
    if abs(int(ref.t[0]) - int(other.t[0])) > max_offset_s * 1e9:
        prior = int(ref.t[0]) - int(other.t[0])
        max_offset_s = max(max_offset_s, (int(ref.t[-1]) - int(ref.t[0])) / 1e9)
    shifted = Signal(other.t + prior, other.v, other.name, other.strength, other.at_rest_below)
    res = _align(ref, shifted, max_offset_s)
    if not res.ok or not prior:
        return res
    return Alignment(
        True,
        res.reason,
        res.ref,
        res.other,
        res.offset_ns + prior,
        res.offset_ci_ns,
        res.drift_ppm,
        res.drift_ci_ppm,
        int(other.t[0]),
        res.r,
        res.second_r,
        res.windows,
        res.overlap_s,
        [*res.notes, f"the clocks were {prior / 1e9:.3f} s apart start to start (another epoch)"],
    )


def _align(ref: Signal, other: Signal, max_offset_s: float) -> Alignment:
    base = Alignment(False, "", ref.name, other.name)
    max_lag = int(max_offset_s / GRID_S)
    # both on one grid in the reference's time, the other placed at zero offset; lags search the rest
    t0 = int(min(ref.t[0], other.t[0]))
    n = int((max(ref.t[-1], other.t[-1]) - t0) / (GRID_S * 1e9)) + 2
    a, ma = _grid(ref, t0, n)
    b, mb = _grid(other, t0, n)
    r, cnt, max_lag = _xcorr(a, ma, b, mb, max_lag)
    # a lag counts where the two overlap by half the shorter one (and 10 s): a short overlap of
    # smooth signals correlates well by chance
    need = max(MIN_OVERLAP_S / GRID_S, 0.5 * min(ma.sum(), mb.sum()))
    ok_lag = cnt >= need
    if not ok_lag.any():
        return _refuse(
            base, f"the two overlap by less than {need * GRID_S:.0f} s at every offset within {max_offset_s:g} s"
        )
    score = np.where(ok_lag, np.abs(r), 0.0)
    i = int(np.argmax(score))
    best = float(r[i])
    # the best other peak: a local maximum 1 s or more away (not the main peak's shoulder)
    local = np.zeros(score.size, dtype=bool)
    local[1:-1] = (score[1:-1] >= score[:-2]) & (score[1:-1] >= score[2:])
    far = local & (np.abs(np.arange(r.size) - i) >= int(1.0 / GRID_S))
    second = float(score[far].max()) if far.any() else 0.0
    base = Alignment(False, "", ref.name, other.name, r=abs(best), second_r=second, overlap_s=float(cnt[i] * GRID_S))
    # how many independent samples the overlap holds: its length over the signals' correlation time
    n_eff = float(cnt[i]) / max(_decorrelation(a, ma), _decorrelation(b, mb))
    doubt = _doubt(abs(best), second, n_eff)
    if doubt is not None:
        return _refuse(base, doubt)
    sign = 1.0 if best > 0 else -1.0
    lag0 = (_peak(score, i) - max_lag) * GRID_S  # other shifted by +lag matches ref
    # the drift: window lags near the coarse one
    lo = max(float(ref.t[0]), float(other.t[0]) + lag0 * 1e9)
    hi = min(float(ref.t[-1]), float(other.t[-1]) + lag0 * 1e9)
    span = (hi - lo) / 1e9
    centres, lags = _window_lags(ref, other, lag0, sign, lo, hi)
    notes = []
    if len(lags) >= 3:
        coef, cov = _robust_line(np.array(centres), np.array(lags))
        tq = t95(max(1, len(lags) - 2))
        offset_s, drift = float(coef[0]), float(coef[1])
        off_ci = tq * math.sqrt(max(cov[0, 0], 0.0))
        drift_ci = tq * math.sqrt(max(cov[1, 1], 0.0)) * 1e6
        windows = len(lags)
    else:
        offset_s, drift, off_ci, drift_ci, windows = lag0, 0.0, GRID_S, None, 0
        notes.append(f"{span:.0f} s of overlap: too short for {3} windows of {WINDOW_S:g} s, so no drift is estimated")
    floor = 0.5 * max(ref.period_s, other.period_s)  # no interval finer than the slower stream allows
    return Alignment(
        True,
        "",
        ref.name,
        other.name,
        round(offset_s * 1e9),
        round(max(off_ci, 0.0) * 1e9),
        drift * 1e6,
        drift_ci,
        int(other.t[0]),
        abs(best),
        second,
        windows,
        float(cnt[i] * GRID_S),
        [*notes, f"sign {'+' if sign > 0 else '-'}", f"resolution {floor * 1e3:.1f} ms (half the slower period)"],
    )


def _doubt(best: float, second: float, n_eff: float) -> str | None:
    """Why a correlation peak of ``best`` (the next peak ``second``, over ``n_eff`` independent
    samples) gives no offset to trust; None where it does."""
    need_r = max(MIN_R, Z_NEEDED / math.sqrt(max(n_eff, 1.0)))
    if best < need_r:
        return (
            f"no shared motion: the best correlation is {best:.2f} at any offset, below the {need_r:.2f} "
            f"that {n_eff:.0f} independent samples of overlap need"
        )
    if second > 0 and best < PROMINENCE * second:
        return (
            f"no clear offset: the best correlation {best:.2f} is less than {PROMINENCE:g} times the next "
            f"peak's {second:.2f}"
        )
    if second > AMBIGUOUS * best:
        return (
            f"periodic motion: a lag 1 s or more away correlates {second:.2f} against the best {best:.2f}, "
            "so the offset is ambiguous"
        )
    return None


def _window_lags(
    ref: Signal, other: Signal, lag0: float, sign: float, lo: float, hi: float
) -> tuple[list[float], list[float]]:
    """The lag of each WINDOW_S window of the overlap [lo, hi] (ns), searched within 0.5 s of the
    coarse lag ``lag0`` (s); (window centres on the other's clock from its start, lags), both s."""
    k = int((hi - lo) / 1e9 // WINDOW_S)
    centres: list[float] = []
    lags: list[float] = []
    if k < 3:
        return centres, lags
    edges = np.linspace(lo, hi, k + 1)
    for a_, b_ in itertools.pairwise(edges):
        sel_r = (ref.t >= a_) & (ref.t < b_)
        sel_o = (other.t + lag0 * 1e9 >= a_ - 1e9) & (other.t + lag0 * 1e9 < b_ + 1e9)
        if sel_r.sum() < 20 or sel_o.sum() < 20:
            continue
        rw = Signal(ref.t[sel_r], ref.v[sel_r], ref.name, 1.0)
        ow = Signal(other.t[sel_o] + int(lag0 * 1e9), other.v[sel_o], other.name, 1.0)
        w0 = int(a_) - int(2e9)
        wn = int((b_ - a_) / (GRID_S * 1e9)) + int(4 / GRID_S)
        xa, xma = _grid(rw, w0, wn)
        xb, xmb = _grid(ow, w0, wn)
        rr, cc, wl = _xcorr(xa, xma, xb, xmb, int(0.5 / GRID_S))
        rr = np.where(cc >= 5 / GRID_S, rr * sign, -np.inf)
        j = int(np.argmax(rr))
        if not np.isfinite(rr[j]) or rr[j] < MIN_R:
            continue
        lags.append(lag0 + (_peak(rr, j) - wl) * GRID_S)
        centres.append(((a_ + b_) / 2 - lag0 * 1e9 - float(other.t[0])) / 1e9)  # on the other's clock, from its start
    return centres, lags


def _robust_line(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A straight line through the window lags, (intercept, slope) and their covariance, fitted
    with Huber weights (iteratively reweighted least squares, the scale a median absolute
    deviation): a window whose lag a stop or a run's boundary pulled off the line (by a few ms)
    counts less instead of tilting the drift."""
    A = np.column_stack([np.ones_like(x), x])
    w = np.ones_like(y)
    for _ in range(HUBER_ROUNDS):
        sw = np.sqrt(w)
        coef, *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
        res = y - A @ coef
        scale = 1.4826 * float(np.median(np.abs(res - np.median(res))))
        if scale <= 0:
            break
        u = np.abs(res) / (HUBER_K * scale)
        w = np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-12))
    res = y - A @ coef
    dof = max(1, y.size - 2)
    s2 = float(w @ (res * res)) / dof
    return coef, s2 * np.linalg.inv(A.T @ (A * w[:, None]))


def _refuse(base: Alignment, reason: str) -> Alignment:
    return Alignment(False, reason, base.ref, base.other, r=base.r, second_r=base.second_r, overlap_s=base.overlap_s)


__all__ = ["Alignment", "Signal", "align"]
