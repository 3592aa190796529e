"""DAgger learns: on a toy campaign the model it hands out drives more held-out scenes than its
behaviour-cloned round 0 (issue 16, item 6). Its own file, so that a parallel run
(``make test``: two xdist workers, one file each) runs it beside the rest of the model tests."""

# ruff: noqa: E402 - torch is optional: the module skips before importing what needs it

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from analysis.dataset import export
from workbench.core.config import config_from_dict
from workbench.core.features import EXTRAS
from workbench.model.checkpoint import load
from workbench.model.closed_loop import evaluate as closed_loop
from workbench.model.train import TrainOptions


def test_dagger_improves_a_weak_clone_and_keeps_every_round(tmp_path: Path) -> None:
    # The toy of docs/results/closed-loop-selection.md: 12 kinematic expert runs (a weak clone: 8-11 of 30
    # held-out scenes), BP on the 14 inputs, 30 episodes a round, 20 selection scenes. Measured
    # for seeds 0 / 1 / 2 on 30 held-out scenes: round 0 10 / 8 / 11, the model DAgger hands out
    # after two rounds 18 / 19 / 14; round 2 on its own 18 / 5 / 9 (it is not reliably better:
    # the selection scenes choose among the rounds).
    from sims.sweep import sweep  # noqa: PLC0415
    from workbench.model.dagger import DaggerOptions, dagger  # noqa: PLC0415

    # The drive the toy was measured with (1.5 m/s^2, the default until 2026-12-21): with the
    # traction-bound drive the kinematic clone is no longer weak (15 of 30 at round 0, seed 1).
    cfg = config_from_dict({"vehicle": {"max_accel_mps2": 1.5}})
    camp = tmp_path / "toy"
    sweep("paper-500", camp, cfg, backend="kinematic", workers=2, limit=12, progress=False)
    ds = export(camp, "w40x", window=40, rate_hz=20.0, extras=EXTRAS)
    opts = DaggerOptions(
        rounds=2,
        episodes=30,
        select=20,
        backend="kinematic",
        workers=2,
        first_epochs=20,
        seed=1,
        train=TrainOptions(epochs=10, patience=3, lr=0.005, batch=64, stride=2),
    )
    m = dagger(ds, "bp", tmp_path / "dg", opts, cfg, slope_class="updown", progress=False)
    rounds = m.rounds
    assert [r.round for r in rounds] == [0, 1, 2] and rounds[1].beta == 0.5 and rounds[2].beta == 0.25
    assert rounds[2].train_windows > rounds[1].train_windows > rounds[0].train_windows
    assert rounds[1].learned_steps > 0  # the model really drove part of the rollouts
    assert rounds[2].learned_steps > rounds[1].learned_steps  # and more of them as beta decays
    for r in rounds[1:]:
        assert r.new_windows == r.train_windows - rounds[r.round - 1].train_windows
        assert np.isfinite(r.on_policy_before["loss"]) and sum(r.episode_outcomes.values()) == 30
    assert all(r.select["runs"] == 20 for r in rounds)
    saved = json.loads((tmp_path / "dg" / "metrics.json").read_text())
    assert len(saved["rounds"]) == 3 and all(Path(r["checkpoint"]).is_file() for r in saved["rounds"])
    ck = load(tmp_path / "dg")
    best = max(r.select["successes"] for r in rounds)
    assert m.chosen_round is not None and rounds[m.chosen_round].select["successes"] == best  # selection chooses
    assert ck.meta["dagger"]["round"] == m.chosen_round
    assert saved == json.loads(json.dumps(m.to_json()))
    assert any(r.startswith("dagger-r1-") for r in load(tmp_path / "dg" / "round-2").meta["train_runs"])
    # Learning, on scenes neither the data set, the rollouts nor the selection used.
    held = {
        name: closed_loop(
            path, "paper-500", runs=30, backend="kinematic", workers=2, progress=False, drivers=("model",), config=cfg
        )
        for name, path in (("round 0", tmp_path / "dg" / "round-0"), ("DAgger", tmp_path / "dg"))
    }
    before, after = (held[k].drivers["model"].successes for k in ("round 0", "DAgger"))
    assert after >= before + 5, (before, after)
