"""Figures written the one way the workbench writes files: matplotlib without a display (its
import deferred to the first figure: the CLI starts without it), the format the file's suffix
names, through a temporary name renamed on success."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from workbench.core.files import write_bytes_atomic


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib  # noqa: PLC0415 - matplotlib only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 150) -> Path:
    """Lay ``fig`` out, write it to ``path`` in the format its suffix names (png without one)
    and close it."""
    out = Path(path)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format=out.suffix.lstrip(".").lower() or "png", dpi=dpi)
    pyplot().close(fig)
    return write_bytes_atomic(out, buf.getvalue())


__all__ = ["pyplot", "save_figure"]
