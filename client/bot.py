"""Simulated players: N headless clients, each with its own tracking simulation."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

from pliant.client.motion.pose import MotionSource
from pliant.client.player import Player, PlayerOptions, PlayerStats
from pliant.client.sources import make_source
from pliant.shared.avatar import AvatarDescription, build_avatar
from pliant.shared.config import Method
from pliant.shared.protocol.messages import Mode

#: [s] a bot further behind its step clock than this leaves steps out to keep to it (a
#: live bot's tracking step costs about 1 ms, so two in one process beside a server fall
#: behind on 2 busy cores; catching up sent bursts of late batches whose transit the
#: server's jitter buffer then had to cover: docs/protocol.md, "Jitter buffer"). Tighter
#: than the browser performer's 0.25 s: the transit varies by up to this much, and the
#: buffer's lag covers that variation; a gap of up to 25 steps is only held (hold_steps)
MAX_BEHIND_S = 0.05

SCENES = ("paper-loop", "sweep", "9kg", "1.5kg", "hit", "slap", "stroke", "hug", "bump", "wall")


def bot_motions(
    motion: str, count: int, descriptions: Sequence[AvatarDescription] = ()
) -> list[MotionSource]:
    """One motion per bot (bot i has avatar descriptions[i % len], else the default).

    A scene alternates the actor and other roles; a clip or input spec is shared.
    """
    from pliant.client.scenarios import role_motion

    avatars = [build_avatar(d) for d in descriptions] or [build_avatar()]
    if motion in SCENES:
        return [
            role_motion(motion, "actor" if i % 2 == 0 else "other", avatars[i % len(avatars)])
            for i in range(count)
        ]
    spec = motion if ":" in motion else f"clip:{motion}"
    return [make_source(spec, avatars[i % len(avatars)]) for i in range(count)]


def make_bots(
    url: str,
    motion: str,
    count: int,
    *,
    method: Method = Method.PLIANT,
    mode: Mode = "full",
    keep_log: bool = False,
    name: str = "bot",
    descriptions: Sequence[AvatarDescription] = (),
    max_behind_s: float | None = MAX_BEHIND_S,
) -> list[Player]:
    motions = bot_motions(motion, count, descriptions)
    return [
        Player(
            url,
            m,
            PlayerOptions(
                name=f"{name}{i}",
                method=method,
                mode=mode,
                keep_log=keep_log,
                max_behind_s=max_behind_s,
            ),
            description=descriptions[i % len(descriptions)] if descriptions else None,
        )
        for i, m in enumerate(motions)
    ]


async def run_bots(
    bots: Sequence[Player], seconds: float, stagger_s: float = 0.0
) -> list[PlayerStats]:
    """Run every bot for `seconds` of motion. Their tracking models are built first (a
    compile each: built after a join, one held the loop while the next bot's socket waited
    for its Hello), then they join one after another, each once the one before has been
    welcomed (or has failed) and `stagger_s` [s] later, so that roles get their spawns in
    order however slow the joins are."""
    for bot in bots:  # every tracking model built before the first socket opens
        bot.prepare()
    tasks: list[asyncio.Task[PlayerStats]] = []
    for bot in bots:
        if tasks:
            welcomed = asyncio.create_task(bots[len(tasks) - 1].joined.wait())
            await asyncio.wait([welcomed, tasks[-1]], return_when=asyncio.FIRST_COMPLETED)
            welcomed.cancel()
            await asyncio.sleep(stagger_s)
        tasks.append(asyncio.create_task(bot.run(seconds)))
    return list(await asyncio.gather(*tasks))
