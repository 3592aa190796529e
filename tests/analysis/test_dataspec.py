"""Data set specs: parsing with one-line errors, episodes, windows that honour gaps and masks, and
the real logs of ../shared/field_logs as data sets (skipped where that folder is absent)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from analysis.dataspec import expert_spec, load_spec, parse_spec
from analysis.frames import AnalysisError
from analysis.steps import episodes, scan_sectors
from workbench.core.features import FEATURES, TARGETS

ROOT = Path(__file__).resolve().parents[2]
FIELD = ROOT.parent / "shared" / "field_logs"
needs_field_logs = pytest.mark.skipif(not FIELD.is_dir(), reason="../shared/field_logs is not in this checkout")
EXAMPLES = ROOT / "examples" / "datasets"


def _spec(**over: object) -> dict:
    table: dict = {
        "dataset": {"rate_hz": 10},
        "observation": [{"name": "v", "topic": "/odom", "field": "twist.twist.linear.x"}],
        "action": [{"name": "u", "topic": "/cmd_vel", "field": "twist.linear.x"}],
    }
    for k, v in over.items():
        table[k] = v
    return table


def test_the_shipped_specs_parse() -> None:
    sp = expert_spec()
    assert sp.features == FEATURES and sp.targets == TARGETS and sp.paper and sp.splits.stratify == "slope"
    for f in sorted(EXAMPLES.glob("*.toml")):
        s = load_spec(f)
        assert s.features and s.rate_hz > 0, f
    tb3 = load_spec(EXAMPLES / "turtlebot3.toml")
    assert tb3.targets == ("cmd_vx_mps", "cmd_wz_radps") and "scan_7" in tb3.features


@pytest.mark.parametrize(
    ("table", "match"),
    [
        (_spec(dataset={"rate_hz": 0}), r"rate_hz 0"),
        (_spec(dataset={"rate_hz": 10, "missing": "zero"}), r"missing 'zero': use drop or mask"),
        (_spec(observation=[{"name": "v", "derived": "speed.magic"}]), r"derived 'speed.magic' is not one of"),
        (_spec(observation=[{"name": "2v", "topic": "/odom", "field": "x"}]), r"name '2v'"),
        (_spec(observation=[{"name": "v", "topic": "odom", "field": "x"}]), r'give topic = "/name"'),
        (_spec(observation=[{"name": "v", "topic": "/o", "field": "x", "align": "cubic"}]), r"align 'cubic'"),
        (_spec(observation=[{"name": "v", "topic": "/o", "field": "x", "valid": [2, 1]}]), r"valid must be"),
        (_spec(observation=[{"name": "u", "topic": "/o", "field": "x"}]), r"column 'u' is named twice"),
        (_spec(observation=[{"name": "s", "derived": "scan.sectors"}]), r"sectors \(1-360\)"),
        (_spec(episodes={"split_at": "moon"}), r"split_at 'moon'"),
        (_spec(splits={"by": "robot"}), r"by 'robot'"),
        (_spec(splits={"val": 0.6, "test": 0.5}), r"leave room for train"),
        (_spec(splits={"stratify": "slope"}), r"stratify = \"slope\" needs"),
        (_spec(extra={"x": 1}), r"unknown section \[extra\]"),
    ],
)
def test_a_bad_spec_is_one_line_naming_the_place(table: dict, match: str) -> None:
    with pytest.raises(AnalysisError, match=match) as err:
        parse_spec(table, "my.toml")
    assert str(err.value).startswith("my.toml: ") and "\n" not in str(err.value)


def test_a_spec_file_that_is_not_toml(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[dataset\nrate_hz = ")
    with pytest.raises(AnalysisError, match=r"bad.toml: not valid TOML"):
        load_spec(bad)
    with pytest.raises(AnalysisError, match=r"cannot read the data set spec"):
        load_spec(tmp_path / "none.toml")


def _frame(u: np.ndarray, valid: np.ndarray | None = None) -> pl.DataFrame:
    n = u.size
    return pl.DataFrame(
        {
            "step": np.arange(n),
            "log_time": np.arange(n) * 100_000_000,
            "v": np.ones(n),
            "u": u,
            "valid": np.ones(n, dtype=bool) if valid is None else valid,
        }
    )


def test_episodes_at_stops_and_in_pieces() -> None:
    u = np.r_[np.zeros(30), np.full(50, 0.2), np.zeros(10), np.full(70, 0.1), np.zeros(5)]
    sp = parse_spec(_spec(episodes={"split_at": "stops", "stop_s": 2.0}))
    eps, between = episodes(_frame(u), sp)
    # stops of 3 s, 1 s and 0.5 s: only the first is 2 s or more, so the others stay inside the episode
    assert [(e.start, e.end) for e in eps] == [(30, 165)] and between == 30
    sp = parse_spec(_spec(episodes={"split_at": "stops", "stop_s": 0.9, "max_s": 4.0, "min_s": 1.0}))
    eps, between = episodes(_frame(u), sp)
    assert [(e.start, e.end) for e in eps] == [(30, 70), (70, 80), (90, 130), (130, 165)]  # 4 s pieces
    assert between == 30 + 10 and eps[-1].index == 3
    sp = parse_spec(_spec(episodes={"split_at": "stops", "stop_s": 0.9, "max_s": 4.0, "min_s": 1.5}))
    eps, between = episodes(_frame(u), sp)
    assert [(e.start, e.end) for e in eps] == [(30, 70), (90, 130), (130, 165)] and between == 40 + 10
    valid = np.ones(165, dtype=bool)
    valid[40:55] = False
    sp = parse_spec(_spec(episodes={"split_at": "gaps", "gap_s": 1.0}))
    eps, _ = episodes(_frame(u, valid), sp)
    assert [(e.start, e.end) for e in eps] == [(0, 40), (55, 165)]


def test_episodes_start_at_a_topics_events() -> None:
    u = np.full(100, 0.2)
    sp = parse_spec(_spec(episodes={"split_at": "events", "event_topic": "/mode"}))
    f = _frame(u)
    ev = np.array([1_000_000_000, 4_050_000_000, 20_000_000_000])  # 1 s, 4.05 s and after the run
    eps, between = episodes(f, sp, ev)
    assert [(e.start, e.end) for e in eps] == [(10, 41), (41, 100)] and between == 10
    with pytest.raises(AnalysisError, match="event_topic"):
        parse_spec(_spec(episodes={"split_at": "events"}))


def test_windows_never_cross_an_episode_a_dropped_step_or_a_masked_one() -> None:
    from analysis.dataset import window_ends  # noqa: PLC0415

    f = pl.DataFrame(
        {
            "run_id": ["r"] * 12,
            "episode_id": ["a"] * 6 + ["b"] * 6,
            "step": [0, 1, 2, 4, 5, 6, 10, 11, 12, 13, 14, 15],
            "valid": [True] * 9 + [False] + [True] * 2,
        }
    )
    ends = window_ends(f, 3).tolist()
    # a: steps 0-2 (one window), 4-6 (one); b: 10-12 (one), then step 13 masked: 14-15 too short
    assert ends == [2, 5, 8]
    assert window_ends(f.drop("valid"), 3).tolist() == [2, 5, 8, 9, 10, 11]


def test_scan_sectors_take_the_nearest_return_and_range_max_for_none() -> None:
    ranges = [[1.0, 2.0, np.inf, 0.05, 3.0, 3.5, np.nan, 0.8]]
    f = pl.DataFrame(
        {
            "angle_min": [0.0],
            "angle_increment": [np.pi / 4],
            "range_min": [0.1],
            "range_max": [4.0],
            "ranges": ranges,
        }
    )
    got = scan_sectors(f, 4)[0]
    # sectors of 2 beams: [1, 2] -> 1; [inf, 0.05 (below range_min)] -> none: 4; [3, 3.5] -> 3; [nan, 0.8] -> 0.8
    assert got.tolist() == [1.0, 4.0, 3.0, 0.8]


# ------------------------------------------------------------------------------ real logs


@pytest.fixture(scope="module")
def field(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The four real logs the shipped example specs are for, ingested as a user would."""
    from ingest.runner import ingest  # noqa: PLC0415

    root = tmp_path_factory.mktemp("field")
    erle = root / "erle"
    erle.mkdir()
    for f in FIELD.glob("csv_erle_rover_circles18_5_31_*.csv"):
        shutil.copy(f, erle / f.name)  # the rover's three CSVs of one drive: a test-day folder of their own
    from ingest.testday import day_runs  # noqa: PLC0415

    runs, rest, refused, _ = day_runs([str(erle)])
    paths = [
        str(FIELD / "ros2_turtlebot3_burger_cmdvel"),
        str(FIELD / "ros1_tracked_wetexplorer_2024-07-26-19-52-18.bag"),
        str(FIELD / "ulog_px4_auav_x21__pyulog_sample.ulg"),
        *rest,
    ]
    rows = ingest(paths, root / "camp", runs=runs, refused=refused, progress=False)
    assert all(r.status == "ingested" for r in rows), [r.error for r in rows]
    return root / "camp"


@needs_field_logs
def test_four_real_logs_export_with_their_specs(field: Path) -> None:
    from analysis.dataset import export, read_info  # noqa: PLC0415

    got = {}
    for name in ("turtlebot3", "wetexplorer", "erle_rover", "px4"):
        out = export(field, name, spec=EXAMPLES / f"{name}.toml", fmt="lerobot")
        info = read_info(out)
        eps = pl.read_parquet(out / "episodes.parquet")
        assert info["episodes"]["real"] == eps.height > 0 and not info["synthetic"], name
        assert not eps["synthetic"].any() and eps["sha256"].str.len_chars().min() == 64
        assert (eps["end_ns"] > eps["start_ns"]).all() and set(eps["split"]) <= {"train", "val", "test"}
        assert len(info["not_used"]) == 3  # the other three runs, each with its reason
        card = (out / "README.md").read_text()
        assert card.splitlines()[2].startswith("**Real.**")
        got[name] = (info, eps)
    tb3, tb3_eps = got["turtlebot3"]
    assert tb3_eps.height == 5 and tb3["missing"]["outside_valid"]["odom_wz_radps"] == 1  # the -143.6 rad/s sample
    assert tb3["sets"]["pooled"]["runs"]["test"] and tb3["sets"]["pooled"]["runs"]["val"]
    wx, _ = got["wetexplorer"]
    assert wx["targets"] == [] and wx["missing"]["masked"] > 0  # no commands in the bag; masked, not dropped
    train = pl.read_parquet(field / "datasets" / "wetexplorer" / "pooled" / "train.parquet")
    assert train.filter(~pl.col("valid"))["gps_vx_mps"].is_nan().any()
    px4, _ = got["px4"]
    assert px4["missing"]["masked"] > 0 and len(px4["targets"]) == 4


@needs_field_logs
def test_a_cloned_turtlebot_driver_beats_the_constant_action_and_a_data_set_without_actions_is_refused(
    field: Path, tmp_path: Path
) -> None:
    from analysis.dataset import export  # noqa: PLC0415
    from workbench.model.checkpoint import ModelError  # noqa: PLC0415
    from workbench.model.train import TrainOptions, score, train  # noqa: PLC0415

    ds = export(field, "tb3-train", spec=EXAMPLES / "turtlebot3.toml")
    m = train(ds, "ridge", TrainOptions(), out=tmp_path / "ridge", progress=False)
    res = score(m.checkpoint, ds)
    for k in ("are_pct", "mae_cmd_wz_radps"):
        assert res.scores[k] < res.baseline[k], k
        assert res.better_than_baseline[k], res.intervals[k]
    wx = export(field, "wx-train", spec=EXAMPLES / "wetexplorer.toml")
    with pytest.raises(ModelError, match="no actions"):
        train(wx, "ridge", TrainOptions(), out=tmp_path / "wx", progress=False)


@needs_field_logs
def test_a_cloned_driver_drives_the_twin_from_held_out_start_states(field: Path, tmp_path: Path) -> None:
    from analysis.dataset import export  # noqa: PLC0415
    from workbench.model.checkpoint import ModelError  # noqa: PLC0415
    from workbench.model.train import TrainOptions, train  # noqa: PLC0415
    from workbench.model.twin_loop import evaluate  # noqa: PLC0415

    ds = export(field, "tb3-twin", spec=EXAMPLES / "turtlebot3-twin.toml")
    m = train(ds, "ridge", TrainOptions(), out=tmp_path / "ridge", progress=False)
    res = evaluate(m.checkpoint, "turtlebot3-burger", ds).to_json()
    (row,) = res["table"]
    assert row["steps"] > 50 and row["path_m"] > 0.5
    assert row["replay_end_m"] < 0.25 * row["path_m"]  # the twin replaying the record stays near it
    assert all(np.isfinite(v) for v in res["median"].values())
    full = export(field, "tb3-scan", spec=EXAMPLES / "turtlebot3.toml")
    m2 = train(full, "ridge", TrainOptions(), out=tmp_path / "r2", progress=False)
    with pytest.raises(ModelError, match=r"the twin cannot compute the observation\(s\) accel_x_mps2"):
        evaluate(m2.checkpoint, "turtlebot3-burger", full)


@needs_field_logs
def test_a_lerobot_export_comes_back_through_ingest_within_float32(field: Path, tmp_path: Path) -> None:
    from analysis.dataset import export  # noqa: PLC0415
    from analysis.frames import topic_frame  # noqa: PLC0415
    from ingest.runner import ingest  # noqa: PLC0415

    ds = export(field, "tb3-lr", spec=EXAMPLES / "turtlebot3.toml", fmt="lerobot", lerobot_file_mb=0.02)
    files = sorted((ds / "lerobot" / "data").glob("chunk-*/file-*.parquet"))
    assert len(files) > 1  # data files of at most 20 kB: whole episodes in several files
    rows = ingest([str(ds / "lerobot")], tmp_path / "back", progress=False)
    assert [r.status for r in rows] == ["ingested"] * 5
    info = json.loads((ds / "info.json").read_text())
    steps = pl.concat(pl.read_parquet(ds / "pooled" / f"{s}.parquet") for s in ("train", "val", "test"))
    for eid in steps["episode_id"].unique().to_list():
        run = tmp_path / "back" / "runs" / f"lerobot-{eid}.mcap"
        ours = steps.filter(pl.col("episode_id") == eid).sort("step")
        state = topic_frame(run, "/lerobot/observation/state")
        action = topic_frame(run, "/lerobot/action")
        assert state.height == action.height == ours.height
        assert np.abs(state["log_time"].to_numpy() - ours["log_time"].to_numpy()).max() < 10_000  # ns
        for frame, names in ((state, info["features"]), (action, info["targets"])):
            for n in names:
                a, b = frame[n].to_numpy(), ours[n].to_numpy()
                assert np.allclose(a, b, rtol=2 * np.finfo(np.float32).eps, atol=0), n


@needs_field_logs
def test_lerobot_opens_a_real_log_export(field: Path) -> None:
    """With LeRobot installed (here, or in a side environment named by $LEROBOT_PYTHON)."""
    from analysis.dataset import export  # noqa: PLC0415

    python = os.environ.get("LEROBOT_PYTHON")
    if not python:
        pytest.importorskip("lerobot.datasets.lerobot_dataset", reason="lerobot is not installed")
        python = sys.executable
    ds = export(field, "tb3-open", spec=EXAMPLES / "turtlebot3.toml", fmt="lerobot", lerobot_file_mb=0.02)
    assert len(list((ds / "lerobot" / "data").glob("chunk-*/file-*.parquet"))) > 1
    run = subprocess.run(
        [
            python,
            "-c",
            "import sys; from lerobot.datasets.lerobot_dataset import LeRobotDataset as D; "
            "d = D('local/x', root=sys.argv[1]); print(d.num_episodes, len(d), tuple(d[0]['action'].shape))",
            str(ds / "lerobot"),
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
        timeout=600,
        check=False,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    meta = json.loads((ds / "lerobot" / "meta" / "info.json").read_text())
    assert run.stdout.strip().splitlines()[-1] == f"5 {meta['total_frames']} (2,)"


def test_splits_keep_a_run_a_day_or_a_vehicle_together() -> None:
    from analysis.dataset import _split_groups  # noqa: PLC0415

    rows = [
        {"run_id": f"r{i}", "episode_id": f"r{i}-e{k}", "day": f"2026-12-{10 + i % 4}", "vehicle": f"v{i % 3}"}
        for i in range(12)
        for k in range(3)
    ]
    for by, key in (("run", "run_id"), ("day", "day"), ("vehicle", "vehicle"), ("episode", "episode_id")):
        sp = parse_spec(_spec(splits={"by": by, "val": 0.25, "test": 0.25}))
        got = _split_groups(rows, sp, seed=3)
        assert set(got) == {r["episode_id"] for r in rows} and set(got.values()) == {"train", "val", "test"}
        of: dict[str, set[str]] = {}
        for r in rows:
            of.setdefault(r[key], set()).add(got[r["episode_id"]])
        assert all(len(v) == 1 for v in of.values()), by  # a group is in one split
        assert got == _split_groups(rows, sp, seed=3)  # the same seed, the same split
    sp = parse_spec(_spec(splits={"by": "vehicle", "val": 0.5, "test": 0.4}))  # 2 + 1 of 3 vehicles
    with pytest.raises(AnalysisError, match="cannot give a train split"):
        _split_groups(rows, sp, seed=0)
