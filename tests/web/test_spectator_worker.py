"""The spectator page's socket lives in a Web Worker: while the page's main thread is stuck
(a frame that takes seconds, as software GL gives under load) the Pings still go out and
the Pongs are still read on time. A real server, headless Chromium."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from pliant.bench.serverproc import ServerProcess

pytestmark = [pytest.mark.browser, pytest.mark.slow]

STATIC = Path(__file__).resolve().parents[2] / "server" / "static" / "spectator_worker.js"
WAIT_MS = 240_000  # events on a loaded machine: generous, never a fixed sleep
STALL_S = 4.0  # the main thread held this long, inside the page (not a sleep of the test)


@pytest.fixture(scope="module")
def server() -> Iterator[ServerProcess]:
    if not STATIC.is_file():
        pytest.fail("the page is not built: run `make web`")
    with ServerProcess(timeout=600.0) as srv:
        srv.create_room("watch", "empty")
        yield srv


@pytest.mark.timeout(900)
def test_a_stuck_main_thread_does_not_stall_the_pings(server: ServerProcess, chromium_page) -> None:
    with chromium_page() as (page, errors):
        page.goto(f"{server.url}/?room=watch")
        page.wait_for_function(
            "() => window.pliant && window.pliant.state.welcomed"
            " && window.pliant.state.pongs.length >= 2",
            timeout=WAIT_MS,
        )
        # hold the main thread; the worker keeps the socket and stamps what it reads
        stall = page.evaluate(
            """(s) => {
              const t0 = performance.now();
              while (performance.now() - t0 < 1000 * s) {}
              return [t0 / 1000, performance.now() / 1000];
            }""",
            STALL_S,
        )
        page.wait_for_function(
            f"() => window.pliant.state.pongs.some((p) => p.at > {stall[1]})", timeout=WAIT_MS
        )
        state = page.evaluate("() => window.pliant.state")
    assert not errors, errors
    during = [p for p in state["pongs"] if stall[0] < p["at"] < stall[1]]
    # a Ping a second: the worker sent and read them all through the stall, each Pong in
    # far less than the stall (on the main thread each would have waited it out)
    assert len(during) >= 2, (stall, state["pongs"])
    assert all(p["rtt"] < 1000 * STALL_S / 2 for p in during), during
