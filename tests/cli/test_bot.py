"""`pliant bot` stops on SIGTERM (docker stop, Kubernetes) by leaving its rooms with Bye.

The room keeps a disconnected player's avatar for `resume_s` (here far longer than the
test): only a Bye takes the players out at once.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from pliant.server.app import BackgroundServer
from pliant.server.config import RoomConfig, ServerConfig


def until(predicate, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def test_sigterm_leaves_with_bye(tmp_path: Path) -> None:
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
            bot.send_signal(signal.SIGTERM)
            bot.wait(timeout=30.0)
        finally:
            if bot.poll() is None:
                bot.kill()
                bot.wait()
        assert bot.returncode == 0, log.read_text()
        try:
            until(lambda: players() == [], 60.0, "the bots gone from the room")
        except AssertionError as e:
            raise AssertionError(f"{e}: {players()}; the bots said: {log.read_text()}") from None
