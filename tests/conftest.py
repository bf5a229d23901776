"""Shared test set-up: offscreen GL for MuJoCo, the reference material beside the checkout."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType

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


@pytest.fixture(scope="session")
def vrm_files() -> ModuleType:
    """tests/shared/vrm/files.py, the bad VRM files the reader's tests are refused with,
    for the tests of the other paths (PUT /vrm, the CLI, the page): loaded once."""
    path = Path(__file__).resolve().parent / "shared" / "vrm" / "files.py"
    spec = importlib.util.spec_from_file_location("vrm_bad_files", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
