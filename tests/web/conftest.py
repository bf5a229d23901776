"""Fixtures of the page's tests: `js`, which runs web/tools/oracle.mjs (the page's own
modules in Node) with one JSON request and returns its JSON answer; `chromium_page`, a
page in Debian's headless Chromium that collects the page's uncaught errors."""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from playwright.sync_api import Page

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


CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
#: WebGL through SwiftShader: the test machines have no GPU.
CHROMIUM_ARGS = ["--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]


@contextlib.contextmanager
def open_page(viewport: dict[str, int] | None = None) -> Iterator[tuple[Page, list[str]]]:
    """A new page in Debian's headless Chromium, and the list its uncaught errors go
    into; the browser is closed when the block ends."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=viewport) if viewport else browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            yield page, errors
        finally:
            browser.close()


#: What the `chromium_page` fixture gives: `open_page`.
OpenPage = Callable[..., contextlib.AbstractContextManager[tuple["Page", list[str]]]]


@pytest.fixture(scope="session")
def chromium_page() -> OpenPage:
    return open_page
