"""Turning the main simulation's state into a Snapshot message (on the tick thread).

A snapshot is encoded for every connection of the room: one avatar whose bodies could
not be encoded (|position| >= 16384 m at the default position bits) would black out the
whole room. The simulation keeps roots within `MAX_ROOT_TRAVEL`; should an avatar's
bodies still be beyond `MAX_SNAPSHOT_POSITION` here, that avatar alone is reset (reason
`out_of_bounds`) before the snapshot is taken.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pliant.server.simulation import OUT_OF_BOUNDS, MainSimulation
from pliant.shared.protocol import AvatarBodies, ContactEvent, PlayerId, PropPose, Snapshot

MIN_CONTACT_FORCE = 1.0  # [N] lighter touches are not reported
#: [m] no avatar body beyond this goes into a snapshot (half of what 10 position bits carry)
MAX_SNAPSHOT_POSITION = 8192.0


def contact_events(sim: MainSimulation) -> list[ContactEvent]:
    """The strongest contact per (player, body) this tick.

    Contacts with the floor and with oneself are left out.
    """
    m, d = sim.model, sim.data
    n = d.ncon
    if n == 0:
        return []
    geoms = d.contact.geom[:n]  # (n, 2)
    owner = sim.room.geom_player[geoms]  # (n, 2) player ids, -1 for the world and props
    keep = (owner[:, 0] != owner[:, 1]) & (geoms != sim.room.floor).all(axis=1)
    pos = d.contact.pos[:n]
    best: dict[tuple[int, int], tuple[float, np.ndarray]] = {}
    force = np.zeros(6)
    for i in np.flatnonzero(keep):
        mujoco.mj_contactForce(m, d, int(i), force)
        f = float(np.linalg.norm(force[:3]))
        if f < MIN_CONTACT_FORCE:
            continue
        for g, p in zip(geoms[i], owner[i], strict=True):
            if p < 0:
                continue
            body = int(m.geom_bodyid[g]) - sim.room.avatars[int(p)].bodies.start
            key = (int(p), body)
            if key not in best or best[key][0] < f:
                best[key] = (f, pos[i])
    return [
        ContactEvent(PlayerId(p), b, f, (float(x[0]), float(x[1]), float(x[2])))
        for (p, b), (f, x) in sorted(best.items())
    ][:256]


def build_snapshot(sim: MainSimulation, joined: list[int], left: list[int]) -> Snapshot:
    """The room's state now: every avatar's bodies, the free props, contact events."""
    xpos, xquat = sim.data.xpos.copy(), sim.data.xquat.copy()  # each avatar's rows: views
    left_out: set[int] = set()
    fits = np.isfinite(xpos).all() and np.abs(xpos).max() < MAX_SNAPSHOT_POSITION
    if not fits and _unencodable(sim, xpos):
        xpos, xquat = sim.data.xpos.copy(), sim.data.xquat.copy()
        left_out = _unencodable(sim, xpos, reset=False)  # even at rest: not sent
    bodies = [
        AvatarBodies.of_simulation(PlayerId(pid), xpos[idx.bodies], xquat[idx.bodies])
        for pid, idx in sim.room.avatars.items()
        if pid not in left_out
    ]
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


def _unencodable(sim: MainSimulation, xpos: np.ndarray, *, reset: bool = True) -> set[int]:
    """The avatars with a body outside what a snapshot carries; with `reset`, each is
    reset (reason out_of_bounds)."""
    out = set()
    for pid, idx in sim.room.avatars.items():
        rows = xpos[idx.bodies]
        if not (np.isfinite(rows).all() and np.abs(rows).max() < MAX_SNAPSHOT_POSITION):
            out.add(pid)
            if reset:
                sim.reset_avatar(pid, reason=OUT_OF_BOUNDS)
    return out
