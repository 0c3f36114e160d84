"""Typed errors. The library raises these and never calls ``sys.exit``."""

from __future__ import annotations

__all__ = ["OrthoapError", "OptionsError", "BlockError", "DatumError", "RankDeficientError", "AdapterError"]


class OrthoapError(Exception):
    """Base of every error orthoap raises on purpose."""


class OptionsError(OrthoapError, ValueError):
    """An option or argument is out of range or unknown."""


class BlockError(OrthoapError, ValueError):
    """The block is inconsistent (shapes, indices, non-finite values)."""


class DatumError(OrthoapError):
    """The datum is not defined: too little control or priors. The message says what is missing."""


class RankDeficientError(OrthoapError):
    """The normal equations are singular: the named unknowns cannot be determined."""

    def __init__(self, message: str, parameters: list[str] | None = None):
        super().__init__(message)
        self.parameters = list(parameters or [])


class AdapterError(OrthoapError, ValueError):
    """An input file cannot be read. The message names the file, the line and the fix."""

    def __init__(self, message: str, path: str | None = None, line: int | None = None):
        where = ""
        if path is not None:
            where = f"{path}" + (f", line {line}" if line is not None else "") + ": "
        super().__init__(where + message)
        self.path = path
        self.line = line
