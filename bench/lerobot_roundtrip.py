"""A data set's LeRobot export, read back two ways: by `workbench ingest` (every episode a run) and,
where a Python with LeRobot is given (``--lerobot-python`` or ``$LEROBOT_PYTHON``), by LeRobot's
own ``LeRobotDataset``; both compared with the workbench's Parquet steps of the same data set.

    python bench/lerobot_roundtrip.py CAMPAIGN/datasets/NAME --ingested BACK_CAMPAIGN [--json]

``--ingested``: a campaign into which ``workbench ingest NAME/lerobot`` wrote the episodes. The
largest difference per feature is float32 rounding at most (the LeRobot file stores float32).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from analysis.frames import topic_frame  # noqa: E402

LEROBOT_SCRIPT = """
import json, sys
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("local/roundtrip", root=sys.argv[1])
state = np.stack([ds[i]["observation.state"].numpy() for i in range(len(ds))])
print(json.dumps({"episodes": ds.num_episodes, "frames": len(ds), "fps": ds.fps,
                  "state": state.astype(float).tolist()}))
"""


def steps_of(folder: Path) -> tuple[dict, pl.DataFrame]:
    info = json.loads((folder / "info.json").read_text())
    parts = [pl.read_parquet(folder / info["files"]["sets"]["pooled"][s]) for s in ("train", "val", "test")]
    return info, pl.concat(parts)


def _max_diff(a: np.ndarray, b: np.ndarray) -> float:
    both = np.isfinite(a) & np.isfinite(b)
    if not (np.isfinite(a) == np.isfinite(b)).all():
        return float("inf")  # a value missing on one side only
    return float(np.max(np.abs(a[both] - b[both]), initial=0.0))


def via_ingest(folder: Path, back: Path) -> dict:
    info, steps = steps_of(folder)
    key = "episode_id" if "episode_id" in steps.columns else "run_id"
    feats, targets = info["features"], info["targets"]
    worst: dict[str, float] = {}
    episodes = 0
    for eid in steps[key].unique(maintain_order=True).to_list():
        run = back / "runs" / f"lerobot-{eid}.mcap"
        ours = steps.filter(pl.col(key) == eid).sort("step")
        for topic, names in (("/lerobot/observation/state", feats), ("/lerobot/action", targets)):
            if not names:
                continue
            got = topic_frame(run, topic)
            if got.height != ours.height:
                raise SystemExit(f"{run}: {topic} has {got.height} messages, the data set {ours.height} steps")
            t_ours = ours["log_time"].to_numpy()
            t_dev = float(np.max(np.abs(got["log_time"].to_numpy() - t_ours))) / 1e9
            worst["log_time_s"] = max(worst.get("log_time_s", 0.0), t_dev)
            for n in names:
                d = _max_diff(got[n].to_numpy(), ours[n].to_numpy().astype(np.float64))
                rel = d / max(1e-12, float(np.nanmax(np.abs(ours[n].to_numpy()))))
                worst[n] = max(worst.get(n, 0.0), rel)
        episodes += 1
    return {"episodes": episodes, "max_relative_difference": worst, "float32_eps": float(np.finfo(np.float32).eps)}


def via_lerobot(folder: Path, python: str) -> dict:
    info, steps = steps_of(folder)
    run = subprocess.run(
        [python, "-c", LEROBOT_SCRIPT, str(folder / "lerobot")],
        capture_output=True,
        text=True,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
        timeout=600,
        check=False,
    )
    if run.returncode != 0:
        return {"opened": False, "error": run.stderr.strip().splitlines()[-1] if run.stderr.strip() else "failed"}
    got = json.loads(run.stdout.strip().splitlines()[-1])
    meta = json.loads((folder / "lerobot" / "meta" / "info.json").read_text())
    order = [e for s in ("train", "val", "test") for e in info["sets"]["pooled"]["runs"][s]]
    key = "episode_id" if "episode_id" in steps.columns else "run_id"
    ours = pl.concat([steps.filter(pl.col(key) == e).sort("step") for e in order])
    state = np.asarray(got["state"])
    ref = ours.select(info["features"]).to_numpy().astype(np.float32).astype(np.float64)
    return {
        "opened": True,
        "episodes": got["episodes"],
        "frames": got["frames"],
        "fps": got["fps"],
        "expected_frames": meta["total_frames"],
        "max_abs_difference": _max_diff(state, ref),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--ingested", type=Path, required=True, metavar="CAMPAIGN")
    ap.add_argument("--lerobot-python", default=os.environ.get("LEROBOT_PYTHON"), metavar="PYTHON")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = {"dataset": args.dataset.name, "ingest": via_ingest(args.dataset, args.ingested)}
    out["lerobot"] = (
        via_lerobot(args.dataset, args.lerobot_python)
        if args.lerobot_python
        else {"opened": None, "error": "no Python with LeRobot given (--lerobot-python or $LEROBOT_PYTHON)"}
    )
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        ing = out["ingest"]
        print(f"{ing['episodes']} episodes read back by ingest; largest relative difference per column:")
        for k, v in ing["max_relative_difference"].items():
            print(f"  {k}: {v:.3g}")
        print(f"LeRobot: {out['lerobot']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
