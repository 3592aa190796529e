"""Rerun recordings of runs: 3D scene, time series, expert state; comparison and campaign views.

Two timelines: ``run_time`` (duration since the first run's first sample; a compared run is
shifted so that the analysis' alignment puts its start of motion and lag on the first run's) and
``source_time`` (each sample's own log time as a timestamp). Everything per sample goes through
``send_columns``; static geometry and styles are logged once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl

from workbench.core import catalog
from workbench.core.config import Config, G, paper_axes
from workbench.core.errors import WorkbenchError
from workbench.core.files import atomic_file
from workbench.viz.data import RunData, ViewError, load, safe_name

if TYPE_CHECKING:
    from analysis.compare import Comparison

APP_ID = "tracked-workbench"
# Per run: colours for the x/y/z (or left/right) curves; the second run is a lighter family.
PALETTES = (
    ((220, 50, 47), (40, 160, 60), (38, 110, 210), (150, 80, 200)),
    ((255, 160, 110), (150, 220, 120), (120, 190, 255), (210, 160, 240)),
)
LIMIT_COLOUR = (120, 120, 120)
CRITICAL_COLOUR = (200, 0, 0)


@dataclass
class Layer:
    """One run in a recording: its entity name, colours and time shift."""

    data: RunData
    label: str
    palette: tuple[tuple[int, int, int], ...]
    offset_ns: int  # run_time = log_time - offset_ns
    prefix: str = ""  # entity subtree of the run in a campaign recording
    legend: str | None = None  # what each series' name ends with (None: the label; "" in a one-run view)


def _rr() -> Any:
    try:
        import rerun as rr  # noqa: PLC0415 - optional: the 'viz' extra
    except ImportError as err:
        raise ViewError("playback needs the 'viz' extra: pip install 'tracked-workbench[viz]'") from err
    return rr


def _times(rr: Any, t: np.ndarray, offset: int) -> list[Any]:
    t = np.asarray(t, dtype=np.int64)
    return [
        rr.TimeColumn("run_time", duration=(t - offset).astype("timedelta64[ns]")),
        rr.TimeColumn("source_time", timestamp=t.astype("datetime64[ns]")),
    ]


PLOT_POINTS = 20_000  # most points a plotted series sends; longer ones keep each time bucket's min and max
BUCKET_BLOCK = 512  # buckets compared at a time (an hour of a 1 kHz IMU: 180 K samples)
UNWRAP_BLOCK = 1 << 18  # samples unwrapped at a time


def unwrapped_deg(x: np.ndarray, nan_as_zero: bool = False, block: int = UNWRAP_BLOCK) -> np.ndarray:
    """``np.degrees(np.unwrap(x))`` (of ``np.nan_to_num(x)`` with ``nan_as_zero``), the same
    floats, a block at a time: np.unwrap holds five copies of the whole series at once (150 MB
    for an hour of a 1 kHz IMU, the peak of ``view``). The phase corrections' running sum goes
    on from block to block as one sum would (numpy adds a cumulative sum in order)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.nan_to_num(x) if nan_as_zero else x.copy()
    period = 2 * np.pi
    low = -period / 2
    carry = np.zeros(1)
    for a in range(0, x.size - 1, block):
        seg = x[a : a + block + 1]
        p = np.nan_to_num(seg) if nan_as_zero else seg
        dd = np.diff(p)
        ddmod = np.mod(dd - low, period) + low
        np.copyto(ddmod, -low, where=(ddmod == low) & (dd > 0))
        correct = ddmod - dd
        np.copyto(correct, 0, where=abs(dd) < period / 2)
        run = np.cumsum(np.concatenate([carry, correct]))
        out[a + 1 : a + 1 + correct.size] = p[1:] + run[1:]
        carry = run[-1:]
    return np.degrees(out, out=out)


def min_max_buckets(t: np.ndarray, v: np.ndarray, points: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """A series of more than ``points`` samples cut to about ``points``: the time span in
    ``points // 2`` equal buckets, and of each bucket its smallest sample (the first of equal
    ones) and its largest (the last of equal ones), in time order. A spike stays as high as it
    was (plain subsampling would miss most of them); a series of at most ``points`` is returned
    as it is. ``t`` sorted, ``v`` finite."""
    if v.size <= points:
        return t, v
    t = np.asarray(t, dtype=np.int64)
    buckets = points // 2
    width = max(1, -(-(int(t[-1]) - int(t[0])) // buckets))
    # Each bucket's first sample (t sorted: a search, not a bucket number per sample); the last
    # bucket holds the last sample.
    starts = np.searchsorted(t, t[0] + width * np.arange(buckets, dtype=np.int64), side="left")
    starts = np.unique(starts[starts < v.size])
    counts = np.diff(np.r_[starts, v.size])
    mins, maxs = np.minimum.reduceat(v, starts), np.maximum.reduceat(v, starts)
    lo_parts, hi_parts = [], []
    for a in range(0, starts.size, BUCKET_BLOCK):  # a block of buckets at a time: no copy of the series
        s, c = starts[a : a + BUCKET_BLOCK], counts[a : a + BUCKET_BLOCK]
        seg = v[s[0] : s[-1] + c[-1]]
        lo_parts.append(np.flatnonzero(seg == np.repeat(mins[a : a + BUCKET_BLOCK], c)) + s[0])
        hi_parts.append(np.flatnonzero(seg == np.repeat(maxs[a : a + BUCKET_BLOCK], c)) + s[0])
    lo, hi = np.concatenate(lo_parts), np.concatenate(hi_parts)
    b_lo, b_hi = np.searchsorted(starts, lo, "right"), np.searchsorted(starts, hi, "right")  # their buckets
    first = lo[np.r_[True, b_lo[1:] != b_lo[:-1]]]  # the first of a bucket's minima
    last = hi[np.r_[b_hi[:-1] != b_hi[1:], True]]  # the last of its maxima
    keep = np.union1d(first, last)
    return t[keep], v[keep]


def _series(rec: Any, entity: str, t: np.ndarray, v: np.ndarray, offset: int, colour: Any, name: str) -> None:
    rr = _rr()
    ok = np.isfinite(v)
    if not ok.any():
        return
    tt, vv = min_max_buckets(t, v) if ok.all() else min_max_buckets(t[ok], v[ok])
    rr.log(entity, rr.SeriesLines(colors=[colour], names=[name], widths=[1.5]), static=True, recording=rec)
    rr.send_columns(entity, indexes=_times(rr, tt, offset), columns=rr.Scalars.columns(scalars=vv), recording=rec)


def _constant(rec: Any, entity: str, value: float, t0: int, t1: int, offset: int, name: str, colour: Any) -> None:
    _series(rec, entity, np.array([t0, t1]), np.array([value, value]), offset, colour, name)


def log_plots(rec: Any, layer: Layer, cfg: Config, limits: bool = True) -> None:
    d, lab, pal, off = layer.data, layer.label, layer.palette, layer.offset_ns
    who = f" ({lab})" if layer.legend is None else layer.legend
    P = f"{layer.prefix}/plots"
    paper = {src: (ch, words) for ch, src, words in paper_axes(cfg.stability)}  # one axis convention
    if d.imu is not None:
        _imu_plots(rec, layer, d.imu, paper, who)
    if d.dse is not None:
        t = d.dse["log_time"].to_numpy()
        _series(rec, f"{P}/dse/index/{lab}", t, d.dse["dse"].to_numpy(), off, pal[2], f"DSE{who}")
    for topic, src in d.sources.items():  # a run of source streams only: every numeric field as it is
        t = src["log_time"].to_numpy()
        for k, col in enumerate(src.columns[1:]):
            ent = f"{P}/sources/{safe_name(topic.strip('/'))}/{safe_name(col)}/{lab}"
            _series(rec, ent, t, src[col].to_numpy(), off, pal[k % len(pal)], f"{topic} {col}{who}")
    for kind, fr in (("cmd", d.tracks_cmd), ("measured", d.tracks_state)):
        if fr is None:
            continue
        t = fr["log_time"].to_numpy()
        base = 0 if kind == "cmd" else 2
        for j, side in enumerate(("left", "right")):
            _series(
                rec,
                f"{P}/tracks/{kind}_{side}/{lab}",
                t,
                fr[side].to_numpy(),
                off,
                pal[base + j],
                f"{kind} {side} rad/s{who}",
            )
    if d.decision is not None and d.decision.height:
        _decision_plots(rec, layer, d.decision, who)
    if limits:
        _limit_lines(rec, P, d.t0, d.t1, off, cfg)


def _limit_lines(rec: Any, P: str, t0: int, t1: int, off: int, cfg: Config) -> None:
    """The critical DSE and Table II's limits as constant lines over the run."""
    st = cfg.stability
    _constant(
        rec, f"{P}/dse/critical", st.dse_critical, t0, t1, off, f"critical {st.dse_critical:.2f}", CRITICAL_COLOUR
    )
    for name, lim in (("a_x", st.a_x_max_g), ("a_y", st.a_y_max_g), ("a_z", st.a_z_max_g)):
        _constant(
            rec, f"{P}/acceleration/limit_{name}", lim * G, t0, t1, off, f"Table II {name} {lim:g} g", LIMIT_COLOUR
        )
    for name, lim in (("a_rx", st.a_rx_max), ("a_ry", st.a_ry_max), ("a_rz", st.a_rz_max)):
        _constant(
            rec,
            f"{P}/angular_acceleration/limit_{name}",
            lim,
            t0,
            t1,
            off,
            f"Table II {name} ({next(w for c, _, w in paper_axes(st) if c == name)}) {lim:g} rad/s^2",
            LIMIT_COLOUR,
        )


def _imu_plots(rec: Any, layer: Layer, imu: Any, paper: dict[str, tuple[str, str]], who: str) -> None:
    """Attitude, heading, rates, accelerations and angular accelerations of the IMU."""
    lab, pal, off, P = layer.label, layer.palette, layer.offset_ns, f"{layer.prefix}/plots"
    t = imu["log_time"].to_numpy()
    # Yaw changes by tens of degrees where roll and pitch change by a few: its own view.
    for i, a in enumerate(("roll", "pitch")):  # unwrapped: a roll near 180 deg does not flip sides
        ang = unwrapped_deg(imu[a].to_numpy(), nan_as_zero=True)
        _series(rec, f"{P}/attitude/{a}/{lab}", t, ang, off, pal[i], f"{a} deg{who}")
    yaw = unwrapped_deg(imu["yaw"].to_numpy())
    _series(rec, f"{P}/heading/yaw/{lab}", t, yaw, off, pal[2], f"yaw deg{who}")
    for i, a in enumerate("xyz"):
        w = imu[f"angular_velocity.{a}"].to_numpy()
        _series(rec, f"{P}/rates/{a}/{lab}", t, w, off, pal[i], f"omega_{a} rad/s{who}")
        f = imu[f"linear_acceleration.{a}"].to_numpy()
        ch, words = paper[f"accel_{a}"]
        _series(rec, f"{P}/acceleration/{a}/{lab}", t, f, off, pal[i], f"{words} ({ch}) m/s^2{who}")
        if f"alpha_{a}" in imu.columns:
            al = imu[f"alpha_{a}"].to_numpy()
            ch, words = paper[f"alpha_{a}"]
            _series(rec, f"{P}/angular_acceleration/{a}/{lab}", t, al, off, pal[i], f"{words} ({ch}) rad/s^2{who}")


def _decision_plots(rec: Any, layer: Layer, decision: Any, who: str) -> None:
    """The expert's condition as a series and its phase changes as a text log."""
    lab, pal, off, P = layer.label, layer.palette, layer.offset_ns, f"{layer.prefix}/plots"
    rr = _rr()
    t = decision["log_time"].to_numpy()
    _series(
        rec,
        f"{P}/expert/condition/{lab}",
        t,
        decision["condition"].to_numpy().astype(float),
        off,
        pal[3],
        f"condition{who}",
    )
    phase = decision["phase"].to_list()
    change = [0] + [i for i in range(1, len(phase)) if phase[i] != phase[i - 1]]
    cond = decision["condition"].to_list()
    rr.send_columns(
        f"{layer.prefix}/expert/{lab}",
        indexes=_times(rr, t[change], off),
        columns=rr.TextLog.columns(
            text=[f"phase {phase[i]} (condition {cond[i]})" for i in change], level=["INFO"] * len(change)
        ),
        recording=rec,
    )


def _range_colour(r: np.ndarray, rmax: float) -> np.ndarray:
    """Near = red, far = green; no echo = grey."""
    f = np.clip(np.nan_to_num(r / rmax, nan=1.0, posinf=1.0), 0.0, 1.0)
    col = np.stack([255 * (1 - f), 60 + 170 * f, 40 + 0 * f], axis=1).astype(np.uint8)
    col[~np.isfinite(r)] = (150, 150, 150)
    return col


def log_obstacles(rec: Any, scenario: dict[str, Any], entity: str) -> None:
    """A scenario's obstacles (boxes, rocks, trees) on its ground, static, under ``entity``/k."""
    rr = _rr()
    for k, ob in enumerate(scenario.get("obstacles", [])):
        ent = f"{entity}/{k}"
        h = float(ob.get("height", 1.0))
        if ob.get("kind") == "tree" or "r" in ob:
            z = _ground(scenario, float(ob["cx"]), float(ob["cy"]))
            rr.log(
                ent,
                rr.Cylinders3D(
                    lengths=[h],
                    radii=[float(ob["r"])],
                    centers=[[ob["cx"], ob["cy"], z + h / 2]],
                    colors=[(120, 85, 50)],
                ),
                static=True,
                recording=rec,
            )
        else:
            z = _ground(scenario, float(ob["cx"]), float(ob["cy"]))
            yaw = float(ob.get("yaw", 0.0))
            rr.log(
                ent,
                rr.Boxes3D(
                    centers=[[ob["cx"], ob["cy"], z + h / 2]],
                    half_sizes=[[ob["hx"], ob["hy"], h / 2]],
                    quaternions=[[0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]],
                    colors=[(170, 120, 70)],
                    fill_mode="solid",
                ),
                static=True,
                recording=rec,
            )


def log_scene(rec: Any, layer: Layer, cfg: Config, terrain: bool = True) -> None:
    rr = _rr()
    d, lab, off = layer.data, layer.label, layer.offset_ns
    base = f"{layer.prefix}/world/{lab}"
    if terrain and d.scenario is not None:
        _log_terrain(rec, d.scenario, f"{layer.prefix}/world/terrain")
    if d.scenario is not None:
        log_obstacles(rec, d.scenario, f"{base}/obstacles")
    if d.odom is None or not d.odom.height:
        return
    od = d.odom
    t = od["log_time"].to_numpy()
    pos = od.select("x", "y", "z").to_numpy()
    quat = od.select("qx", "qy", "qz", "qw").to_numpy()
    colour = layer.palette[2]
    rr.send_columns(
        f"{base}/vehicle",
        indexes=_times(rr, t, off),
        columns=rr.Transform3D.columns(translation=pos, quaternion=quat),
        recording=rec,
    )
    _vehicle_model(rec, f"{base}/vehicle", cfg, colour)
    # The trajectory so far: one point per pose, shown from the start up to the cursor.
    rr.log(f"{base}/trajectory", rr.Points3D.from_fields(colors=[colour], radii=[0.03]), static=True, recording=rec)
    rr.send_columns(
        f"{base}/trajectory", indexes=_times(rr, t, off), columns=rr.Points3D.columns(positions=pos), recording=rec
    )
    _sonar_beams(rec, d, cfg, base, off)


def _vehicle_model(rec: Any, entity: str, cfg: Config, colour: Any) -> None:
    """The vehicle's body, tracks and a heading arrow, static, in its own frame."""
    rr = _rr()
    v = cfg.vehicle
    hz = v.track_height_m
    rr.log(
        f"{entity}/body",
        rr.Boxes3D(
            centers=[[0, 0, hz]],
            half_sizes=[[v.chassis_length_m / 2, v.body_width_m / 2, hz / 2]],
            colors=[colour],
            fill_mode="solid",
        ),
        static=True,
        recording=rec,
    )
    tw = 0.5 * (v.body_width_m - v.gauge_m) or 0.2
    rr.log(
        f"{entity}/tracks",
        rr.Boxes3D(
            centers=[[0, v.gauge_m / 2, hz / 2], [0, -v.gauge_m / 2, hz / 2]],
            half_sizes=[[v.track_contact_length_m / 2 + 0.1, tw / 2, hz / 2]] * 2,
            colors=[(40, 40, 40)],
        ),
        static=True,
        recording=rec,
    )
    rr.log(
        f"{entity}/heading",
        rr.Arrows3D(origins=[[0, 0, 1.6 * hz]], vectors=[[0.9, 0, 0]], colors=[(250, 200, 0)]),
        static=True,
        recording=rec,
    )


def _sonar_beams(rec: Any, d: RunData, cfg: Config, base: str, off: int) -> None:
    """Sonar: the beam (centre ray and two edge rays) in base_link, coloured by range, and the hit."""
    rr = _rr()
    for g, grp in zip("abcde", cfg.sensors.sonar.groups(), strict=True):
        fr = d.sonar.get(g)
        if fr is None or not fr.height:
            continue
        ts = fr["log_time"].to_numpy()
        r = fr["range"].to_numpy().astype(np.float64)
        rmax = float(fr["max_range"][0]) if fr["max_range"][0] is not None else grp.max_range_m
        reach = np.where(np.isfinite(r), r, rmax)
        o = np.array([grp.x_m, grp.y_m, grp.z_m])
        half = math.radians(grp.beam_width_deg) / 2
        yaw = math.radians(grp.yaw_deg)
        dirs = np.array([[math.cos(a), math.sin(a), 0.0] for a in (yaw - half, yaw, yaw + half)])
        vectors = (reach[:, None, None] * dirs[None, :, :]).reshape(-1, 3)  # beam edges and centre
        origins = np.broadcast_to(o, vectors.shape)
        cols = np.repeat(_range_colour(r, rmax), 3, axis=0)
        ent = f"{base}/vehicle/sonar/{g}"
        rr.log(ent, rr.Arrows3D.from_fields(radii=[0.008]), static=True, recording=rec)
        rr.send_columns(
            ent,
            indexes=_times(rr, ts, off),
            columns=rr.Arrows3D.columns(origins=origins, vectors=vectors, colors=cols).partition([3] * len(ts)),
            recording=rec,
        )
        hit = np.isfinite(r)
        pts = o[None, :] + r[hit, None] * np.array([math.cos(yaw), math.sin(yaw), 0.0])[None, :]
        rr.send_columns(
            f"{ent}/hit",
            indexes=_times(rr, ts, off),
            columns=rr.Points3D.columns(positions=pts).partition(hit.astype(np.int32)),
            recording=rec,
        )


def _ground(scenario: dict[str, Any], x: float, y: float) -> float:
    return float(_terrain(scenario).height_normal(x, y)[0])


def _terrain(scenario: dict[str, Any]) -> Any:
    from sims.scenario import terrain_of  # noqa: PLC0415 - the simulator's own terrain, not a copy

    return terrain_of(
        str(scenario.get("slope_kind", "flat")),
        float(scenario.get("slope_deg", 0.0)),
        str(scenario.get("ground", "plane")),
        int(scenario.get("seed", 0)),
    )


def _log_terrain(rec: Any, scenario: dict[str, Any], entity: str) -> None:
    rr = _rr()
    h, x0, y0, cell = _terrain(scenario).grid(size=30.0, cell=0.5)
    ny, nx = h.shape
    xs, ys = np.meshgrid(x0 + np.arange(nx) * cell, y0 + np.arange(ny) * cell)
    verts = np.stack([xs.ravel(), ys.ravel(), h.ravel()], axis=1)
    i = np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]
    i = i.ravel()
    tris = np.concatenate([np.stack([i, i + 1, i + nx], 1), np.stack([i + 1, i + nx + 1, i + nx], 1)])
    shade = np.clip(120 + 25 * (h.ravel() - h.mean()), 60, 200).astype(np.uint8)
    cols = np.stack([shade, shade + 20, shade - 30], axis=1).clip(0, 255).astype(np.uint8)
    rr.log(
        entity, rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, vertex_colors=cols), static=True, recording=rec
    )


def _so_far() -> Any:
    """Visible time range from the start of the run to the time cursor (a trajectory so far)."""
    import rerun.blueprint as rrb  # noqa: PLC0415

    start, end = rrb.TimeRangeBoundary.infinite(), rrb.TimeRangeBoundary.cursor_relative()
    return rrb.VisibleTimeRanges([rrb.VisibleTimeRange("run_time", start=start, end=end)])


def blueprint(
    title: str, labels: list[str], with_comparison: bool = False, prefix: str = "", runs: list[RunData] | None = None
) -> Any:
    """The layout: the 3D scene, the text views and one plot per quantity that some run has
    (``runs``; every plot when not given)."""
    import rerun.blueprint as rrb  # noqa: PLC0415

    world = f"{prefix}/world"
    scene = rrb.Spatial3DView(
        origin=world,
        name="vehicle, obstacles, sonar",
        # override paths take no wildcards: one per run's trajectory
        overrides={f"{world}/{lab}/trajectory": [_so_far()] for lab in labels},
    )
    p = f"{prefix}/plots"
    have = {
        "imu": runs is None or any(r.imu is not None for r in runs),
        "dse": runs is None or any(r.dse is not None for r in runs),
        "tracks": runs is None or any(r.tracks_cmd is not None or r.tracks_state is not None for r in runs),
        "expert": runs is None or any(r.decision is not None for r in runs),
        "sources": runs is not None and any(r.sources for r in runs),
    }
    views = [
        ("imu", "attitude", "roll, pitch (deg, unwrapped)"),
        ("imu", "heading", "yaw (deg, unwrapped)"),
        ("imu", "rates", "angular rates (rad/s)"),
        ("imu", "angular_acceleration", "angular acceleration (rad/s^2)"),
        ("imu", "acceleration", "specific force (m/s^2)"),
        ("dse", "dse", "DSE (critical 7.26)"),
        ("tracks", "tracks", "track speeds, cmd and measured (rad/s)"),
        ("expert", "expert", "expert condition"),
        ("sources", "sources", "source streams (as logged)"),
    ]
    plots = [rrb.TimeSeriesView(origin=f"{p}/{o}", name=n) for need, o, n in views if have[need]]
    side: list[Any] = [
        rrb.TextLogView(origin=f"{prefix}/expert", name="expert phase, notes" if have["expert"] else "notes")
    ]
    if with_comparison:
        side.insert(0, rrb.TextDocumentView(origin=f"{prefix}/comparison", name="virtual vs real"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(scene, rrb.Horizontal(*side), row_shares=[3, 1]),
            rrb.Grid(*plots),
            column_shares=[2, 3],
            name=title,
        ),
        collapse_panels=False,
    )


def _aligned_offset(main: RunData, other: RunData, cfg: Config) -> tuple[int, Comparison | None, str | None]:
    """run_time offset of ``other`` from the analysis' comparison, and the comparison itself."""
    from analysis.compare import compare  # noqa: PLC0415

    try:
        res = compare(main.path, other.path, cfg)
    except WorkbenchError as err:
        return other.t0, None, f"the runs could not be aligned ({err}); both start at their first sample"
    # other's sample at (its motion start + lag + x) shows at main's (motion start + x)
    shift = res.sim_motion_start_ns - main.t0
    return res.field_motion_start_ns + round(res.lag_s * 1e9) - shift, res, None


def _comparison_text(main: Layer, other: Layer, res: Comparison | None, note: str | None) -> str:
    lines = [f"# {main.label} vs {other.label}", ""]
    if res is None:
        return "\n".join([*lines, note or "not compared"])

    def pct(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}%"

    paper = res.paper_speed_are_pct is not None
    lines += [
        f"**{res.label}**. Alignment: {res.alignment}; lag {res.lag_s:.2f} s, overlap {res.overlap_s:.1f} s.",
        "",
        "| quantity | ours | paper |" if paper else "| quantity | ours |",
        "|---|---|---|" if paper else "|---|---|",
        f"| steady-state centre speed ARE ({res.speed_source}) | {pct(res.speed_are_pct)} |"
        + (f" {res.paper_speed_are_pct}% |" if paper else ""),
        f"| max heading error | {res.heading_max_error_deg:.2f} deg |"
        + (f" {res.paper_heading_max_error_deg} deg |" if paper else ""),
        "",
        "| channel | RMSE | MAE | peak error | lag s |",
        "|---|---|---|---|---|",
    ]
    for name, c in res.channels.items():
        lines.append(f"| {name} | {c.rmse:.3f} | {c.mae:.3f} | {c.peak_error:.3f} | {c.lag_s:.2f} |")
    return "\n".join(lines)


def _stream(rr: Any, recording_id: str) -> Any:
    return rr.RecordingStream(APP_ID, recording_id=recording_id)


def build_run(
    path: str | Path, config: Config, compare: str | Path | None = None
) -> tuple[Any, Any, list[str], list[RunData]]:
    """A recording of one run (or two, aligned); returns (stream, blueprint, notes, runs)."""
    rr = _rr()
    main = load(path, config)
    runs = [main]
    layers = [Layer(main, safe_name(main.run_id), PALETTES[0], main.t0, legend="" if compare is None else None)]
    notes = [f"{main.run_id}: {n}" for n in main.notes]
    text = None
    if compare is not None:
        other = load(compare, config)
        label = safe_name(other.run_id)
        if label == layers[0].label:
            label += "_2"
        off, res, note = _aligned_offset(main, other, config)
        layers.append(Layer(other, label, PALETTES[1], off))
        runs.append(other)
        notes += [f"{other.run_id}: {n}" for n in other.notes] + ([note] if note else [])
        text = _comparison_text(layers[0], layers[1], res, note)
    rec = _stream(rr, f"{main.run_id}" + (f"-vs-{runs[1].run_id}" if compare is not None else ""))
    rr.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, recording=rec)  # REP-103: x forward, y left, z up
    for i, layer in enumerate(layers):
        log_scene(rec, layer, config, terrain=i == 0)
        log_plots(rec, layer, config, limits=i == 0)
    if text is not None:
        rr.log("/comparison", rr.TextDocument(text, media_type="text/markdown"), static=True, recording=rec)
    if notes:
        rr.log("/expert/notes", rr.TextLog("\n".join(notes), level="WARN"), static=True, recording=rec)
    title = main.run_id if compare is None else f"{main.run_id} vs {runs[1].run_id}"
    bp = blueprint(title, [ly.label for ly in layers], with_comparison=compare is not None, runs=runs)
    return rec, bp, notes, runs


def build_campaign(
    root: str | Path, config: Config, expr: str | None = None
) -> tuple[Any, Any, list[str], list[RunData]]:
    """Every run of a campaign (or those ``expr`` selects from the catalogue) in one recording."""
    rr = _rr()
    import rerun.blueprint as rrb  # noqa: PLC0415

    folder, missing = catalog.local_copy(root, progress=True)  # a URI campaign: its checked copy
    files = sorted((folder / "runs").glob("*.mcap"))
    if not files:
        raise ViewError(f"{folder}: no runs (nothing in {folder / 'runs'})")
    if expr:
        try:
            cat = catalog.read(folder)
            chosen = catalog.where(cat, expr)
        except catalog.CatalogError as err:
            raise ViewError(str(err)) from None
        except pl.exceptions.PolarsError as err:  # e.g. comparing text with a number
            raise ViewError(f" {expr!r}: {str(err).splitlines()[0][:160]}", param="filter") from None
        keep = set(chosen["run_id"].to_list())
        files = [f for f in files if f.stem in keep]
        if not files:
            raise ViewError(f" {expr!r} selects none of the {cat.height} runs", param="filter")
    rec = _stream(rr, f"campaign-{Path(str(root)).name}")  # a URI's last part too
    rr.log("/runs", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, recording=rec)  # REP-103 (FLU)
    runs, tabs = [], []
    notes = [f"{m.run_id}: not shown: {m.reason}" for m in missing]
    from tqdm import tqdm  # noqa: PLC0415

    for f in tqdm(files, desc="recording runs", unit="run", leave=False, disable=len(files) < 5):
        d = load(f, config)
        lab = safe_name(d.run_id)
        prefix = f"/runs/{lab}"
        layer = Layer(d, lab, PALETTES[0], d.t0, prefix)
        log_scene(rec, layer, config)
        log_plots(rec, layer, config)
        runs.append(d)
        notes += [f"{d.run_id}: {n}" for n in d.notes]
        tabs.append(
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin=f"{prefix}/world", name="scene", overrides={f"{prefix}/world/{lab}/trajectory": [_so_far()]}
                ),
                rrb.Horizontal(
                    rrb.TimeSeriesView(origin=f"{prefix}/plots/dse", name="DSE"),
                    rrb.TimeSeriesView(origin=f"{prefix}/plots/attitude", name="attitude (deg)"),
                    rrb.TimeSeriesView(origin=f"{prefix}/plots/tracks", name="tracks (rad/s)"),
                ),
                name=d.run_id,
            )
        )
    overview = rrb.Vertical(
        rrb.Spatial3DView(
            origin="/runs", contents=["/runs/*/world/**", "-/runs/*/world/*/vehicle/sonar/**"], name="all trajectories"
        ),
        rrb.TimeSeriesView(origin="/runs", contents="/runs/*/plots/dse/**", name="DSE of every run"),
        name="overview",
    )
    bp = rrb.Blueprint(rrb.Tabs(overview, *tabs[:64]), collapse_panels=False)
    return rec, bp, notes, runs


def build(
    config: Config,
    run: str | Path | None = None,
    campaign: str | Path | None = None,
    compare: str | Path | None = None,
    expr: str | None = None,
) -> tuple[Any, Any, list[str], list[RunData], Path]:
    """What ``workbench view`` shows: a run (over ``compare``), or a campaign (``expr`` selects
    its runs); returns (stream, blueprint, notes, runs, default .rrd path). A run's recording
    goes to its campaign's ``recordings/`` (a run beside no ``runs/`` folder: ``recordings/``
    next to it); a campaign's to ``CAMPAIGN/recordings/campaign[-filtered].rrd``."""
    if (run is None) == (campaign is None):
        raise ViewError("give one RUN.mcap or --campaign DIR (see 'workbench view --help')")
    if expr and not campaign:
        raise ViewError(" selects runs of a --campaign; add --campaign DIR", param="filter")
    if campaign is not None:
        rec, bp, notes, runs = build_campaign(campaign, config, expr)
        return rec, bp, notes, runs, Path(campaign) / "recordings" / f"campaign{'-filtered' if expr else ''}.rrd"
    assert run is not None
    rec, bp, notes, runs = build_run(run, config, compare=compare)
    run_path = Path(run)
    base = run_path.parent.parent if run_path.parent.name == "runs" else run_path.parent
    stem = runs[0].run_id + (f"-vs-{runs[1].run_id}" if len(runs) > 1 else "")
    return rec, bp, notes, runs, base / "recordings" / f"{safe_name(stem)}.rrd"


def save(rec: Any, bp: Any, out: str | Path) -> Path:
    """Write ``out`` (.rrd, blueprint stored in it) atomically: a temporary name, then a rename."""
    dest = Path(out)
    with atomic_file(dest) as tmp:
        rec.save(str(tmp), default_blueprint=bp)
        rec.flush()
        rec.disconnect()
    return dest
