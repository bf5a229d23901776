"""The tick thread's Snapshot of a real touching crowd (MuJoCo): its contact events."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pliant.bench.server_workload import WARMUP, build_room, layout, prepare, send
from pliant.server.simulation import MainSimulation
from pliant.server.snapshot import MIN_CONTACT_FORCE, build_snapshot
from pliant.shared.avatar import AvatarModel


def strongest_per_body(sim: MainSimulation) -> dict[tuple[int, int], float]:
    """(player, body) -> the strongest force on it, contact by contact (the definition)."""
    m, d = sim.model, sim.data
    best: dict[tuple[int, int], float] = {}
    wrench = np.zeros(6)
    for i in range(d.ncon):
        g = d.contact.geom[i]
        owner = sim.room.geom_player[g]
        if owner[0] == owner[1] or sim.room.floor in g:
            continue
        mujoco.mj_contactForce(m, d, i, wrench)
        f = float(np.linalg.norm(wrench[:3]))
        for geom, p in zip(g, owner, strict=True):
            if p >= 0 and f >= MIN_CONTACT_FORCE:
                key = (int(p), int(m.geom_bodyid[geom]) - sim.room.avatars[int(p)].bodies.start)
                best[key] = max(best.get(key, 0.0), f)
    return best


def test_a_touching_crowd_reports_the_strongest_contact_on_each_body(
    avatar: AvatarModel,
) -> None:
    w = prepare(avatar, 400)
    slots = layout(w, "crowd", 4)
    sim = build_room(slots, w.scripts, w.h)
    seen = 0
    for k in range(WARMUP + max(s.delay for s in slots) + 400):
        send(sim, slots, w.scripts, k)
        sim.step()
        if k % 8:
            continue
        events = build_snapshot(sim, [], []).contacts
        keys = [(int(e.player_id), e.body) for e in events]
        assert keys == sorted(set(keys))  # one per (player, body), in order
        assert {key: e.force for key, e in zip(keys, events, strict=True)} == pytest.approx(
            strongest_per_body(sim), rel=1e-12
        )
        assert all(np.isfinite(e.position).all() for e in events)
        seen += len(events)
    assert seen > 0  # the crowd did touch
