"""Overlay the roll and pitch of two runs (for example a field run and its simulated twin) in a PNG.

python examples/overlay_attitude.py RUN_A.mcap RUN_B.mcap --out attitude.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.api import open_run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--out", default="attitude.png")
    args = ap.parse_args()
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for path in (args.a, args.b):
        imu = open_run(path).imu()
        t = (imu["log_time"].to_numpy() - int(imu["log_time"][0])) / 1e9
        for ax, col in zip(axes, ("roll", "pitch"), strict=True):
            ax.plot(t, np.degrees(imu[col].to_numpy()), label=Path(path).stem)
            ax.set_ylabel(f"{col} (deg)")
    axes[0].legend()
    axes[1].set_xlabel("time since start (s)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
