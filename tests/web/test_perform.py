"""The performer page in headless Chromium with an emulated Quest 3 (npm `iwer`, Meta's
WebXR emulation runtime), against a real `pliant server` process and a real bot."""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from pliant.bench.serverproc import ServerProcess
from pliant.client.bot import make_bots, run_bots

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ROOT = Path(__file__).resolve().parents[2]
STATIC = ROOT / "server" / "static" / "perform.js"
IWER = ROOT / "web" / "node_modules" / "iwer" / "build" / "iwer.min.js"
WAIT_MS = 240_000  # events on a loaded 2-core machine: generous, never a fixed sleep
EYE = 1.54  # the default avatar's standing eye height [m]: the calibration scale is 1
BOT_Y = 0.9  # the bot stands beside the performer, 0.9 m to its left

#: An emulated Quest 3 standing at the origin of local-floor, looking down -Z, the
#: controllers held in front of the chest.
EMULATOR = """
const device = new IWER.XRDevice(IWER.metaQuest3, { stereoEnabled: false });
device.installRuntime({ forceInstall: true });
device.position.set(0, EYE, 0);
device.controllers.right.position.set(0.2, 1.15, -0.15);
device.controllers.left.position.set(-0.2, 0.95, -0.05);
window.__quest = device;
""".replace("EYE", str(EYE))


@pytest.fixture(scope="module")
def stage() -> Iterator[ServerProcess]:
    if not STATIC.is_file() or not IWER.is_file():
        pytest.fail("the page is not built: run `make web`")
    with ServerProcess(timeout=600.0) as srv:  # a loaded machine starts it slowly
        srv.create_room("stage", "empty", spawns=[(0.0, 0.0, 0.0), (0.0, BOT_Y, 0.0)])
        yield srv


def launch(pw: Any) -> Any:
    return pw.chromium.launch(
        executable_path=CHROMIUM,
        args=["--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"],
    )


def body(page: Any, name: str) -> list[float]:
    """One of my avatar's bodies as the room's newest snapshot has it [m]."""
    pos = page.evaluate(
        "(n) => { const s = window.pliant.state; const i = s.bodyNames.indexOf(n);"
        " return s.myBodies.slice(3 * i, 3 * i + 3); }",
        name,
    )
    return [float(x) for x in pos]


def settled(page: Any, name: str, near: list[float] | None, far_m: float) -> list[float]:
    """Wait until the body has moved `far_m` from `near` and then holds still (within 5 mm
    over 100 snapshots); -> where it holds. A timeout fails with the body's last positions
    and the page's state."""
    from playwright.sync_api import TimeoutError as PageTimeout

    try:
        page.wait_for_function(
            """([n, near, far]) => {
              const s = window.pliant.state; const i = s.bodyNames.indexOf(n);
              if (!s.myBodies) return false;
              const p = s.myBodies.slice(3 * i, 3 * i + 3);
              const w = (window.__watch ??= {n: 0, p, count: 0, trace: []});
              const d = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
              if (near && d(p, near) < far) return false;
              if (s.snapshots === w.n) return false;
              w.n = s.snapshots;
              w.trace.push(p);
              if (w.trace.length > 20) w.trace.shift();
              if (d(p, w.p) > 0.005) { w.p = p; w.count = 0; } else w.count++;
              if (w.count >= 100) { delete window.__watch; return true; }
              return false;
            }""",
            arg=[name, near, far_m],
            timeout=WAIT_MS,
            polling=50,
        )
    except PageTimeout:
        seen = page.evaluate(
            "() => { const s = window.pliant.state; return {trace: window.__watch?.trace,"
            " mode: s.mode, rtf: s.rtf, connection: s.connection, snapshots: s.snapshots,"
            " batches: s.batches, resumes: s.resumes, message: s.message}; }"
        )
        pytest.fail(f"{name} did not settle (from {near}, {far_m} m): {seen}")
    return body(page, name)


@pytest.mark.timeout(1800)  # a chain of events, each awaited, on a machine that may be loaded
def test_a_headset_performs_in_a_real_room(stage: ServerProcess, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = launch(pw)
        page = browser.new_page(viewport={"width": 480, "height": 360})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.add_init_script(path=str(IWER))
        page.add_init_script(EMULATOR)
        page.goto(f"{stage.url}/perform?room=stage&name=quest")
        page.click("#join-button", timeout=WAIT_MS)
        page.wait_for_function(
            "() => window.pliant.state.welcomed && window.pliant.state.mode !== null",
            timeout=WAIT_MS,
        )
        page.wait_for_function("() => !document.getElementById('enter-vr').disabled")
        page.click("#enter-vr", timeout=WAIT_MS)
        page.wait_for_function(
            "() => window.pliant.state.xr && window.pliant.state.calibrated"
            " && window.pliant.state.batches > 20 && window.pliant.state.myBodies",
            timeout=WAIT_MS,
        )
        state = page.evaluate("() => window.pliant.state")
        # full mode where the page measured real time, thin (and said why) where not
        if state["mode"] == "thin":
            assert "real time" in state["modeReason"] or "WebAssembly" in state["modeReason"]
            assert "thin mode" in state["message"]
        else:
            assert state["measuredRtf"] >= 1.5

        bots = make_bots(f"{stage.ws}/ws/stage", "scripted:stance", 1)
        done = threading.Event()

        def play() -> None:
            asyncio.run(run_bots(bots, 900.0))  # stopped at the end
            done.set()

        t = threading.Thread(target=play, daemon=True)
        t.start()
        try:
            page.wait_for_function(
                "() => window.pliant.state.roomPlayers.length === 2", timeout=WAIT_MS
            )  # the bot stands in its spawn beside the performer
            start = settled(page, "rightHand", None, 0.0)
            page.evaluate("() => { window.__quest.controllers.right.position.z -= 0.30; }")
            end = settled(page, "rightHand", start, 0.2)
            moved = math.dist(start, end)
            assert abs(moved - 0.30) <= 0.03, (start, end)
            assert end[0] - start[0] > 0.25  # forward: the avatar's +X

            # the trigger: k_stiff 1 at rest, 9 fully pressed, in the Upstream batches
            assert page.evaluate("() => window.pliant.state.kStiff") == 1
            page.evaluate("() => window.__quest.controllers.right.updateButtonValue('trigger', 1)")
            page.wait_for_function("() => window.pliant.state.kStiff === 9", timeout=WAIT_MS)
            page.evaluate("() => window.__quest.controllers.right.updateButtonValue('trigger', 0)")
            page.wait_for_function("() => window.pliant.state.kStiff === 1", timeout=WAIT_MS)

            # touching the bot: the left hand reaches out to it and is pulsed
            page.evaluate(
                f"() => {{ const l = window.__quest.controllers.left;"
                f" l.position.set(-{BOT_Y - 0.2}, 1.1, -0.1); }}"
            )
            page.wait_for_function(
                "() => window.pliant.state.haptics.some((h) => h.hand === 'left' && h.requested)",
                timeout=WAIT_MS,
            )
            # the view for the README: the head turned toward the bot and down to the hand
            # (the view is the simulated head's: wait for 150 snapshots after the turn)
            page.evaluate(
                "() => { const y = 0.35, p = -0.22;"  # half-angles [rad]: 40 deg left, 25 down
                " window.__quest.quaternion.set("
                "Math.cos(y) * Math.sin(p), Math.sin(y) * Math.cos(p),"
                " -Math.sin(y) * Math.sin(p), Math.cos(y) * Math.cos(p)); }"
            )
            seen = page.evaluate("() => window.pliant.state.snapshots")
            page.wait_for_function(
                f"() => window.pliant.state.snapshots > {seen + 150}", timeout=WAIT_MS
            )
            page.screenshot(path=str(tmp_path / "perform.png"))
            if shot := os.environ.get("PLIANT_PERFORM_SCREENSHOT"):  # the README's picture
                shutil.copy(tmp_path / "perform.png", shot)

            # a dropped socket resumes the same avatar
            pid = page.evaluate("() => window.pliant.state.playerId")
            page.evaluate("() => window.pliant.drop()")
            page.wait_for_function(
                "() => window.pliant.state.resumes >= 1 && window.pliant.state.welcomed",
                timeout=WAIT_MS,
            )
            assert page.evaluate("() => window.pliant.state.playerId") == pid
            batches = page.evaluate("() => window.pliant.state.batches")
            page.wait_for_function(
                f"() => window.pliant.state.batches > {batches + 20}", timeout=WAIT_MS
            )
        finally:
            for b in bots:
                b.stop()
            t.join(timeout=60)
            browser.close()
    assert not errors, errors


@pytest.mark.timeout(900)
def test_without_webassembly_the_page_joins_thin_and_says_so(stage: ServerProcess) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = launch(pw)
        page = browser.new_page()
        page.add_init_script("delete window.WebAssembly;")
        # a room of its own: the headset test's avatar may still hold its place in
        # "stage", waiting `resume_s` for a resume that never comes
        stage.create_room("nowasm", "empty")
        page.goto(f"{stage.url}/perform?room=nowasm&name=nowasm")
        page.click("#join-button", timeout=WAIT_MS)
        page.wait_for_function(
            "() => window.pliant.state.welcomed && window.pliant.state.batches > 5",
            timeout=WAIT_MS,
        )
        state = page.evaluate("() => window.pliant.state")
        browser.close()
    assert state["mode"] == "thin"
    assert "WebAssembly is not available" in state["message"]


@pytest.mark.timeout(900)
def test_a_refusal_is_said_in_words(stage: ServerProcess) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = launch(pw)
        page = browser.new_page()
        page.goto(f"{stage.url}/perform?room=nowhere&name=ada")
        page.click("#join-button", timeout=WAIT_MS)
        page.wait_for_function("() => window.pliant.state.messageCode !== null", timeout=WAIT_MS)
        state = page.evaluate("() => window.pliant.state")
        browser.close()
    assert state["messageCode"] == "unknown_room"
    assert "no room of that name" in state["message"]
    assert state["connection"] != "welcome"
