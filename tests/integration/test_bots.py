"""Simulated players against a real server over real websockets (the server in a child process).

What a person watching would see: no avatar passes through another, the
touched one gives way, both come back, a bystander is left alone, and the
room survives players that vanish.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from pliant.bench.room import analyse
from pliant.bench.serverproc import ServerProcess
from pliant.client.bot import make_bots, run_bots
from pliant.client.player import Player, PlayerOptions
from pliant.client.reconstruct import qpos_from_bodies
from pliant.client.scenarios import role_motion, scenario
from pliant.shared.avatar import build_avatar
from pliant.shared.room.model import Placement

# real time on a loaded machine runs slower than the wall clock: the timeout guards
# against a hang, it does not guess the run's length
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

BYSTANDER = Placement(4.0, 4.0, 0.0)


@pytest.fixture(scope="module")
def server() -> Iterator[ServerProcess]:
    with ServerProcess({"room": {"resume_s": 20.0}}) as srv:
        yield srv


def _bodies(bot: Player, pid: int) -> list[tuple[float, np.ndarray, np.ndarray]]:
    out = []
    for arrival, snap in bot.stats.snapshot_log:
        for b in snap.bodies:
            if int(b.player_id) == pid:
                out.append((arrival, b.positions, b.quaternions))
    return out


# Known flaky since the jitter buffer's lag cap (issue 15): the three live tracking
# simulations of this one process fall behind their step clocks on 2 busy cores; the bots
# then leave steps out (a weaker hit: 5.8 to 9.7 mm where 25 is usual) and the server drops
# the bystander's records later than the cap (it sags 7 to 11 mm on PD alone). Failed 2 of
# about 8 runs here, once in CI. Not strict: it runs, and passes when the bots keep up.
@pytest.mark.xfail(strict=False, reason="bots of one process fall behind; see comment")
@pytest.mark.parametrize("scene", ["hit", "hug"])
def test_two_bots_play_the_scene_and_a_third_is_unaffected(
    server: ServerProcess, scene: str
) -> None:
    avatar = build_avatar()
    sc = scenario(scene, avatar)
    spawns = (*sc.spawns, BYSTANDER)
    server.create_room(scene, "empty", [(p.x, p.y, p.yaw) for p in spawns])
    url = f"{server.ws}/ws/{scene}"
    bots = make_bots(url, scene, 2, keep_log=True)
    bots.append(
        Player(
            url,
            role_motion("stance", "other", avatar),
            PlayerOptions(name="bystander", keep_log=True),
        )
    )
    seconds = sc.actor.duration + 2.0  # the scene, then a hold to come back
    asyncio.run(run_bots(bots, seconds))
    report, _ = analyse(bots, spawns, seconds)
    actor, other, third = (b.player_id for b in bots)
    assert actor is not None and other is not None and third is not None

    # no interpenetration beyond a few millimetres
    assert report["max_penetration_mm"] < 10.0
    # the touched avatar gives way: its upper body moves although its input stands still
    # (as its own player sees it: every snapshot, full steps; the others' streams carry
    # it every other snapshot)
    seen = _bodies(bots[1], other)
    torso = np.array([p[avatar.bodies.index("upperChest")] for _, p, _ in seen])
    head = np.array([p[avatar.bodies.index("head")] for _, p, _ in seen])
    give = max(
        np.linalg.norm(torso - torso[0], axis=1).max(), np.linalg.norm(head - head[0], axis=1).max()
    )
    assert give > 0.01, f"the touched avatar moved only {give * 1e3:.1f} mm"
    # both return to their targets after the contact
    for bot, pid, place in ((bots[0], actor, spawns[0]), (bots[1], other, spawns[1])):
        _, pos, quat = _bodies(bot, pid)[-1]
        last = bot.stats.tracking_q[max(bot.stats.tracking_q)]
        q = qpos_from_bodies(avatar, pos, quat, place, near=last)
        err = np.degrees(np.abs(q[3:] - last[3:]))
        worst = avatar.joint_names[3 + int(np.argmax(err))]
        assert err.max() < 3.0, f"player {pid}: {worst} is {err.max():.1f} deg off its target"
    # the bystander is unaffected: from the snapshot that first shows it standing on its
    # own target (its first record placed it, however late that came), it stays put
    stance = bots[2].stats.tracking_q[0]
    mine = _bodies(bots[2], third)  # as it sees itself: every snapshot, full steps
    on_target = [
        i
        for i, (_, pos, quat) in enumerate(mine)
        if np.abs(qpos_from_bodies(avatar, pos, quat, BYSTANDER)[3:] - stance[3:]).max() < 0.02
    ]
    assert on_target, "the bystander never stood on its target"
    settled = [p for _, p, _ in mine[on_target[0] :]]
    drift = max(np.linalg.norm(p - settled[0], axis=1).max() for p in settled)
    assert drift < 0.005, f"the bystander moved {drift * 1e3:.2f} mm"
    assert all(not b.stats.errors for b in bots)


def test_an_abrupt_disconnect_mid_contact_leaves_the_room_running(server: ServerProcess) -> None:
    avatar = build_avatar()
    sc = scenario("hug", avatar)
    server.create_room("drop", "empty", [(p.x, p.y, p.yaw) for p in sc.spawns])
    url = f"{server.ws}/ws/drop"
    actor, other = make_bots(url, "hug", 2, keep_log=True)

    touching = asyncio.Event()
    actor.on_contact = lambda events: touching.set()  # its arms are around the other

    async def room() -> dict[str, Any]:
        return await asyncio.to_thread(server.room, "drop")

    async def main() -> None:
        t_other = asyncio.create_task(other.run(6.0))
        await other.joined.wait()  # join in order: roles get their spawns
        t_actor = asyncio.create_task(actor.run(6.0))
        await touching.wait()
        actor.stop()
        assert actor.link is not None and actor.link.ws is not None
        actor.link.ws.transport.abort()  # no Bye, no close handshake
        t_actor.cancel()
        info = await room()
        while not any(p["id"] == actor.player_id and not p["connected"] for p in info["players"]):
            info = await room()  # until the server has seen the drop
        first = info["tick"]
        while (await room())["tick"] <= first:  # the room keeps running
            await asyncio.sleep(0.01)
        await t_other

    asyncio.run(main())
    info = server.room("drop")
    held = [p for p in info["players"] if p["id"] == actor.player_id]
    assert held and not held[0]["connected"]  # frozen, waiting for its owner (resume_s)
    late = [snap for _, snap in other.stats.snapshot_log[-2:]]  # the others: every other one
    assert any(int(b.player_id) == actor.player_id for snap in late for b in snap.bodies)
    assert not other.stats.errors


def test_a_bot_that_reconnects_gets_its_avatar_back(server: ServerProcess) -> None:
    avatar = build_avatar()
    server.create_room("again", "empty")
    url = f"{server.ws}/ws/again"
    bot = Player(
        url, role_motion("stance", "other", avatar), PlayerOptions(name="comeback", keep_log=True)
    )

    async def main() -> None:
        task = asyncio.create_task(bot.run(4.0))
        while bot.player_id is None or bot.stats.snapshots < 10:
            await asyncio.sleep(0.05)
        assert bot.link is not None
        bot.link.ws.transport.abort()
        await task

    asyncio.run(main())
    assert bot.stats.reconnects >= 1
    ids = {int(b.player_id) for _, s in bot.stats.snapshot_log for b in s.bodies}
    assert ids == {bot.player_id}  # the same avatar all along, no second one
