"""The twin against real robots: fit the twin's parameters to logs, and score it open loop.

``fit`` identifies the chosen parameters (the drive's lag, gain, slip and effective width for the
kinematic backend; soil values for the physics backend) with ``scipy.optimize.least_squares`` on
the first ``train_fraction`` of each run: the residuals are the twin's yaw rate and centre speed
against the log's (each scaled by the log's own spread), the twin being the replay of the log's
commands (``sims.replay``). The kinematic twin is evaluated through ``workbench.core.drive``
directly (the same operations as the kinematic backend, so a fit takes seconds); the physics twin
is a replay of the training part per evaluation, compared on 1 s means (its response to soil
values is rugged at small scales), started from the best point of a coarse grid. Parameters come with 95% intervals from the Jacobian at the
solution, widened for the correlation of neighbouring residuals. Then nominal and fitted twins
are replayed and scored on the rest of each run with ``analysis.compare`` in windows.
"""

from __future__ import annotations

import itertools
import json
import math
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from analysis.compare import Comparison, Run, Spread, compare, read_run, vehicle_fit
from sims.record import PHYSICS_HZ
from sims.replay import read_drive, write_twin
from workbench.core.config import Config, SoilConfig, config_from_dict, vehicle_config, vehicles
from workbench.core.drive import BOUNDS, PARAMS, Drive
from workbench.core.errors import WorkbenchError
from workbench.core.files import write_text_atomic
from workbench.core.logfile import LogReader

SOIL_PARAMS = {f.name: f"soil.{f.name}" for f in fields(SoilConfig)}
DEFAULT_PARAMS = {
    "kinematic": ("lag_s", "gain", "effective_track_width_m"),
    "physics": ("shear_modulus_m", "friction_angle_deg"),
}
DT_NS = 1_000_000_000 // PHYSICS_HZ


class FitError(WorkbenchError):
    """A fit that cannot be made as asked."""


def param_key(name: str, backend: str) -> str:
    """The config key a parameter lives under (``drive.lag_s``, ``soil.shear_modulus_m``, ...)."""
    table = PARAMS if backend == "kinematic" else {**SOIL_PARAMS, **PARAMS}
    if name not in table:
        raise FitError(f": {name!r} is not a {backend} twin parameter; choose from {', '.join(table)}", param="params")
    if backend == "physics" and name in PARAMS and name != "effective_track_width_m":
        raise FitError(f": {name} is a kinematic actuator parameter; the physics twin fits soil values", param="params")
    return table[name]


def _value(cfg: Config, key: str) -> float:
    section, name = key.split(".")
    if key == "vehicle.effective_track_width_m":
        return cfg.vehicle.kinematic_track_width_m
    return float(getattr(getattr(cfg, section), name))


def _bounds(name: str, key: str) -> tuple[float, float]:
    if name in BOUNDS:
        return BOUNDS[name]
    lo, hi, _ = SoilConfig.RANGES[name]
    low = lo[0] if isinstance(lo, tuple) else lo
    return (max(low, 1e-6) if key.startswith("soil.") else low, hi)


def with_values(cfg: Config, keys: list[str], x: np.ndarray) -> Config:
    table: dict[str, dict[str, float]] = {}
    for key, v in zip(keys, x, strict=True):
        section, name = key.split(".")
        table.setdefault(section, {})[name] = float(v)
    return config_from_dict(table, cfg)


@dataclass
class LogData:
    """One run as the fit sees it: commands on the twin's step grid and the measured signals."""

    path: Path
    steps: np.ndarray  # step times, ns (log clock)
    cmd: np.ndarray  # (n, 2) command in force at each step
    w0: float  # initial wheel speed, rad/s
    split_ns: int  # training part: before this time
    t_rate: np.ndarray
    rate: np.ndarray  # measured yaw rate, rad/s
    rate_source: str
    t_speed: np.ndarray | None
    speed: np.ndarray | None  # measured centre speed, m/s
    speed_source: str | None
    run: Run  # what the comparison read of the log (its topics, sources)

    @property
    def speed_of_wheels(self) -> bool:
        """The log's speed is its wheel speeds x radius: the twin's wheel speeds are compared."""
        return bool(self.speed_source and self.speed_source.startswith("/tracks/state"))


def load(path: str | Path, cfg: Config, train_fraction: float) -> LogData:
    drive = read_drive(path, cfg)
    run = read_run(path, cfg)
    k = int((drive.end_ns - drive.start_ns) // DT_NS) + 1
    steps = drive.start_ns + np.arange(k, dtype=np.int64) * DT_NS
    if run.yaw_rate is None:
        raise FitError(f"{path}: no yaw rate (/imu gyro or /odom twist) to fit to")
    split = drive.start_ns + int(train_fraction * (drive.end_ns - drive.start_ns))
    tr, wr = run.yaw_rate
    ok = np.isfinite(wr)
    speed = run.speed
    return LogData(
        Path(path),
        steps,
        drive.command_at(steps),
        drive.speed0 / cfg.drive_wheel_radius_m,
        split,
        tr[ok],
        wr[ok],
        run.yaw_rate_source or "",
        speed[0] if speed is not None else None,
        speed[1] if speed is not None else None,
        run.speed_source,
        run,
    )


def _predict_kinematic(cfg: Config, log: LogData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step times, ground speed, yaw rate and wheel-speed centre speed of the kinematic twin."""
    drive = Drive.of(cfg)
    wheels = drive.wheel_history(log.steps, log.cmd, (log.w0, log.w0), 1.0 / PHYSICS_HZ)
    v, w = drive.body(wheels)
    return log.steps, v, w, 0.5 * (wheels[:, 0] + wheels[:, 1]) * drive.radius


def _predict_physics(cfg: Config, log: LogData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    from sims.replay import replay  # noqa: PLC0415

    rec, _ = replay(log.path, cfg, "physics", until_ns=log.split_ns)
    v_wheels = np.interp(
        rec.odom_t.astype(np.float64),
        rec.wheel_t.astype(np.float64),
        0.5 * (rec.wheel_speed[:, 0] + rec.wheel_speed[:, 1]) * cfg.drive_wheel_radius_m,
    )
    return rec.odom_t, rec.odom_lin[:, 0], rec.odom_ang[:, 2], v_wheels


def _residuals(cfg: Config, logs: list[LogData], backend: str, part: str) -> np.ndarray:
    out = []
    for log in logs:
        t, v, w, vw = (_predict_kinematic if backend == "kinematic" else _predict_physics)(cfg, log)
        tf = t.astype(np.float64)
        for tm, meas, model in ((log.t_rate, log.rate, w), (log.t_speed, log.speed, vw if log.speed_of_wheels else v)):
            if tm is None or meas is None:
                continue
            pred = np.interp(tm.astype(np.float64), tf, model, left=np.nan, right=np.nan)
            keep = (
                np.isfinite(pred)
                & np.isfinite(meas)
                & ((tm < log.split_ns) if part == "train" else (tm >= log.split_ns))
            )
            scale = float(np.std(meas[np.isfinite(meas)])) or 1.0
            out.append((pred[keep] - meas[keep]) / scale)
    return np.concatenate(out) if out else np.zeros(0)


def _mean_1s(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Centred 1 s moving mean of samples at times ``t`` (ns)."""
    c = np.concatenate([[0.0], np.cumsum(np.nan_to_num(v))])
    n = np.concatenate([[0], np.cumsum(np.isfinite(v))])
    lo = np.searchsorted(t, t - 500_000_000)
    hi = np.searchsorted(t, t + 500_000_000, side="right")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n[hi] > n[lo], (c[hi] - c[lo]) / (n[hi] - n[lo]), np.nan)


GRID_FACTORS = (0.5, 0.7, 1.0, 1.4, 2.0)


def _widening(res: np.ndarray) -> float:
    """Variance factor for residuals correlated from one sample to the next (AR(1)): (1+rho)/(1-rho)."""
    if res.size < 3:
        return 1.0
    r = res - res.mean()
    rho = float(np.dot(r[1:], r[:-1]) / max(np.dot(r, r), 1e-300))
    rho = min(max(rho, 0.0), 0.99)
    return (1 + rho) / (1 - rho)


@dataclass(frozen=True)
class FitParam:
    """One fitted parameter: its value, 95% interval (None where it cannot be given), the nominal value."""

    value: float
    ci95: tuple[float, float] | None
    nominal: float


@dataclass(frozen=True)
class HeldOut:
    """A twin scored on the held-out part of every run (``held_out``): windows pooled over the runs."""

    heading_error_deg: Spread
    speed_are_pct: float | None  # the median
    speed_are_p90_pct: float | None
    yaw_rate_rmse_rad_s: float | None
    windows: int


@dataclass(frozen=True)
class FitStats:
    """How the least squares went: residuals, costs before and after, evaluations, the physics grid."""

    residuals: int
    cost_nominal: float
    cost_fitted: float
    evaluations: int
    grid: tuple[dict[str, Any], ...]
    status: str
    intervals: str


@dataclass(frozen=True)
class TwinFit:
    """``fit``: the parameters, how well each twin does on the held-out windows, which is better;
    ``config`` and ``nominal_config`` are the two vehicles (not in the JSON), ``written`` and
    ``out`` what ``fit_and_write`` wrote."""

    runs: tuple[str, ...]
    backend: str
    vehicle: str
    train_fraction: float
    window_s: float
    signals: dict[str, dict[str, str | None]]  # run -> where its yaw rate and speed came from
    params: dict[str, FitParam]
    fit: FitStats
    warnings: tuple[str, ...]
    held_out: dict[str, HeldOut]  # "nominal" and "fitted"
    fitted_better: bool
    verdict: str
    config: Config
    nominal_config: Config
    written: str | None = None
    out: str | None = None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        for k in ("config", "nominal_config", *(k for k in ("written", "out") if out[k] is None)):
            del out[k]
        return out


def fit(
    paths: list[str | Path],
    cfg: Config,
    backend: str = "kinematic",
    params: list[str] | None = None,
    train_fraction: float = 0.6,
    window_s: float = 5.0,
) -> TwinFit:
    """Fit ``params`` of the twin on the first part of each run, score both twins on the rest."""
    from scipy.optimize import least_squares  # noqa: PLC0415

    names = _fit_names(cfg, backend, params, train_fraction)
    logs = [load(p, cfg, train_fraction) for p in paths]
    warnings: list[str] = list(dict.fromkeys(w for log in logs for w in vehicle_fit(log.run, cfg)))
    names = identifiable(names, logs, warnings)
    keys = [param_key(n, backend) for n in names]
    nominal, x0, lo, hi = _start(cfg, names, keys)

    def f(x: np.ndarray) -> np.ndarray:
        return _residuals(with_values(cfg, keys, x), logs, backend, "train")

    nominal_cost = float(0.5 * np.sum(f(nominal) ** 2))
    search: list[dict[str, Any]] = []
    if backend == "physics":
        x0 = _grid_start(f, names, x0, lo, hi, nominal_cost, search)
    sol = least_squares(
        f,
        x0,
        bounds=(lo, hi),
        x_scale=np.maximum(np.abs(x0), 1e-2),
        diff_step=1e-3 if backend == "kinematic" else 0.05,
        loss="soft_l1",
        f_scale=1.0,
        max_nfev=200 if backend == "kinematic" else 40,
    )
    m = sol.fun.size
    ci = _intervals(sol, names, warnings)
    if backend == "physics":
        warnings.append(
            "the physics twin's cost surface is rugged (contact events): the intervals are local, from the "
            "curvature at the solution, and understate the error"
        )
    warnings.extend(_pinned_warnings(names, sol.x, ci, backend))
    fitted = with_values(cfg, keys, sol.x)
    scores = {
        "nominal": held_out(paths, cfg, backend, logs, window_s),
        "fitted": held_out(paths, fitted, backend, logs, window_s),
    }
    better, why = fitted_is_better(scores["nominal"], scores["fitted"])
    if not better:
        warnings.append(
            f"the fitted twin is not better than the nominal one on the held-out windows ({why}): "
            "the nominal values are kept as the result (twin fit --force writes the fitted ones)"
        )
    return TwinFit(
        runs=tuple(str(p) for p in paths),
        backend=backend,
        vehicle=cfg.drive.vehicle,
        train_fraction=train_fraction,
        window_s=window_s,
        signals={str(log.path): {"yaw_rate": log.rate_source, "speed": log.speed_source} for log in logs},
        params={
            n: FitParam(float(v), None if c is None else (c[0], c[1]), float(x))
            for n, v, c, x in zip(names, sol.x, ci, nominal, strict=True)
        },
        fit=FitStats(
            residuals=m,
            cost_nominal=nominal_cost,
            cost_fitted=float(sol.cost),
            evaluations=int(sol.nfev) + len(search) + 1,
            grid=tuple(search),
            status=str(sol.message),
            intervals="1.96 sd from the Jacobian at the solution, widened by (1+rho)/(1-rho) for the lag-1 "
            "correlation rho of the residuals",
        ),
        warnings=tuple(warnings),
        held_out=scores,
        fitted_better=better,
        verdict=why,
        config=fitted,
        nominal_config=cfg,
    )


def _start(cfg: Config, names: list[str], keys: list[str]) -> tuple[np.ndarray, ...]:
    """(the nominal values, the search's start inside the bounds, the lower and upper bounds)."""
    nominal = np.array([_value(cfg, k) for k in keys])
    lo, hi = np.array([_bounds(n, k) for n, k in zip(names, keys, strict=True)]).T
    # a lag of exactly 0 is a corner of the model (no derivative there): start a little above it
    x0 = np.array([max(v, 0.05) if n == "lag_s" else v for n, v in zip(names, nominal, strict=True)])
    return nominal, np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo)), lo, hi


def _fit_names(cfg: Config, backend: str, params: list[str] | None, train_fraction: float) -> list[str]:
    """The parameters to fit, every argument checked before any work."""
    if backend not in DEFAULT_PARAMS:
        raise FitError(f" {backend!r}: choose kinematic or physics", param="backend")
    if backend == "physics" and cfg.drive.kind != "tracked":
        raise FitError(
            f"the physics twin models tracked vehicles; {cfg.drive.vehicle} is {cfg.drive.kind}: use --backend kinematic"
        )
    if not 0.1 <= train_fraction <= 0.9:
        raise FitError(f" {train_fraction:g}: give a fraction in [0.1, 0.9]", param="train_fraction")
    names = list(params or DEFAULT_PARAMS[backend])
    if len(set(names)) != len(names) or not names:
        raise FitError(": give distinct parameter names, e.g. lag_s,gain,effective_track_width_m", param="params")
    for n in names:
        param_key(n, backend)  # an unknown name is refused before any work
    return names


def _grid_start(
    f: Callable[[np.ndarray], np.ndarray],
    names: list[str],
    x0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    nominal_cost: float,
    search: list[dict[str, Any]],
) -> np.ndarray:
    """The physics twin's response to soil is rugged at small scales (contact events): least
    squares alone stops in the first dent. A coarse grid (x0.5 .. x2 of the nominal values) picks
    the start (each point appended to ``search``), least squares refines it."""
    if len(names) > 2:
        raise FitError("a physics fit replays the run for every evaluation: fit at most 2 parameters at once")
    best = (nominal_cost, x0)
    for combo in itertools.product(GRID_FACTORS, repeat=len(names)):
        x = np.clip(x0 * np.array(combo), lo, hi)
        c = float(0.5 * np.sum(f(x) ** 2))
        search.append({"x": dict(zip(names, x.tolist(), strict=True)), "cost": c})
        if c < best[0]:
            best = (c, x)
    return best[1]


def _intervals(sol: Any, names: list[str], warnings: list[str]) -> list[list[float] | None]:
    """95% intervals from the Jacobian at the solution (widened for correlated residuals); a pair
    that trades off, or a singular Jacobian, is a warning."""
    m, p = sol.fun.size, len(names)
    ci: list[list[float] | None] = [None] * p
    try:
        jtj = sol.jac.T @ sol.jac
        s2 = 2.0 * float(sol.cost) / max(1, m - p) * _widening(sol.fun)
        cov = np.linalg.inv(jtj) * s2
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        half = 1.96 * sd
        ci = [[float(v - h), float(v + h)] if math.isfinite(h) else None for v, h in zip(sol.x, half, strict=True)]
        corr = cov / np.outer(sd, sd)
        for i in range(p):
            for j in range(i + 1, p):
                if abs(corr[i, j]) > 0.95:
                    warnings.append(
                        f"{names[i]} and {names[j]} trade off (correlation {corr[i, j]:+.2f}): these signals cannot "
                        "tell them apart; fit one of them, or add a signal that separates them"
                    )
    except np.linalg.LinAlgError:
        warnings.append("the parameters are not identifiable from these signals (singular Jacobian): fit fewer")
    return ci


def _pinned_warnings(names: list[str], x: np.ndarray, ci: list[list[float] | None], backend: str) -> list[str]:
    """A value on its bound, or an interval that holds zero or a bound: the data do not pin it."""
    out = []
    for n, v, iv in zip(names, x, ci, strict=True):
        lo_b, hi_b = _bounds(n, param_key(n, backend))
        if min(v - lo_b, hi_b - v) <= 1e-6 * (hi_b - lo_b):
            out.append(f"{n} = {v:.4g} sits on its bound [{lo_b:g}, {hi_b:g}]")
        elif iv is not None and (iv[0] <= 0.0 <= iv[1] or iv[0] <= lo_b or iv[1] >= hi_b):
            what = "zero" if iv[0] <= 0.0 <= iv[1] else "its bound"
            out.append(f"{n}: its 95% interval [{iv[0]:.3g}, {iv[1]:.3g}] contains {what}: the data do not pin it down")
    return out


def identifiable(names: list[str], logs: list[LogData], warnings: list[str]) -> list[str]:
    """The parameters these logs can identify: without a measured speed (odometry, wheel speeds or
    GNSS) yaw rate alone sees gain / width as one ratio, so the width is fixed at its nominal value."""
    if "gain" in names and "effective_track_width_m" in names and not any(log.speed_source for log in logs):
        warnings.append(
            "no measured speed in the log (no /odom, /tracks/state or /gps): yaw rate alone cannot separate gain "
            "from effective_track_width_m (it sees their ratio); the width is kept at its nominal value"
        )
        names = [n for n in names if n != "effective_track_width_m"]
    return names


def fitted_is_better(nominal: HeldOut, fitted: HeldOut) -> tuple[bool, str]:
    """Whether the fitted twin beats the nominal one on the held-out windows: its yaw-rate RMSE
    lower and its heading error median and p90 no worse (by more than 5% and 1 deg)."""
    parts = []
    ok = True
    for name, a, b in (
        ("yaw-rate RMSE", nominal.yaw_rate_rmse_rad_s, fitted.yaw_rate_rmse_rad_s),
        ("heading error median", nominal.heading_error_deg.median, fitted.heading_error_deg.median),
        ("heading error p90", nominal.heading_error_deg.p90, fitted.heading_error_deg.p90),
    ):
        if a is None or b is None:
            continue
        # a heading error may grow by 5% and 1 deg (windows of a few tenths of a degree are noise)
        worse = b > a * 1.05 + 1.0 if name != "yaw-rate RMSE" else b >= a
        ok = ok and not worse
        parts.append(f"{name} {b:.3g} fitted against {a:.3g} nominal")
    if not parts:
        return False, "no held-out window to score either twin on"
    return ok, "; ".join(parts)


def held_out(paths: list[str | Path], cfg: Config, backend: str, logs: list[LogData], window_s: float) -> HeldOut:
    """The twin of ``cfg`` scored on the held-out part of every run: windows pooled over the runs."""
    heads: list[float] = []
    ares: list[float] = []
    rates = []
    with tempfile.TemporaryDirectory() as d:
        for i, (p, log) in enumerate(zip(paths, logs, strict=True)):
            twin = Path(d) / f"twin-{i}.mcap"
            write_twin(p, cfg, twin, backend)
            c = compare(twin, p, cfg, window_s=window_s, from_ns=log.split_ns)
            assert c.windows is not None
            heads += c.windows.heading_errors_deg
            ares += c.windows.speed_ares_pct
            if c.yaw_rate_rmse_rad_s is not None:
                rates.append(c.yaw_rate_rmse_rad_s)
    sp = Spread.of(ares)
    return HeldOut(Spread.of(heads), sp.median, sp.p90, float(np.mean(rates)) if rates else None, len(heads))


def fit_and_write(
    paths: list[str | Path],
    cfg: Config,
    out: str | Path,
    backend: str = "kinematic",
    params: list[str] | None = None,
    train_fraction: float = 0.6,
    window_s: float = 5.0,
    force: bool = False,
) -> TwinFit:
    """:func:`fit`, then write the vehicle description to ``out``: the fitted values only where
    the fitted twin beat the nominal one on the held-out windows (or ``force``), else the nominal
    ones (a fit worse than the prior is never written silently: ``written`` says which)."""
    res = fit(paths, cfg, backend, params, train_fraction, window_s)
    use_fitted = res.fitted_better or force
    written = "fitted" if use_fitted else "nominal (the fit did not beat it; --force writes the fitted values)"
    res = replace(res, written=written, out=str(out))
    write_text_atomic(out, vehicle_toml(res.config if use_fitted else res.nominal_config, res))
    return res


def vehicle_toml(cfg: Config, result: TwinFit) -> str:
    """The fitted vehicle as a description ``--vehicle FILE`` reads: [vehicle], [drive], [soil]."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = [
        f"# Fitted by 'workbench twin fit' ({result.backend} twin) on:",
        *[f"#   {r}" for r in result.runs],
        f"# first {result.train_fraction:.0%} of each run; held out: the rest, in {result.window_s:g} s windows.",
    ]
    for name, p in result.params.items():
        c = p.ci95
        interval = f"95% CI {c[0]:.4g} .. {c[1]:.4g}" if c else "no interval"
        lines.append(f"#   {name} = {p.value:.5g} ({interval}; nominal {p.nominal:.5g})")
    if result.written is not None:
        lines.append(f"# values written: {result.written}; {result.verdict}")
    for w in result.warnings:
        lines.append(f"# warning: {w}")
    for which in ("nominal", "fitted"):
        h = result.held_out[which]
        med = h.heading_error_deg.median
        sp = h.speed_are_pct
        lines.append(
            f"#   held out, {which}: heading error median {'-' if med is None else f'{med:.2f}'} deg, "
            f"speed ARE {'-' if sp is None else f'{sp:.2f}'}%"
        )
    drive = {**asdict(cfg.drive), "vehicle": f"{cfg.drive.vehicle.removesuffix('-fitted')}-fitted"}
    for section, table in (("vehicle", asdict(cfg.vehicle)), ("drive", drive), ("soil", asdict(cfg.soil))):
        lines += ["", f"[{section}]"]
        lines += [f"{k} = {value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"


def _same_value(a: Any, b: Any) -> bool:
    """Equal configuration values: numbers to 1e-12 relative, anything else (None, text) exactly."""
    if isinstance(a, int | float) and isinstance(b, int | float):
        return abs(float(a) - float(b)) <= 1e-12 * max(1.0, abs(float(b)))
    return bool(a == b)


@dataclass(frozen=True)
class TwinComparison:
    """``analyze compare``: the twin against the run, and the nominal twin beside it (the same
    comparison when the twin is the nominal one; None when the twin replays no run)."""

    twin: Comparison
    nominal: Comparison | None
    nominal_note: str

    def to_json(self) -> dict[str, Any]:
        return {
            "twin": self.twin.to_json(),
            "nominal": None if self.nominal is None else self.nominal.to_json(),
            "nominal_note": self.nominal_note,
        }


def compare_twin(
    twin: str | Path,
    run: str | Path,
    cfg: Config,
    *,
    window_s: float | None = None,
    strict: bool = False,
    radius: float | None = None,
) -> TwinComparison:
    """``analyze compare``: the twin against the run, and beside it the nominal (un-fitted) twin
    of the same vehicle, replayed here, when the twin was made with other parameters."""
    with LogReader(twin) as r:
        meta = r.metadata().get("run", {})
    with LogReader(run) as r:
        run_id = r.metadata().get("run", {}).get("run_id", "")
    name = meta.get("vehicle", "").removesuffix("-fitted")
    base = vehicle_config(name) if name in vehicles() else cfg
    # the vehicle the twin names sets the scales (what "moving" means) unless --vehicle said otherwise
    ccfg = base if cfg.drive.vehicle == Config().drive.vehicle else cfg
    res = compare(twin, run, ccfg, radius, window_s=window_s, strict=strict)
    if not meta.get("replay_of") or meta.get("replay_of") != run_id:
        return TwinComparison(res, None, "not a replay of this run: no nominal twin to set beside it")
    used = json.loads(meta.get("drive_params", "{}"))
    nominal_params = Drive.of(base).params()
    same = all(abs(float(used.get(k, v)) - v) <= 1e-12 * max(1.0, abs(v)) for k, v in nominal_params.items())
    backend = meta.get("backend", "kinematic")
    if backend == "physics":
        soil = json.loads(meta.get("soil", "{}"))
        same = same and all(_same_value(soil.get(k, v), v) for k, v in asdict(base.soil).items())
    if same:
        return TwinComparison(res, res, f"the twin is the nominal {base.drive.vehicle} twin")
    with tempfile.TemporaryDirectory() as d:
        nominal = Path(d) / "nominal.mcap"
        write_twin(run, base, nominal, backend)
        nominal_res = compare(nominal, run, base, radius, window_s=window_s)
    described = ", ".join(f"{k} {v:g}" for k, v in nominal_params.items())
    return TwinComparison(res, nominal_res, f"nominal: {base.drive.vehicle} as described ({described})")
