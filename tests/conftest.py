"""Shared fixtures: small runs built by code."""

from __future__ import annotations

from pathlib import Path

import pytest

from sims.campaign import simulate_encounter
from workbench.core.config import Config


@pytest.fixture(scope="session")
def config() -> Config:
    return Config()


@pytest.fixture(scope="session")
def sim_run(tmp_path_factory: pytest.TempPathFactory, config: Config) -> Path:
    """One complete kinematic run on a cross slope: every contract topic."""
    out = tmp_path_factory.mktemp("run") / "run.mcap"
    simulate_encounter(8, "cross", 6.0, 3, out, config)
    return out
