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

# The files that take longest (measured on 2 cores: 1-5 minutes each), first. ``make test`` hands
# files to two xdist workers in collection order (``--dist loadfile --no-loadscope-reorder``;
# xdist would otherwise start with the files that hold the most tests), so the long ones start
# first and the short ones fill in after, instead of one long file running alone at the end.
SLOW_FIRST = (
    "test_model.py",
    "test_readme.py",
    "test_guides.py",
    "test_dagger.py",
    "test_cli.py",
    "test_ingest_real.py",
    "test_viewer_browser.py",
    "test_twin.py",
    "test_hostile.py",
)


# Left out of ``make test-fast`` (the quick inner loop): the files above, and these, which build
# campaigns, train, start clusters or run the simulator for minutes.
NOT_FAST = (
    *SLOW_FIRST,
    "test_testday.py",
    "test_examples.py",
    "test_scale.py",
    "test_sweep.py",
    "test_live.py",
    "test_results.py",
    "test_report.py",
    "test_analysis.py",
    "test_store_s3.py",
)
# and these tests of quick files, each 10-20 s here: the exhaustive fuzzing and round trips
NOT_FAST_TESTS = (
    "test_recover_never_raises_and_never_invents_a_message",
    "test_every_flipped_bit_is_detected",
    "test_the_command_table_json_plot_and_a_bad_pitch",
    "test_every_topic_round_trips_through_rosbags",
    "test_every_topic_round_trips_through_mcap_ros2",
    "test_memory_does_not_follow_the_file",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(SLOW_FIRST)))  # stable: file order kept within
    for item in items:
        if item.path.name in NOT_FAST or item.name.split("[")[0] in NOT_FAST_TESTS:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def config() -> Config:
    return Config()


@pytest.fixture(scope="session")
def sim_run(tmp_path_factory: pytest.TempPathFactory, config: Config) -> Path:
    """One complete kinematic run on a cross slope: every contract topic."""
    out = tmp_path_factory.mktemp("run") / "run.mcap"
    simulate_encounter(8, "cross", 6.0, 3, out, config)
    return out
