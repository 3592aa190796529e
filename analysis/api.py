"""The scripting API: campaigns and runs as small objects over the analysis pipelines.

    from analysis.api import open_campaign, open_run
    camp = open_campaign("demo_out/physics")
    for run in camp.runs():                      # every MCAP in camp/runs
        print(run.run_id, run.dse()["dse"].max())
    imu = open_run("run.mcap").frame("/imu")     # any topic as a polars frame (cached)
    aligned = align(imu, run.frame("/sonar/c"), "hold")

Every method calls the same functions the ``workbench analyze`` commands use.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import polars as pl

from analysis.compare import KinematicsFit, compare, kinematics_fit
from analysis.dataset import export
from analysis.derived import attitude, with_derivatives
from analysis.frames import AnalysisError, align, topic_frame
from analysis.peaks import Column, peaks
from analysis.stability import events, stability_series
from workbench.core import catalog
from workbench.core.config import Config
from workbench.core.logfile import LogReader

__all__ = ["Campaign", "Run", "align", "compare", "export", "open_campaign", "open_run"]


@dataclass
class Run:
    path: Path
    config: Config = field(default_factory=Config)

    @property
    def run_id(self) -> str:
        return str(self.metadata().get("run", {}).get("run_id", self.path.stem))

    def metadata(self) -> dict[str, dict[str, str]]:
        with LogReader(self.path) as r:
            return r.metadata()

    def topics(self) -> list[str]:
        with LogReader(self.path) as r:
            return sorted(r.topics())

    def frame(self, topic: str) -> pl.DataFrame:
        """A topic as a polars frame (``log_time`` in int64 ns, flat field names)."""
        return topic_frame(self.path, topic)

    def imu(self) -> pl.DataFrame:
        """/imu with attitude (roll, pitch, yaw) and derivatives (alpha_*, jerk_*)."""
        return with_derivatives(attitude(self.frame("/imu")), self.config.analysis)

    def dse(self) -> pl.DataFrame:
        return stability_series(self.path, self.config)[0]

    def events(self) -> pl.DataFrame:
        return events(self.dse())

    def peaks(self) -> Column:
        return peaks(self.path, self.config)

    def kinematics(self, wheel_radius: float | None = None) -> KinematicsFit:
        return kinematics_fit(self.path, self.config, wheel_radius)


@dataclass
class Campaign:
    root: Path
    config: Config = field(default_factory=Config)

    def runs(self) -> list[Run]:
        return [Run(p, self.config) for p in sorted((self.root / "runs").glob("*.mcap"))]

    def catalog(self) -> pl.DataFrame:
        try:
            return catalog.read(self.root)
        except catalog.CatalogError as err:
            raise AnalysisError(str(err)) from err

    def export(self, name: str, window: int = 10, rate_hz: float = 20.0) -> Path:
        return export(self.root, name, window, rate_hz)


def open_campaign(path: str | Path, config: Config | None = None) -> Campaign:
    root = Path(path)
    if not (root / "runs").is_dir():
        raise AnalysisError(f"{root}: not a campaign (no runs/ folder)")
    return Campaign(root, config or Config())


def open_run(path: str | Path, config: Config | None = None) -> Run:
    p = Path(path)
    if not p.is_file():
        raise AnalysisError(f"{p}: no such run file")
    return Run(p, config or Config())
