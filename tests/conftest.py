"""Shared fixtures: small runs built by code."""

from __future__ import annotations

import os
import secrets
from pathlib import Path

import pytest

from sims.campaign import simulate_encounter
from workbench.core.config import Config

# Ray 2.61 and later authenticate every cluster, local ones included, with a token. One token for
# the whole session, shared by every Ray the tests start (a driver process keeps the first token
# it loads) and kept out of ~/.ray, where Ray would otherwise write one.
os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(16))


@pytest.fixture(scope="session")
def config() -> Config:
    return Config()


@pytest.fixture(scope="session")
def sim_run(tmp_path_factory: pytest.TempPathFactory, config: Config) -> Path:
    """One complete kinematic run on a cross slope: every contract topic."""
    out = tmp_path_factory.mktemp("run") / "run.mcap"
    simulate_encounter(8, "cross", 6.0, 3, out, config)
    return out
