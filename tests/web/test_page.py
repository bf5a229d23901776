"""The spectator page in a real headless browser against a real server with a real bot."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from pliant.bench.serverproc import ServerProcess
from pliant.client.bot import make_bots, run_bots

pytestmark = [pytest.mark.browser, pytest.mark.slow]

STATIC = Path(__file__).resolve().parents[2] / "server" / "static" / "app.js"


@pytest.fixture(scope="module")
def room_with_bots() -> Iterator[ServerProcess]:
    if not STATIC.is_file():
        pytest.fail("the page is not built: run `make web`")
    with ServerProcess() as srv:
        srv.create_room("watch", "paper")
        bots = make_bots(f"{srv.ws}/ws/watch", "punch", 2)
        done = threading.Event()

        def play() -> None:
            asyncio.run(run_bots(bots, 120.0, stagger_s=0.2))  # stopped at teardown
            done.set()

        t = threading.Thread(target=play, daemon=True)
        t.start()
        yield srv
        for b in bots:
            b.stop()
        t.join(timeout=30)


def test_the_page_draws_the_room_live(
    room_with_bots: ServerProcess, tmp_path: Path, chromium_page
) -> None:
    with chromium_page({"width": 1000, "height": 700}) as (page, errors):
        page.goto(f"{room_with_bots.url}/?room=watch")
        page.wait_for_function(
            "() => window.pliant && window.pliant.state.connected"
            " && window.pliant.state.snapshots > 30 && window.pliant.state.meshes > 0"
            " && window.pliant.state.players.length == 2",
            timeout=90_000,
        )
        state = page.evaluate("() => window.pliant.state")
        first_tick = state["lastTick"]
        page.wait_for_function(
            f"() => window.pliant.state.lastTick > {first_tick + 100}", timeout=10_000
        )
        shot = tmp_path / "page.png"
        page.screenshot(path=str(shot))
    assert not errors, errors
    assert state["meshes"] >= 44  # two avatars of 22 bodies
    assert state["snapshotRate"] > 0  # the rate itself is a benchmark figure
    assert shot.stat().st_size > 10_000


def test_the_page_watches_a_token_room_only_with_its_token(tmp_path: Path, chromium_page) -> None:
    import httpx

    key = "page-test-admin-key"
    with ServerProcess(env={"PLIANT_ADMIN_KEY": key}) as srv:
        srv.create_room("vip", "paper", config={"require_token": True}, admin_key=key)
        r = httpx.post(
            f"{srv.url}/rooms/vip/tokens",
            json={"player_name": "watcher"},
            headers={"X-Admin-Key": key},
            timeout=10.0,
        )
        r.raise_for_status()
        token = r.json()["token"]
        with chromium_page() as (page, _):
            page.goto(f"{srv.url}/?room=vip&name=watcher")  # no token: refused
            page.wait_for_function(
                "() => window.pliant"
                " && (window.pliant.state.lastError || '').includes('bad_token')",
                timeout=60_000,
            )
            assert not page.evaluate("() => window.pliant.state.welcomed")
            page.goto(f"{srv.url}/?room=vip&name=watcher&token={token}")
            page.wait_for_function(
                "() => window.pliant && window.pliant.state.welcomed"
                " && window.pliant.state.snapshots > 5",
                timeout=60_000,
            )


# The page's own playback (window.pliant.buffer, what each frame draws) sampled every
# 4 ms across the snapshots it holds: each avatar's body positions.
SAMPLED = """() => {
  const e = window.pliant.buffer.entries;
  const out = [];
  for (let t = e[2].time; t < e[e.length - 3].time; t += 0.004) {
    const room = window.pliant.buffer.sample(t);
    out.push(Object.fromEntries([...room.avatars].map(([k, p]) => [k, Array.from(p.positions)])));
  }
  const carried = e.map((x) => (x.carried ? [...x.carried] : null)); // null: a page without it
  return { out, carried };
}"""


def test_an_avatar_sent_every_other_snapshot_moves_smoothly_not_held_then_jumping(
    room_with_bots: ServerProcess, chromium_page
) -> None:
    """A spectator gets each avatar every other snapshot (snapshot_rate). The page plays
    each between the two snapshots that carried it: sampled every 4 ms, an avatar that
    moves within 44 ms is in a new pose at every sample. Holding the last pose until the
    next carrying snapshot (the page before) showed the same pose for 33 ms, then a
    jump: about 7 samples of 8 held."""
    with chromium_page({"width": 640, "height": 480}) as (page, errors):
        page.goto(f"{room_with_bots.url}/?room=watch")
        page.wait_for_function(
            "() => window.pliant && window.pliant.state.snapshots > 90"
            " && window.pliant.state.players.length == 2"
            " && window.pliant.buffer.entries.length > 40",
            timeout=90_000,
        )
        got = page.evaluate(SAMPLED)
    assert not errors, errors
    # the stream is what the rate rule sends: every avatar absent from some snapshots
    if all(c is not None for c in got["carried"]):
        carried = [set(c) for c in got["carried"]]
        players = set().union(*carried)
        assert len(players) == 2
        assert all(any(p not in c for c in carried) for p in players)
    samples = got["out"]
    held = moving = 0
    for k in range(5, len(samples) - 6):  # sample k to k + 1, 4 ms
        for pid, pose in samples[k].items():
            span = [samples[k + d].get(pid) for d in (-5, 1, 6)]  # 44 ms around it
            if None in span or span[0] == span[2]:
                continue  # not there, or standing still over more than a carrying interval
            moving += 1
            held += pose == span[1]
    print(f"held {held} of {moving} samples of a moving avatar")
    assert moving >= 200, f"too few samples of moving avatars: {moving}"
    assert held <= 0.05 * moving, f"{held} of {moving} samples held a moving avatar's pose"
