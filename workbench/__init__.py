"""Tracked-Vehicle Stability Workbench: log, simulate, analyse and learn stable obstacle avoidance."""

__version__ = "0.1.0"
