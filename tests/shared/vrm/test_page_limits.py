"""The page's VRM checks read web/src/vrm_limits.json: it must say what the reader does."""

from __future__ import annotations

import json
from pathlib import Path

from pliant.shared.vrm.humanoid import VRM_REQUIRED
from pliant.shared.vrm.limits import MAX_VERTICES, MAX_VRM_BYTES
from pliant.shared.vrm.page_limits import page_limits_json

COMMITTED = Path(__file__).resolve().parents[3] / "web" / "src" / "vrm_limits.json"


def test_the_committed_page_limits_are_what_the_reader_uses() -> None:
    assert COMMITTED.read_text() == page_limits_json(), (
        "web/src/vrm_limits.json is stale: run "
        "`.venv/bin/python -m pliant.shared.vrm.page_limits > web/src/vrm_limits.json`"
    )


def test_the_page_limits_name_the_reader_limits() -> None:
    limits = json.loads(page_limits_json())
    assert limits["max_vrm_bytes"] == MAX_VRM_BYTES
    assert limits["max_vertices"] == MAX_VERTICES
    assert tuple(limits["required_bones"]) == VRM_REQUIRED
