"""The players' records: checked on arrival (asyncio side), applied by the tick.

A session pushes each Upstream batch into its player's jitter buffer
(`push`), which checks only what the protocol layer could not: that its
arrays fit the player's avatar. Every tick, `apply_records` pops each
player's record for that tick and hands it to the main simulation: as is
for a full client (its values were checked on the wire), through the
room's tracking simulation for a thin one. Neither checks a value again.

A PLIANT avatar whose records stopped long enough for its feedforward to be cut off
(the jitter buffer's hold and decay, then PD alone: STARVED) is put back on its client's
state (`_client_state`) by the first record played after it, where that places it
(`MainSimulation.resync_avatar`): the feedforward is computed at the client's tracking
state, and only fits a body that is there. Shorter stalls (held, or into the decay) keep
the body where it is: it is not far off, and the placement is not exact either.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

from pliant.server.command import Command
from pliant.server.player import Player
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import PlayoutStatus, Upstream

Array = npt.NDArray[np.float64]


def push(player: Player, msg: Upstream, arrival: float) -> int:
    """Queue a batch of `player`'s own connection, received at `arrival` [s, room clock].
    -> how many of its records came too late (after their tick, beyond the jitter
    buffer's lag and its cap): dropped and counted, never applied.

    Raises ConfigError, queueing nothing, when its arrays do not fit the player's avatar
    (the tick applies records without checking them again)."""
    want = player.avatar.nv
    nq = msg.targets.shape[1]
    nv = None if msg.torques is None else msg.torques.shape[1]
    if nq != want or (nv is not None and nv != want):
        got = f"{nq} targets" + ("" if nv is None else f" and {nv} torques")
        raise ConfigError(f"your avatar has {want} DoFs; got {got}")
    with player.lock:
        before = player.jitter.late_records
        player.jitter.push_upstream(msg, arrival)
        return player.jitter.late_records - before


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
            p.applied_step = p.jitter.applied_step
        p.status = status
        if status is PlayoutStatus.STARVED and p.placed and p.method is Method.PLIANT:
            p.resync = True
        if rec is None:
            continue
        try:
            cmd = Command.of_record(p.avatar, rec)  # checked on arrival; clamped here
            if not p.placed:
                sim.reset_avatar(p.player_id, cmd.target)
                if p.tracker is not None:
                    p.tracker.reset(cmd.target)
                p.placed, p.resync = True, False
            elif p.resync and status is PlayoutStatus.PLAYING:
                p.resync = False
                q, v = _client_state(p.avatar, cmd, sim.timestep)
                if sim.resync_avatar(p.player_id, q, v) and p.tracker is not None:
                    p.tracker.reset(q, v)
            if p.tracker is not None:  # thin: the room tracks, on the clamped targets
                tracked = p.tracker.step(cmd.target, cmd.k_stiff, cmd.target_velocity)
                cmd = cmd.with_torque(p.avatar, tracked.torque)
            sim.set_command(p.player_id, cmd)
        except ConfigError:
            rejected += 1
    return rejected


def _client_state(avatar: AvatarModel, cmd: Command, h: float) -> tuple[Array, Array | None]:
    """The client's tracking state before the step of `cmd`, as the record gives it: the
    tracking simulation reaches a step's target within the step (its gains), so it stood
    about one step of target velocity short of it (over the punch: 0.002 rad on average,
    0.065 at most; the target itself is 0.011 and 0.087 off). (nv,) each; no velocity
    (zero) if the record has none. h: the step [s]."""
    v = cmd.target_velocity
    if v is None:
        return cmd.target, None
    return avatar.clamp(cmd.target - h * v), v
