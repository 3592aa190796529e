"""The learned controller: models, training, checkpoints, ONNX, Table V, and closed loop."""

# ruff: noqa: E402 - torch is optional: the module skips before importing what needs it

from __future__ import annotations

import json
import math
import os
import pickle
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

torch = pytest.importorskip("torch")

from analysis.dataset import FEATURES, TARGETS, export, run_steps
from analysis.frames import AnalysisError
from ingest.simrun import write_sim_run
from sims.campaign import run
from sims.scenario import encounter
from workbench.core.config import TABLE_I, Config
from workbench.core.expert import ExpertController
from workbench.core.features import EXTRAS, SINCE_ECHO_CAP_S, EchoMemory, FeatureStream
from workbench.model import onnx_io, registry
from workbench.model.checkpoint import ModelError, check_features, load
from workbench.model.closed_loop import evaluate as closed_loop
from workbench.model.closed_loop import wilson
from workbench.model.policy import LearnedController
from workbench.model.table_v import evaluate as table_v
from workbench.model.table_v import interval
from workbench.model.train import Trained, TrainOptions, train

QUICK = TrainOptions(slope_class="updown", epochs=3, stride=5, patience=2)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sims.sweep import sweep  # noqa: PLC0415

    root = tmp_path_factory.mktemp("learn")
    sweep("paper-500", root, Config(), backend="kinematic", workers=2, limit=60, progress=False)
    return export(root, "m", window=10, rate_hz=20.0)


@pytest.fixture(scope="module")
def trained(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Trained:
    return train(dataset, "attention_lstm", QUICK, out=tmp_path_factory.mktemp("att"), progress=False)


def test_every_model_maps_windows_to_two_speeds() -> None:
    x = torch.randn(4, 10, 12)
    for name in registry.SPECS:
        y = registry.build(name, 12, 2, 10)(x)
        assert tuple(y.shape) == (4, 2), name
    net = registry.build("attention_lstm", 12, 2, 10)
    y, alpha, beta = net.attend(x)
    assert tuple(alpha.shape) == (4, 10, 12) and tuple(beta.shape) == (4, 10)
    assert torch.allclose(alpha.sum(dim=2), torch.ones(4, 10)) and torch.allclose(beta.sum(dim=1), torch.ones(4))
    with pytest.raises(ModelError, match="unknown model 'xgboost'"):
        registry.spec("xgboost")


def test_lookup_is_table_i() -> None:
    from workbench.model.lookup import Lookup, LookupConfig  # noqa: PLC0415

    net = Lookup(12, 2, 10, LookupConfig())
    for row in TABLE_I:
        x = torch.full((1, 10, 12), 5.0)
        for g, bit in enumerate(row.pattern):
            if bit:
                x[0, -1, g] = 1.0
        assert net(x)[0].tolist() == pytest.approx([row.omega_l, row.omega_r]), row.condition
    assert net(torch.full((1, 10, 12), 5.0))[0].tolist() == pytest.approx([5.5, 5.5])


def test_training_writes_a_safe_checkpoint_onnx_and_metrics(trained: Trained, dataset: Path) -> None:
    m = trained
    folder = Path(m.checkpoint).parent
    assert json.loads((folder / "metrics.json").read_text()) == json.loads(json.dumps(m.to_json()))
    assert 1 <= m.epochs_run <= 3 and m.history and m.test_windows > 0
    assert set(m.test) == {"are_pct", "loss", "mae", "rmse"} and m.test["are_pct"] > 0
    # plain tensors and values only: the strict loader reads it
    raw = torch.load(folder / "model.pt", weights_only=True)
    assert raw["format"] == "tracked-workbench/checkpoint" and raw["meta"]["features"] == list(FEATURES)
    ck = load(folder)
    assert ck.meta["slope_class"] == "updown" and ck.meta["train_runs"] and ck.meta["versions"]["torch"]
    manifest = json.loads((dataset / "info.json").read_text())
    assert ck.meta["train_runs"] == manifest["sets"]["updown"]["runs"]["train"]
    # ONNX carries the same metadata and computes the same speeds
    meta = onnx_io.metadata(folder / "model.onnx")
    assert meta["features"] == list(FEATURES) and meta["window"] == 10 and meta["model"] == "attention_lstm"
    x = np.random.default_rng(0).normal(size=(5, 10, 12)).astype(np.float32) + 2.0
    sess = onnx_io.session(folder / "model.onnx")
    with torch.inference_mode():
        ref = ck.policy()(torch.from_numpy(x)).numpy()
    assert np.allclose(sess.run(None, {"features": x})[0], ref, atol=1e-4)


def test_training_is_deterministic_per_seed(dataset: Path, tmp_path: Path) -> None:
    a = train(dataset, "gru", QUICK, out=tmp_path / "a", progress=False)
    b = train(dataset, "gru", QUICK, out=tmp_path / "b", progress=False)
    c = train(dataset, "gru", TrainOptions(**{**QUICK.__dict__, "seed": 1}), out=tmp_path / "c", progress=False)
    assert a.history == b.history and a.test == b.test
    assert a.history != c.history


def test_ridge_beats_the_memoryless_lookup_on_validation(dataset: Path, tmp_path: Path) -> None:
    r = train(dataset, "ridge", QUICK, out=tmp_path / "r", progress=False)
    lk = train(dataset, "lookup", QUICK, out=tmp_path / "l", progress=False)
    assert r.fit["lambda"] in registry.spec("ridge").config().lambdas
    assert r.val["loss"] < lk.val["loss"]


def test_hostile_and_broken_checkpoints_give_one_line(trained: Trained, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self) -> tuple:
            return (os.system, (f"touch {marker}",))

    bare = tmp_path / "bare.pt"
    bare.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(ModelError, match="bare pickle is never loaded"):
        load(bare)
    # the same payload inside a torch zip archive
    zipped = tmp_path / "zipped.pt"
    torch.save({"format": "tracked-workbench/checkpoint", "x": Payload()}, zipped)
    marker.unlink(missing_ok=True)
    with pytest.raises(ModelError, match="never unpickled"):
        load(zipped)
    assert not marker.exists()
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ModelError, match="not a workbench checkpoint"):
        load(foreign)
    good = Path(trained.checkpoint).read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(ModelError):
        load(cut)
    with zipfile.ZipFile(cut.with_name("x.zip"), "w") as z:
        z.writestr("hello.txt", "not a model")
    with pytest.raises(ModelError):
        load(cut.with_name("x.zip"))
    ck = load(trained.checkpoint)
    manifest = {"features": [*FEATURES[:11], "speed"], "targets": list(TARGETS), "window": 10, "rate_hz": 20.0}
    with pytest.raises(ModelError, match="differ from the checkpoint's"):
        check_features(ck, manifest, "data set X")
    with pytest.raises(ModelError, match=r"wants 10 at 20\.0 Hz"):
        check_features(ck, {**manifest, "features": list(FEATURES), "window": 5}, "data set X")


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x80\x04K\x01.")
    for argv in (
        ["evaluate", "closed-loop", "--model", str(bad), "--preset", "paper-500", "--runs", "1"],
        ["train", "--dataset", str(tmp_path), "--model", "attention_lstm"],
        ["train", "--dataset", str(tmp_path), "--model", "transformer"],
    ):
        p = subprocess.run([sys.executable, "-m", "workbench.cli", *argv], check=False, capture_output=True, text=True)
        assert p.returncode == 2, argv
        assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr


def test_controller_sees_what_the_data_set_holds(tmp_path: Path) -> None:
    """No train/serve skew: the features a controller builds equal the exported ones, the
    echo-memory extras (history beyond any window) included."""
    cfg = Config()
    caps = tuple(g.max_range_m for g in cfg.sensors.sonar.groups())
    names = (*FEATURES, *EXTRAS)
    stream = FeatureStream(names, caps, cfg.expert.trigger_distance_m)

    class Spy(ExpertController):
        def reset(self, initial_heading: float) -> None:
            super().reset(initial_heading)
            stream.reset(initial_heading)
            self.rows = []

        def step(self, obs):  # type: ignore[no-untyped-def]
            self.rows.append((obs.t_ns, stream.row(obs)))
            return super().step(obs)

    spy = Spy(cfg)
    rec = run(encounter(11, "downhill", 8.0, 3, cfg), cfg, "physics", controller=spy)
    steps = run_steps(write_sim_run(rec, tmp_path / "r.mcap", cfg), 20.0, extras=EXTRAS)
    seen = pl.DataFrame(
        {"log_time": [t for t, _ in spy.rows], **{f: [r[i] for _, r in spy.rows] for i, f in enumerate(names)}}
    )
    j = steps.join(seen, on="log_time", suffix="_c")
    assert j.height == steps.height > 100
    for f in names:
        assert np.abs(j[f].to_numpy() - j[f"{f}_c"].to_numpy()).max() < 1e-5, f
    since = j["since_echo_s"].to_numpy()
    assert since[0] == SINCE_ECHO_CAP_S and since.min() == 0.0  # no echo at the start, then the obstacle's
    turned = j["turned_since_echo_rad"].to_numpy()
    assert np.abs(turned).max() > 0.2  # the return turn after the obstacle shows in it


def test_echo_memory_by_hand() -> None:
    mem = EchoMemory(1.5)
    far, near = (math.inf,) * 5, (math.inf, 1.2, math.inf, math.inf, math.inf)
    assert mem.update(0, far, 0.1) == (SINCE_ECHO_CAP_S, 0.0)
    assert mem.update(1_000_000_000, near, 0.2) == (0.0, 0.0)
    since, turned = mem.update(3_500_000_000, far, 0.7)
    assert since == pytest.approx(2.5) and turned == pytest.approx(0.5)
    assert mem.update(3_600_000_000, (1.5, math.nan, 9, 9, 9), -3.0)[0] == 0.0  # at L_T counts; NaN never
    since, turned = mem.update(20_000_000_000, far, 3.0)
    assert since == SINCE_ECHO_CAP_S and turned == pytest.approx(6.0 - 2 * math.pi)  # wrapped


def test_closed_loop_and_wilson(trained: Trained) -> None:
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    lo, hi = wilson(45, 50)
    assert lo < 0.9 < hi
    res = closed_loop(trained.checkpoint, "paper-500", runs=3, backend="kinematic", workers=1, progress=False)
    assert res.runs == 3 and res.drivers["model"].runs == res.drivers["expert"].runs == 3
    used = set(load(trained.checkpoint).meta["train_runs"])
    assert not used & {e["run_id"] for e in res.episodes}
    assert {e["slope_kind"] for e in res.episodes} <= {"flat", "uphill", "downhill"}
    ctl = LearnedController(trained.checkpoint)
    assert ctl.engine == "onnx"
    assert LearnedController(trained.checkpoint, engine="torch").engine == "torch"


def test_table_v_small(dataset: Path, tmp_path: Path) -> None:
    res = table_v(
        dataset,
        seeds=2,
        models=("bp", "ridge", "lookup"),
        classes=("updown",),
        opts=QUICK,
        workers=2,
        out=tmp_path,
        progress=False,
    )
    row = res.table["updown"]["bp"]["are_pct"]
    assert row["ci95"][0] <= row["mean"] <= row["ci95"][1] and len(row["values"]) == 2
    assert res.table["all"]["ridge"]["mae"]["mean"] == pytest.approx(res.table["updown"]["ridge"]["mae"]["mean"])
    assert json.loads((tmp_path / "table-v.json").read_text()) == json.loads(json.dumps(res.to_json()))
    md = Path(res.markdown).read_text()
    assert "| BP (MLP) |" in md and "34.11" in md
    for f in res.figures:
        assert Path(f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert interval([1.0, 2.0, 3.0])["ci95"] == pytest.approx([2 - 2.484, 2 + 2.484], abs=1e-3)


def test_an_interrupted_table_v_keeps_its_finished_fits(dataset: Path, tmp_path: Path) -> None:
    from workbench.model.fits import FIT_KEY  # noqa: PLC0415

    root = dataset.parent.parent / "models" / f"table-v-{dataset.name}"

    def run(opts: TrainOptions) -> tuple[dict[str, float], list[int]]:
        res = table_v(dataset, seeds=2, models=("ridge",), classes=("updown",), opts=opts, workers=1, progress=False)
        written = [(root / f"updown-ridge-s{s}" / "metrics.json").stat().st_mtime_ns for s in range(2)]
        return res.per_run_are["ridge"], written

    first, written = run(QUICK)
    assert all((root / f"updown-ridge-s{s}" / FIT_KEY).is_file() for s in range(2))
    report = dataset.parent.parent / "reports" / f"table-v-{dataset.name}"
    assert "none of them was fitted" in (report / "table-v.md").read_text()  # no empty Fig. 11/12
    assert not list(report.glob("fig1*.png"))
    (root / "updown-ridge-s1" / FIT_KEY).unlink()  # as if the run was killed while this fit ran
    again, rewritten = run(QUICK)
    assert rewritten[0] == written[0] and rewritten[1] != written[1]  # the first kept, the second fitted again
    assert again == first  # and the table is what an uninterrupted run gives
    _, changed = run(replace(QUICK, epochs=4))  # other options: nothing kept
    assert changed[0] != rewritten[0] and changed[1] != rewritten[1]


def test_scoring_a_checkpoint_checks_the_data_set(trained: Trained, dataset: Path) -> None:
    from workbench.model.train import score  # noqa: PLC0415

    again = score(trained.checkpoint, dataset, "test")
    assert again.scores["are_pct"] == pytest.approx(trained.test["are_pct"], rel=1e-5)
    other = export(dataset.parent.parent, "w8", window=8, rate_hz=20.0)
    with pytest.raises(ModelError, match="windows of 8 steps"):
        score(trained.checkpoint, other)
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "evaluate",
            "dataset",
            "--model",
            trained.checkpoint,
            "--dataset",
            str(other),
        ],
        check=False,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "windows of 8 steps" in p.stderr


def test_a_foreign_or_garbage_onnx_never_drives(trained: Trained, dataset: Path, tmp_path: Path) -> None:
    """model.onnx is checked against the checkpoint beside it before it drives."""
    import shutil  # noqa: PLC0415

    own = Path(trained.checkpoint).parent
    assert LearnedController(own / "model.pt").engine == "onnx"  # its own export passes
    garbage = tmp_path / "garbage"
    shutil.copytree(own, garbage)
    (garbage / "model.onnx").write_bytes(b"\x08\x07 not a protobuf at all" * 10)
    with pytest.raises(ModelError, match="not a readable ONNX model"):
        LearnedController(garbage / "model.pt")
    other = train(dataset, "gru", QUICK, out=tmp_path / "gru", progress=False)
    foreign = tmp_path / "foreign"
    shutil.copytree(own, foreign)
    assert other.onnx is not None
    shutil.copy(Path(other.onnx), foreign / "model.onnx")
    with pytest.raises(ModelError, match="not the export of"):
        LearnedController(foreign / "model.pt")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "evaluate",
            "closed-loop",
            "--model",
            str(foreign),
            "--preset",
            "paper-500",
            "--runs",
            "1",
            "--backend",
            "kinematic",
            "--workers",
            "1",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert p.returncode == 2 and "not the export of" in p.stderr and "Traceback" not in p.stderr


def test_every_network_learns_more_than_a_constant(dataset: Path, tmp_path: Path) -> None:
    """On a small data set each network's validation loss (MSE of the speeds in units of their
    deviation) is well below a constant predictor's (the training mean: about 1). Measured with
    these settings: 0.35-0.42 against a constant's 1.01 (at 6 epochs of every 3rd window:
    0.28-0.40, at 2.4 times the cost)."""
    from workbench.model.train import load_split  # noqa: PLC0415

    va, info = load_split(dataset, "updown", "val")
    mean = np.array([info["stats"][t]["mean"] for t in TARGETS])
    sd = np.array([info["stats"][t]["std"] for t in TARGETS])
    constant = float(np.mean(((va.y - mean) / sd) ** 2))
    assert constant > 0.5
    for name in registry.NETWORKS:
        m = train(
            dataset,
            name,
            TrainOptions(slope_class="updown", epochs=4, stride=6, patience=3, seed=1),
            out=tmp_path / name,
            progress=False,
        )
        assert m.val["loss"] < 0.6 * constant, (name, m.val["loss"], constant)


def test_extras_go_from_the_export_through_training_and_dagger_to_the_driver(dataset: Path) -> None:
    from workbench.model.dagger import DaggerOptions, dagger  # noqa: PLC0415

    campaign = dataset.parent.parent
    with pytest.raises(AnalysisError, match="choose each at most once from since_echo_s"):
        export(campaign, "bad", window=10, extras=("speed",))
    ds = export(campaign, "x", window=10, extras=("turned_since_echo_rad", "since_echo_s"))
    info = json.loads((ds / "info.json").read_text())
    assert info["features"] == [*FEATURES, *EXTRAS] and info["units"][-2:] == ["s", "rad"]
    assert info["trigger_distance_m"] == 1.5 and info["columns"]["since_echo_s"]["unit"] == "s"
    quick = TrainOptions(epochs=1, patience=1, lr=0.005, batch=256, stride=8)
    opts = DaggerOptions(rounds=1, episodes=2, select=1, backend="kinematic", workers=1, first_epochs=1, train=quick)
    out = ds.parent / "dg-x"
    m = dagger(ds, "bp", out, opts, Config(), slope_class="updown", progress=False)
    with np.load(out / "round-1" / "episodes.npz") as z:
        assert z["features"].shape[1] == 14 and z["features"][0, 12] == SINCE_ECHO_CAP_S
    ck = load(out)
    assert ck.features == [*FEATURES, *EXTRAS] and ck.meta["trigger_distance_m"] == 1.5
    assert m.rounds[1].select["runs"] == 1  # the checkpoint with extras drove the selection scene
    ctl = LearnedController(out)
    assert ctl.stream.order == list(range(14))
    with pytest.raises(ModelError, match="has other input features"):
        dagger(
            ds.parent / "m",
            "bp",
            ds.parent / "dg-y",
            replace(opts, init=str(out / "model.pt")),
            Config(),
            "updown",
            False,
        )


def test_an_interrupted_dagger_run_resumes_to_the_same_model(dataset: Path, tmp_path: Path) -> None:
    from workbench.model.dagger import DaggerOptions, dagger  # noqa: PLC0415

    quick = TrainOptions(epochs=1, patience=1, lr=0.005, batch=256, stride=8)
    opts = DaggerOptions(rounds=2, episodes=2, select=0, backend="kinematic", workers=1, first_epochs=1, train=quick)
    whole = dagger(dataset, "gru", tmp_path / "whole", opts, Config(), slope_class="updown", progress=False)
    dagger(dataset, "gru", tmp_path / "cut", replace(opts, rounds=1), Config(), slope_class="updown", progress=False)
    assert (tmp_path / "cut" / "round-1" / "episodes.npz").is_file()
    resumed = dagger(dataset, "gru", tmp_path / "cut", opts, Config(), slope_class="updown", progress=False)
    assert [r.train_windows for r in resumed.rounds] == [r.train_windows for r in whole.rounds]
    a, b = load(tmp_path / "whole").state, load(tmp_path / "cut").state
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ModelError, match=r"holds another DAgger run \(different --beta\)"):
        dagger(dataset, "gru", tmp_path / "cut", replace(opts, beta0=0.9), Config(), "updown", progress=False)
    # Round 0 from a checkpoint already trained: no training, and the rounds after it as before.
    first = str(tmp_path / "whole" / "round-0" / "model.pt")
    init = dagger(dataset, "gru", tmp_path / "init", replace(opts, rounds=1, init=first), Config(), "updown", False)
    assert init.rounds[0].epochs_run == 0
    for r in ("round-0", "round-1"):
        a, b = load(tmp_path / "whole" / r).state, load(tmp_path / "init" / r).state
        assert all(torch.equal(a[k], b[k]) for k in a), r
    with pytest.raises(ModelError, match="the checkpoint is a gru, not a lstm"):
        dagger(dataset, "lstm", tmp_path / "bad", replace(opts, init=first), Config(), "updown", progress=False)


def test_closed_loop_reports_breakdowns_and_the_dse_margin(trained: Trained) -> None:
    from workbench.model.closed_loop import markdown  # noqa: PLC0415

    res = closed_loop(trained.checkpoint, "paper-500", runs=4, backend="kinematic", workers=1, progress=False)
    for d in ("model", "expert"):
        s = res.drivers[d]
        assert sum(b["runs"] for b in s.by_slope.values()) == 4 == sum(b["runs"] for b in s.by_condition.values())
        assert s.dse_margin is not None and s.dse_max is not None
        assert s.dse_margin["max"] == pytest.approx(s.dse_max["max"] / 7.26)
    md = markdown(res)
    assert "DSE margin" in md and "| slope kind |" in md and "| condition |" in md
    assert "model_above_critical_where_expert_below" in res.to_json()
    hard = closed_loop(trained.checkpoint, "hard-300", runs=2, backend="kinematic", workers=1, progress=False)
    assert hard.runs == 2 and {e["slope_kind"] for e in hard.episodes} <= {"flat", "uphill", "downhill"}


def test_tune_chooses_on_validation_and_table_v_takes_the_choice(dataset: Path, tmp_path: Path) -> None:
    import json  # noqa: PLC0415

    from workbench.model.tune import parse_grid, tune  # noqa: PLC0415

    res = tune(dataset, "bp", parse_grid(["hidden=4,32"]), QUICK, workers=2, out=tmp_path / "t", progress=False)
    vals = {r.settings["hidden"]: r.val_are_pct for r in res.trials}
    assert res.best.val_are_pct == min(vals.values()) and res.set.startswith("bp:hidden=")
    for r in res.trials:  # no trial keeps a test score to peek at
        assert "test" not in json.loads((Path(r.folder) / "metrics.json").read_text())
    sizes = {json.loads((Path(r.folder) / "metrics.json").read_text())["parameters"] for r in res.trials}
    assert len(sizes) == 2  # the setting reached the network
    assert "(chosen)" in (tmp_path / "t" / "tune.md").read_text()
    with pytest.raises(ModelError, match="has no setting 'width'"):
        tune(dataset, "bp", parse_grid(["width=4"]), QUICK, out=tmp_path / "u", progress=False)
    with pytest.raises(ModelError, match="KEY=V1,V2"):
        parse_grid(["hidden"])
    tv = table_v(
        dataset,
        seeds=1,
        models=("bp",),
        classes=("updown",),
        opts=QUICK,
        out=tmp_path / "tv",
        progress=False,
        overrides={"bp": {"hidden": "4", "lr": "0.01"}},
    )
    assert (
        tv.overrides == {"bp": {"hidden": "4", "lr": "0.01"}}
        and "BP (MLP): hidden=4, lr=0.01" in Path(tv.markdown).read_text()
    )


def test_degenerate_normalisation_and_a_lying_onnx_are_refused(trained: Trained, tmp_path: Path) -> None:
    """A checkpoint whose statistics hold NaN or a zero deviation (no model.onnx beside it), and a
    foreign ONNX graph that carries the real export's metadata: one line each, never a drive."""
    import shutil  # noqa: PLC0415

    import onnx  # noqa: PLC0415
    from onnx import TensorProto, helper  # noqa: PLC0415

    own = Path(trained.checkpoint).parent
    raw = torch.load(own / "model.pt", map_location="cpu", weights_only=True)
    for key, value, said in (("x_std", float("nan"), "NaN"), ("y_std", 0.0, "zero or negative deviation")):
        bad = tmp_path / key
        bad.mkdir()
        stats = {k: v.clone() for k, v in raw["stats"].items()}
        stats[key][0] = value
        torch.save({**raw, "stats": stats}, bad / "model.pt")
        with pytest.raises(ModelError, match=said):
            load(bad / "model.pt")
    liar = tmp_path / "liar"
    shutil.copytree(own, liar)
    real = onnx.load(str(own / "model.onnx"))
    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])],
        "foreign",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for prop in real.metadata_props:
        model.metadata_props.add(key=prop.key, value=prop.value)
    onnx.save(model, str(liar / "model.onnx"))
    with pytest.raises(ModelError, match="graph does not match its metadata"):
        LearnedController(liar / "model.pt")


def test_the_test_set_is_scored_once_unless_asked_again(dataset: Path, tmp_path: Path) -> None:
    import shutil  # noqa: PLC0415

    from workbench.model.closed_loop import TEST_LEDGER, TEST_SEED_BASE  # noqa: PLC0415

    m = train(dataset, "ridge", QUICK, out=tmp_path / "ridge", progress=False)
    ckpt = Path(m.checkpoint)
    res = closed_loop(ckpt, "paper-500", runs=2, backend="kinematic", workers=1, progress=False, test=True)
    assert res.scenes == "test" and res.seed_base == TEST_SEED_BASE["paper-500"]
    assert res.test_set == {"use": 1, "again": False}
    with pytest.raises(ModelError, match="test set is used once"):
        closed_loop(ckpt, "paper-500", runs=2, backend="kinematic", workers=1, progress=False, test=True)
    again = closed_loop(
        ckpt, "paper-500", runs=2, backend="kinematic", workers=1, progress=False, test=True, again=True
    )
    assert again.test_set == {"use": 2, "again": True}
    ledger = json.loads((ckpt.parent / TEST_LEDGER).read_text())
    assert [u["again"] for u in ledger] == [False, True] and ledger[0]["runs"] == 2
    shutil.rmtree(tmp_path / "ridge")
