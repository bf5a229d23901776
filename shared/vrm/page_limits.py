"""What the browser page checks of a VRM file before three-vrm parses it, as JSON.

The page (web/src/vrm_check.js) refuses a file with the server reader's own limits and
required bones. It reads them from web/src/vrm_limits.json, which this module writes, so
that the two sides cannot drift apart: tests/shared/vrm/test_page_limits.py fails when the
committed file differs from what this module writes. After changing a limit or a bone:

    .venv/bin/python -m pliant.shared.vrm.page_limits > web/src/vrm_limits.json
"""

from __future__ import annotations

import json
from typing import Any

from pliant.shared.vrm.humanoid import VRM_REQUIRED
from pliant.shared.vrm.limits import MAX_VERTICES, MAX_VRM_BYTES


def page_limits() -> dict[str, Any]:
    """The limits and bones the page checks (a subset of the reader's: the page does not
    decode meshes, so it checks sizes and the humanoid only)."""
    return {
        "max_vrm_bytes": MAX_VRM_BYTES,
        "max_vertices": MAX_VERTICES,
        "required_bones": list(VRM_REQUIRED),
    }


def page_limits_json() -> str:
    """The text of web/src/vrm_limits.json."""
    return json.dumps(page_limits(), indent=2) + "\n"


if __name__ == "__main__":
    print(page_limits_json(), end="")
