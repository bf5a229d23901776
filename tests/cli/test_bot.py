"""`pliant bot` stops on SIGTERM (docker stop, Kubernetes) by leaving its rooms with Bye.

The room keeps a disconnected player's avatar for `resume_s` (here far longer than the
test): only a Bye takes the players out at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from pliant.server.app import BackgroundServer
from pliant.server.config import RoomConfig, ServerConfig


def until(predicate, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def run_bots_then_sigterm(tmp_path: Path, starve: tuple[float, float] | None = None) -> None:
    """Two thin bots in a room that keeps dropped players for long; once both play, SIGTERM.
    starve: (run, period) [s]: from 1 s before the signal on, the bot process is stopped
    (SIGSTOP) but for `run` of every `period`, as a process starved of CPU is."""
    cfg = ServerConfig(room=RoomConfig(resume_s=600.0))
    with BackgroundServer(cfg) as bg, httpx.Client(base_url=bg.url, timeout=10.0) as http:

        def players() -> list[dict[str, object]]:
            got: list[dict[str, object]] = http.get("/rooms/demo").json()["players"]
            return got

        log = tmp_path / "bot.log"
        with log.open("w") as out:
            bot = subprocess.Popen(
                [sys.executable, "-m", "pliant.cli.main", "bot", "--server",
                 bg.url.replace("http", "ws"), "--room", "demo", "--count", "2", "--mode", "thin"],
                stdout=out, stderr=subprocess.STDOUT,
            )  # fmt: skip
        done = threading.Event()

        def duty(run: float, period: float) -> None:
            while not done.is_set():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(bot.pid, signal.SIGSTOP)
                done.wait(period - run)
                with contextlib.suppress(ProcessLookupError):
                    os.kill(bot.pid, signal.SIGCONT)
                done.wait(run)

        starver = None if starve is None else threading.Thread(target=duty, args=starve)
        try:
            seen: set[int] = set()  # players seen playing their records: their loops run

            def both_playing() -> bool:
                seen.update(p["id"] for p in players() if p["playout"] == "playing")
                return len(seen) == 2 or bot.poll() is not None

            until(
                both_playing,
                240.0,
                "two bots sending their motion",
            )
            assert bot.poll() is None, log.read_text()
            if starver is not None:
                starver.start()
                done.wait(1.0)  # a backlog of snapshots builds up meanwhile
            bot.send_signal(signal.SIGTERM)
            bot.wait(timeout=30.0)
        finally:
            done.set()
            if starver is not None and starver.is_alive():
                starver.join()
            with contextlib.suppress(ProcessLookupError):
                os.kill(bot.pid, signal.SIGCONT)
            if bot.poll() is None:
                bot.kill()
                bot.wait()
        assert bot.returncode == 0, log.read_text()
        try:
            until(lambda: players() == [], 60.0, "the bots gone from the room")
        except AssertionError as e:
            raise AssertionError(f"{e}: {players()}; the bots said: {log.read_text()}") from None


def test_sigterm_leaves_with_bye(tmp_path: Path) -> None:
    run_bots_then_sigterm(tmp_path)


@pytest.mark.xfail(
    strict=False,
    reason="issue 15, partly fixed: with the link yielding every frame it passed 3 of 3 (main: "
    "0 of 3), but that broke tests/integration/test_bots.py [hit]; yielding every 8 frames "
    "it failed 2 of about 7 runs (both avatars stayed); yielding after 4 ms of reading it "
    "passed 5 of 5 at load 2-9 but 1 of 4 at load 15-26, beside a fuzz run",
)
def test_a_starved_bot_still_leaves_with_bye(tmp_path: Path) -> None:
    """Run 10 ms of every 200 (as at load 30+ on 2 cores): before the bots' links yielded
    between frames and stopped queueing records on SIGTERM, their Byes came after the
    2 s fallback had ended the process, and both avatars stayed."""
    run_bots_then_sigterm(tmp_path, starve=(0.01, 0.2))
