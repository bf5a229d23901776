"""The package's exceptions, all derived from one base class."""

from __future__ import annotations


class PliantError(Exception):
    """Base class of every error Pliant raises on purpose."""


class ConfigError(PliantError, ValueError):
    """A configuration value is out of range; the message names it."""


class SkeletonError(PliantError, ValueError):
    """A skeleton description is inconsistent."""


class MotionError(PliantError, ValueError):
    """Motion input is unusable: a malformed file, an unknown joint, a NaN.

    Attributes:
        source: file name (or another description of the input), if known.
        line: 1-based line number in that file, if known.
    """

    def __init__(self, message: str, source: str | None = None, line: int | None = None):
        where = ""
        if source is not None:
            where = f"{source}:{line}: " if line is not None else f"{source}: "
        super().__init__(where + message)
        self.source = source
        self.line = line


class ProtocolError(PliantError, ValueError):
    """A wire message is malformed or not allowed now; `code` says which rule it broke."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.detail = message
