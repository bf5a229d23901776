"""Typed keys into a KeyboardStiffness: a daemon thread reading the terminal."""

from __future__ import annotations

import sys
import threading
from typing import TextIO

from pliant.client.input.stiffness import KeyboardStiffness


def read_keys(target: KeyboardStiffness, stream: TextIO | None = None) -> threading.Thread:
    """Feed every character typed on `stream` (default stdin) to `target` (1-9 then Enter)."""
    src = stream or sys.stdin

    def loop() -> None:
        for line in src:
            for ch in line:
                target.feed(ch)

    t = threading.Thread(target=loop, name="keys", daemon=True)
    t.start()
    return t
