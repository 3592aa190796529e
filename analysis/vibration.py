"""The vibration a run's IMU felt: the vertical specific force's spectrum (Welch), its RMS around
gravity, the strongest peaks, and the frequency at which track links pass for the run's speed.

A tracked vehicle's own excitation shows at the link-passing frequency, speed / link pitch (and
its harmonics); structure and drivetrain resonances at fixed frequencies whatever the speed. For a
simulated run the pitch is the configured vehicle's sprocket pitch (``[vehicle] sprocket_teeth``
and the drive sprocket's radius); a field log's must be given (no log says it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal

from analysis.compare import read_run
from analysis.frames import AnalysisError, topic_frame
from workbench.core.config import Config
from workbench.core.plots import pyplot, save_figure

WINDOW_S = 2.0  # Welch segment length: 0.5 Hz resolution
PEAKS = 5  # the strongest peaks reported
MOVING_MPS = 0.05  # the speed above which the vehicle counts as moving (as analysis.compare does)


@dataclass(frozen=True)
class Spectrum:
    """One run's vertical vibration."""

    run: str
    rate_hz: float
    seconds: float
    rms_mps2: float  # of the vertical specific force around its mean
    peaks_hz: list[float]  # the strongest PSD peaks, strongest first
    peak_psd: list[float]  # their PSD, (m/s^2)^2/Hz
    speed_source: str | None
    speed_median_mps: float | None  # over the moving samples
    link_pitch_m: float | None
    link_hz: float | None  # speed_median / link_pitch
    freqs_hz: list[float] = field(repr=False, default_factory=list)
    psd: list[float] = field(repr=False, default_factory=list)
    warnings: list[str] = field(default_factory=list)


def link_pitch(config: Config) -> float | None:
    """The track's link pitch from the sprocket: 2 R sin(pi / z), R the pitch radius whose mean
    belt speed is omega r (as sims.physics builds it); None for a smooth belt (no teeth)."""
    z = config.vehicle.sprocket_teeth
    if not z:
        return None
    tooth = math.pi / z
    radius = config.drive_wheel_radius_m / (math.sin(tooth) / tooth)
    return 2.0 * radius * math.sin(tooth)


def spectrum(path: str | Path, config: Config, pitch_m: float | None = None) -> Spectrum:
    """The vertical specific force's Welch spectrum of one run (see the module text)."""
    p = Path(path)
    imu = topic_frame(p, "/imu")
    t = imu["log_time"].to_numpy()
    az = imu["linear_acceleration.z"].to_numpy().astype(np.float64)
    ok = np.isfinite(az)
    t, az = t[ok], az[ok]
    if t.size < 16:
        raise AnalysisError(f"{p}: {t.size} finite /imu samples: too few for a spectrum")
    rate = float((t.size - 1) / ((t[-1] - t[0]) / 1e9))
    # Welch on the samples as spaced (loggers jitter; a median rate stands for them)
    seg = min(t.size, max(16, round(WINDOW_S * rate)))
    f, psd = signal.welch(az - az.mean(), fs=rate, nperseg=seg)
    idx, _ = signal.find_peaks(psd)
    idx = idx[f[idx] > 0.5]  # the slow tilt and speed changes are not vibration
    top = idx[np.argsort(psd[idx])[::-1][:PEAKS]]
    run = read_run(p, config)
    med = None
    if run.speed is not None:
        s = np.abs(np.asarray(run.speed[1], dtype=np.float64))
        moving = s[np.isfinite(s) & (s > MOVING_MPS)]
        med = float(np.median(moving)) if moving.size else None
    simulated = run.synthetic
    pitch = pitch_m if pitch_m is not None else (link_pitch(config) if simulated else None)
    warnings = []
    if pitch is None and not simulated:
        warnings.append(
            "a field log does not say its track's link pitch: give --link-pitch M for its link-passing rate"
        )
    if med is None:
        warnings.append("no moving speed in the log: the link-passing frequency is not known")
    link = med / pitch if med is not None and pitch else None
    if link is not None and link > rate / 2:
        warnings.append(f"links pass at {link:.1f} Hz, above the IMU's Nyquist frequency ({rate / 2:.1f} Hz)")
    return Spectrum(
        run=str(p),
        rate_hz=round(rate, 3),
        seconds=round((t[-1] - t[0]) / 1e9, 3),
        rms_mps2=float(np.std(az)),
        peaks_hz=[float(f[i]) for i in top],
        peak_psd=[float(psd[i]) for i in top],
        speed_source=run.speed_source,
        speed_median_mps=med,
        link_pitch_m=pitch,
        link_hz=link,
        freqs_hz=f.tolist(),
        psd=psd.tolist(),
        warnings=warnings,
    )


def spectrum_rows(specs: list[Spectrum]) -> list[dict[str, str]]:
    """The spectra as text rows, one per run."""
    out = []
    for s in specs:
        out.append(
            {
                "run": Path(s.run).stem,
                "IMU Hz": f"{s.rate_hz:.0f}",
                "s": f"{s.seconds:.1f}",
                "vertical rms m/s^2": f"{s.rms_mps2:.3f}",
                "peaks Hz (strongest first)": ", ".join(f"{x:.1f}" for x in s.peaks_hz),
                "moving speed m/s": "-" if s.speed_median_mps is None else f"{s.speed_median_mps:.2f}",
                "link passing Hz": "-" if s.link_hz is None else f"{s.link_hz:.1f}",
            }
        )
    return out


def spectrum_plot(specs: list[Spectrum], path: str | Path) -> Path:
    """The runs' spectra on one log-scale panel, each run's link-passing frequency dashed."""
    fig, ax = pyplot().subplots(figsize=(8.0, 4.0))
    for s in specs:
        (line,) = ax.semilogy(s.freqs_hz[1:], s.psd[1:], label=Path(s.run).stem, lw=1.0)
        if s.link_hz is not None:
            ax.axvline(s.link_hz, color=line.get_color(), ls="--", lw=0.8)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("vertical specific force PSD ((m/s^2)^2/Hz)")
    ax.set_title("Vertical vibration (dashed: links passing at the run's moving speed)")
    ax.legend(fontsize=7)
    return save_figure(fig, path, dpi=110)
