"""The players' records: checked on arrival (asyncio side), applied by the tick.

A session pushes each Upstream batch into its player's jitter buffer
(`push`), which checks only what the protocol layer could not: that its
arrays fit the player's avatar. Every tick, `apply_records` pops each
player's record for that tick and hands it to the main simulation: as is
for a full client (its values were checked on the wire), through the
room's tracking simulation for a thin one. Neither checks a value again.
"""

from __future__ import annotations

from collections.abc import Iterable

from pliant.server.player import Player
from pliant.server.simulation import Command, MainSimulation
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import Upstream


def push(player: Player, msg: Upstream, arrival: float) -> None:
    """Queue a batch of `player`'s own connection, received at `arrival` [s, room clock].

    Raises ConfigError, queueing nothing, when its arrays do not fit the player's avatar
    (the tick applies records without checking them again)."""
    want = player.avatar.nv
    nq = msg.targets.shape[1]
    nv = None if msg.torques is None else msg.torques.shape[1]
    if nq != want or (nv is not None and nv != want):
        got = f"{nq} targets" + ("" if nv is None else f" and {nv} torques")
        raise ConfigError(f"your avatar has {want} DoFs; got {got}")
    with player.lock:
        player.jitter.push_upstream(msg, arrival)


def apply_records(sim: MainSimulation, players: Iterable[Player], tick: int, now: float) -> int:
    """Hand `sim` every player's record for simulation step `tick`, popped from their
    jitter buffers at `now` [s, room clock]; a player's first record also places their
    avatar on it. Players whose avatar is not in `sim` yet (a join under way) are passed
    over. -> how many records were rejected (a thin record the tracker refused)."""
    rejected = 0
    for p in players:
        if p.player_id not in sim.room.avatars:
            continue
        with p.lock:
            rec, status = p.jitter.pop(tick, now)
        p.status = status
        if rec is None:
            continue
        try:
            cmd = Command.of_record(p.avatar, rec)  # checked on arrival; clamped here
            if not p.placed:
                sim.reset_avatar(p.player_id, cmd.target)
                if p.tracker is not None:
                    p.tracker.reset(cmd.target)
                p.placed = True
            if p.tracker is not None:  # thin: the room tracks, on the clamped targets
                tracked = p.tracker.step(cmd.target, cmd.k_stiff, cmd.target_velocity)
                cmd = cmd.with_torque(p.avatar, tracked.torque)
            sim.set_command(p.player_id, cmd)
        except ConfigError:
            rejected += 1
    return rejected
