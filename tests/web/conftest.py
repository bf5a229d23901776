"""Fixtures of the page's tests: `js`, which runs web/tools/oracle.mjs (the page's own
modules in Node) with one JSON request and returns its JSON answer."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

WEB = Path(__file__).resolve().parents[2] / "web"
ORACLE = WEB / "tools" / "oracle.mjs"


def ask(request: dict[str, Any], timeout_s: float = 300.0) -> Any:
    """The oracle's JSON answer; a failing script fails the test with its stderr."""
    node = shutil.which("node")
    if node is None or not (WEB / "node_modules" / "@mujoco" / "mujoco").is_dir():
        pytest.fail("node and web/node_modules are needed: run `make web`")
    done = subprocess.run(
        [node, str(ORACLE)],
        input=json.dumps(request).encode(),
        capture_output=True,
        cwd=WEB,
        timeout=timeout_s,
        check=False,
    )
    if done.returncode != 0:
        pytest.fail(f"oracle.mjs failed: {done.stderr.decode(errors='replace')[-2000:]}")
    return json.loads(done.stdout)


@pytest.fixture(scope="session")
def js() -> Callable[[dict[str, Any]], Any]:
    return ask
