"""The guide pages test_readme.py leaves to this file (see HERE there): each page's workbench
commands run as a user would run them, on the other pytest-xdist worker."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_readme import HERE, PAGES, run_page  # type: ignore[import-not-found]


@pytest.mark.parametrize("page", [p for p in PAGES if p not in HERE])
def test_every_command_of_a_guide_runs(page: str, tmp_path: Path) -> None:
    run_page(page, tmp_path)
