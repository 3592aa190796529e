"""The allocator settings ``import workbench`` makes on glibc (workbench/__init__.py)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

SAYS = "import workbench; print(workbench._keep_freed_memory())"


def _said(**env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", SAYS], env={**clean, **env}, capture_output=True, text=True, check=True)
    return out.stdout.strip()


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the settings are glibc's")
def test_glibc_keeps_freed_memory_and_two_heaps() -> None:
    assert _said() == "True"  # both mallopt calls took
    # the environment's own choice is left alone, and still counts as holding
    assert _said(MALLOC_TOP_PAD_="131072", MALLOC_ARENA_MAX="8") == "True"
