"""The two shared VRM files, and bad files built from them."""

from __future__ import annotations

import os

import pytest

from pliant.bench.avatars import GODETTE, ROBOT


@pytest.fixture(scope="session")
def godette_path() -> str:
    return os.fspath(GODETTE)


@pytest.fixture(scope="session")
def robot_path() -> str:
    return os.fspath(ROBOT)
