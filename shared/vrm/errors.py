"""The VRM reader's exception."""

from __future__ import annotations

from pliant.shared.errors import PliantError


class VrmError(PliantError, ValueError):
    """A VRM file cannot be used as an avatar; the message names the file and what is wrong.

    Attributes:
        source: the file's name (or another description of where the bytes came from).
    """

    def __init__(self, source: str, message: str):
        super().__init__(f"{source}: {message}")
        self.source = source
        self.detail = message
