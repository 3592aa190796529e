"""The kinematic backend: scripted encounters produce their condition, deterministic, contract-complete runs."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest

from sims.campaign import simulate_encounter
from sims.geometry import Box
from sims.kinematic import run_kinematic
from sims.scenario import Scenario, encounter
from workbench.core.config import Config, G, config_from_dict
from workbench.core.errors import ScenarioError
from workbench.core.logfile import LogReader

NOISELESS = config_from_dict({"sensors": {"sonar": {g: {"noise_std_m": 0.0} for g in "abcde"}}})


@pytest.mark.parametrize("condition", range(1, 16))
def test_each_encounter_triggers_its_condition(condition: int, config: Config) -> None:
    # Without range noise the first pattern seen is exactly the scripted condition.
    quiet = run_kinematic(encounter(condition, "flat", 0.0, seed=condition, config=NOISELESS), NOISELESS)
    assert next(int(c) for c in quiet.decision_condition if c) == condition
    # With the default noise the expert still sees that condition early and avoids the obstacle.
    rec = run_kinematic(encounter(condition, "flat", 0.0, seed=condition, config=config), config)
    first = int(np.argmax(rec.decision_condition > 0))
    assert condition in rec.decision_condition[first : first + 10].tolist()
    assert rec.outcome == "success", rec.metrics
    assert rec.metrics["min_clearance_m"] >= config.expert.safety_margin_m


def test_same_seed_same_bytes(tmp_path: Path, config: Config) -> None:
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    simulate_encounter(11, "downhill", 7.0, 5, a, config)
    simulate_encounter(11, "downhill", 7.0, 5, b, config)
    simulate_encounter(11, "downhill", 7.0, 6, c, config)
    digest = [hashlib.sha256(p.read_bytes()).hexdigest() for p in (a, b, c)]
    assert digest[0] == digest[1] != digest[2]


@pytest.mark.parametrize(("kind", "sign"), [("uphill", 1.0), ("downhill", -1.0)])
def test_imu_reads_gravity_along_the_slope(kind: str, sign: float, config: Config) -> None:
    rec = run_kinematic(encounter(3, kind, 20.0, seed=1, config=config), config)
    steady = slice(50, 150)  # cruising before the obstacle, constant speed
    ax = float(np.median(rec.imu_accel[steady, 0]))
    az = float(np.median(rec.imu_accel[steady, 2]))
    assert ax == pytest.approx(sign * G * math.sin(math.radians(20.0)), abs=0.02)
    assert az == pytest.approx(G * math.cos(math.radians(20.0)), abs=0.02)


def test_cross_slope_rolls_the_vehicle(config: Config) -> None:
    rec = run_kinematic(encounter(1, "cross", 10.0, seed=1, config=config), config)
    ay = float(np.median(rec.imu_accel[50:150, 1]))
    assert ay == pytest.approx(G * math.sin(math.radians(10.0)), abs=0.02)


def test_run_file_holds_run_metadata_and_scenario(sim_run: Path) -> None:
    with LogReader(sim_run) as r:
        meta = r.metadata()["run"]
        dec = r.read_columns("/expert/decision")
        stab = r.read_columns("/stability")
    assert meta["slope_kind"] == "cross" and meta["seed"] == "3" and meta["outcome"] == "success"
    assert set(dec["phase"]) >= {"cruise", "avoid", "pass", "return"}
    assert 8 in set(dec["condition"].tolist())
    assert stab["dse"].max() < Config().stability.dse_critical
    assert not stab["exceeded"].any()


def test_bad_requests_are_refused(config: Config) -> None:
    with pytest.raises(ScenarioError, match="condition"):
        encounter(16, config=config)
    with pytest.raises(ScenarioError, match="slope kind"):
        encounter(3, "sideways", 5.0, config=config)
    with pytest.raises(ScenarioError, match="0-45"):
        encounter(3, "uphill", 50.0, config=config)
    with pytest.raises(ScenarioError, match="seed"):
        encounter(3, "uphill", 5.0, seed=-2, config=config)
    steep = encounter(3, "uphill", 35.0, config=config)
    assert steep.warnings and "climbing limit" in steep.warnings[0]


def test_obstacle_on_the_start_pose_is_refused(config: Config) -> None:
    sc = Scenario("overlap", 3, "flat", 0.0, 0, (Box(0.2, 0.0, 0.3, 0.3),))
    with pytest.raises(ScenarioError, match="overlaps the start"):
        run_kinematic(sc, config)
