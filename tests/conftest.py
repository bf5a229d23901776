"""Shared test set-up: offscreen GL for MuJoCo, the reference material beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

import pytest

#: ../shared beside the checkout: the paper, mocap and avatars given to the project.
REFERENCE = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def reference() -> Path:
    if not (REFERENCE / "mocap").is_dir():
        pytest.fail(f"reference material not found at {REFERENCE}")
    return REFERENCE


@pytest.fixture(scope="session")
def avatar():  # type: ignore[no-untyped-def]
    from pliant.shared.avatar import build_avatar

    return build_avatar()
