"""The workbench's error hierarchy: every expected failure is one of these, with a sentence a user can act on."""

from __future__ import annotations


class WorkbenchError(Exception):
    """Base class of every expected error; the CLI prints it as one line and exits non-zero."""

    exit_code = 2


class ConfigError(WorkbenchError):
    """A configuration file or value is wrong (unknown key, wrong type, impossible value)."""


class LogFileError(WorkbenchError):
    """An MCAP file cannot be read or written as the log contract requires."""


class ContractError(WorkbenchError):
    """Data does not fit the log contract (unknown topic, missing field, wrong shape)."""


class ScenarioError(WorkbenchError):
    """A scenario or simulation request is impossible (bad condition, slope, seed, overlap)."""
