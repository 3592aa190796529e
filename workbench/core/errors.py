"""The workbench's error hierarchy: every expected failure is one of these, with a sentence a user can act on."""

from __future__ import annotations


class WorkbenchError(Exception):
    """Base class of every expected error; the CLI prints it as one line and exits non-zero.

    An error about one parameter names it with ``param`` (its Python name, ``train_fraction``),
    and the message is what follows the name: ``str()`` reads ``train_fraction 0.95: ...`` to a
    script, and the CLI shows the flag instead (``--train-fraction 0.95: ...``)."""

    exit_code = 2

    def __init__(self, message: str = "", *, param: str | None = None) -> None:
        self.param = param
        self.rest = message
        super().__init__(f"{param}{message}" if param else message)

    def shown_as(self, flag: str) -> str:
        """The message with the parameter shown as ``flag`` (the CLI's name for it)."""
        return f"{flag}{self.rest}" if self.param else str(self)


class ConfigError(WorkbenchError):
    """A configuration file or value is wrong (unknown key, wrong type, impossible value)."""


class LogFileError(WorkbenchError):
    """An MCAP file cannot be read or written as the log contract requires."""


class ContractError(WorkbenchError):
    """Data does not fit the log contract (unknown topic, missing field, wrong shape)."""


class ScenarioError(WorkbenchError):
    """A scenario or simulation request is impossible (bad condition, slope, seed, overlap)."""
