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
MAX_CONTACT_EVENTS = 256  # per snapshot: the strongest per (player, body), the first by id
#: [m] no avatar body beyond this goes into a snapshot (half of what 10 position bits carry)
MAX_SNAPSHOT_POSITION = 8192.0


def contact_events(sim: MainSimulation) -> list[ContactEvent]:
    """The strongest contact per (player, body) this tick, sorted by (player, body); at
    most MAX_CONTACT_EVENTS. Contacts with the floor and with oneself are left out.

    Vectorised over the tick's contacts: only `mj_contactForce` runs per contact (a
    touching crowd of 32 has about 30 after the filter), and a ContactEvent is built
    per reported (player, body) only."""
    m, d = sim.model, sim.data
    n = d.ncon
    if n == 0:
        return []
    geoms = d.contact.geom[:n]  # (n, 2)
    owner = sim.room.geom_player[geoms]  # (n, 2) player ids, -1 for the world and props
    keep = np.flatnonzero((owner[:, 0] != owner[:, 1]) & (geoms != sim.room.floor).all(axis=1))
    if keep.size == 0:
        return []
    wrench = np.empty((keep.size, 6))
    for j, i in enumerate(keep.tolist()):
        mujoco.mj_contactForce(m, d, i, wrench[j])
    force = np.sqrt((wrench[:, :3] ** 2).sum(axis=1))  # (k,) [N]
    # NaN fails both tests: a diverging tick reports no contact rather than a bad frame
    strong = (force >= MIN_CONTACT_FORCE) & np.isfinite(d.contact.pos[keep]).all(axis=1)
    if not strong.any():
        return []
    keep, force = keep[strong], force[strong]
    # one row per (contact, side) that is an avatar's: its player, body and force
    side_owner = owner[keep].ravel()  # (2k,) contact 0 side 0, contact 0 side 1, ...
    mine = side_owner >= 0
    player = side_owner[mine]
    body_id = m.geom_bodyid[geoms[keep].ravel()[mine]]
    start = np.array([sim.room.avatars[int(p)].bodies.start for p in player], dtype=np.int64)
    body = body_id - start
    f = np.repeat(force, 2)[mine]
    row = np.repeat(keep, 2)[mine]  # the contact of each row, in MuJoCo's order
    # the strongest per (player, body), the first contact of the tick on a tie
    order = np.lexsort((row, -f, body, player))
    player, body, f, row = player[order], body[order], f[order], row[order]
    first = np.ones(player.size, dtype=bool)
    first[1:] = (player[1:] != player[:-1]) | (body[1:] != body[:-1])
    pos = d.contact.pos[row[first]].tolist()
    return [
        ContactEvent.of_simulation(p, b, x, (q[0], q[1], q[2]))
        for p, b, x, q in zip(
            player[first].tolist(), body[first].tolist(), f[first].tolist(), pos, strict=True
        )
    ][:MAX_CONTACT_EVENTS]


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
