"""Turning the main simulation's state into a Snapshot message (on the tick thread)."""

from __future__ import annotations

import mujoco
import numpy as np

from pliant.server.simulation import MainSimulation
from pliant.shared.protocol import AvatarBodies, ContactEvent, PlayerId, PropPose, Snapshot

MIN_CONTACT_FORCE = 1.0  # [N] lighter touches are not reported


def contact_events(sim: MainSimulation) -> list[ContactEvent]:
    """The strongest contact per (player, body) this tick.

    Contacts with the floor and with oneself are left out.
    """
    m, d = sim.model, sim.data
    owner = sim.room.geom_player
    best: dict[tuple[int, int], tuple[float, np.ndarray]] = {}
    force = np.zeros(6)
    floor = sim.room.floor
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if floor in (g1, g2):
            continue
        p1, p2 = int(owner[g1]), int(owner[g2])
        if p1 == p2:
            continue
        mujoco.mj_contactForce(m, d, i, force)
        f = float(np.linalg.norm(force[:3]))
        if f < MIN_CONTACT_FORCE:
            continue
        for g, p in ((g1, p1), (g2, p2)):
            if p < 0:
                continue
            body = int(m.geom_bodyid[g]) - sim.room.avatars[p].bodies.start
            key = (p, body)
            if key not in best or best[key][0] < f:
                best[key] = (f, c.pos.copy())
    return [
        ContactEvent(PlayerId(p), b, f, (float(x[0]), float(x[1]), float(x[2])))
        for (p, b), (f, x) in sorted(best.items())
    ][:256]


def build_snapshot(sim: MainSimulation, joined: list[int], left: list[int]) -> Snapshot:
    """The room's state now: every avatar's bodies, the free props, contact events."""
    bodies = []
    for pid, idx in sim.room.avatars.items():
        pos, quat = sim.data.xpos[idx.bodies], sim.data.xquat[idx.bodies]
        bodies.append(AvatarBodies(PlayerId(pid), pos.copy(), quat.copy()))
    props = [
        PropPose(name, sim.data.xpos[b].copy(), sim.data.xquat[b].copy())
        for name, b in sim.room.props.items()
    ]
    return Snapshot(
        tick=sim.tick,
        server_time=float(sim.data.time),
        bodies=bodies,
        props=props,
        contacts=contact_events(sim),
        joined=[PlayerId(p) for p in joined],
        left=[PlayerId(p) for p in left],
    )
