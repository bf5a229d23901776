"""The two shared VRM files, and bad files built from them."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

AVATARS = Path(__file__).resolve().parents[3] / ".." / "shared" / "avatars"
GODETTE = AVATARS / "godette" / "Godette_vrm_v4.vrm"
ROBOT = AVATARS / "debug_robot" / "debug_robot.vrm"


@pytest.fixture(scope="session")
def godette_path() -> str:
    return os.fspath(GODETTE)


@pytest.fixture(scope="session")
def robot_path() -> str:
    return os.fspath(ROBOT)
