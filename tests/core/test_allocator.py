"""The allocator settings ``workbench ingest`` makes on glibc (``workbench.keep_freed_memory``)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

SAYS = "import workbench; print(workbench.keep_freed_memory())"


def _said(**env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", SAYS], env={**clean, **env}, capture_output=True, text=True, check=True)
    return out.stdout.strip()


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the settings are glibc's")
def test_glibc_takes_the_settings_unless_the_environment_chose() -> None:
    assert _said() == "True"  # every mallopt call took
    assert _said(MALLOC_ARENA_MAX="8") == "False"  # the environment's own tuning is left alone
