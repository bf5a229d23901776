"""Avatars that pass through the other avatars until they are clear of them.

A join places an avatar at its rest pose, and a reset puts one at its target or at its
rest pose. Two places side by side closer than an arm span apart put arms inside each
other: the contact solver throws both avatars apart, both are reset `too_fast` to the same
poses, and thrown apart again, every tick: both froze in their rest pose while their
players' records still came (a bot 0.9 m beside a headset performer). An avatar placed
into another is a *ghost* instead: it collides with the world (floor, props) but not with
other avatars, and gets its collisions back once it is clear of them (checked every
GHOST_CHECK_TICKS by the simulation, `MainSimulation._release_ghosts`).

Collision bits (MuJoCo collides two geoms when contype of one and conaffinity of the
other share a bit): avatar geoms keep what they were compiled with (1 and 1), the world's
colliding geoms get GHOST_BIT as well, and a ghost's geoms have GHOST_BIT alone; so a
ghost meets the world and no avatar, and nothing else changes.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

GHOST_BIT = 2
GHOST_CHECK_TICKS = 25  # [ticks] how often a ghost is checked for being clear (50 ms)

Ids = npt.NDArray[Any]  # integer arrays (RoomModel.geom_player is typed loosely)


def mark_world(model: mujoco.MjModel, geom_player: Ids) -> None:
    """Give the world's colliding geoms (no player's) GHOST_BIT: ghosts still meet them."""
    world = (geom_player < 0) & ((model.geom_contype != 0) | (model.geom_conaffinity != 0))
    model.geom_contype[world] |= GHOST_BIT
    model.geom_conaffinity[world] |= GHOST_BIT


class Ghosts:
    """The room's ghosts: player id -> their geoms' own collision bits, to give back."""

    def __init__(self) -> None:
        self._saved: dict[int, tuple[Ids, Ids, Ids]] = {}

    def __contains__(self, player_id: int) -> bool:
        return player_id in self._saved

    def __bool__(self) -> bool:
        return bool(self._saved)

    @property
    def players(self) -> list[int]:
        return list(self._saved)

    def add(self, model: mujoco.MjModel, geom_player: Ids, player_id: int) -> None:
        """Make `player_id`'s avatar a ghost (nothing happens if it is one)."""
        if player_id in self._saved:
            return
        geoms = np.flatnonzero(geom_player == player_id)
        contype, conaffinity = model.geom_contype[geoms].copy(), model.geom_conaffinity[geoms]
        self._saved[player_id] = (geoms, contype, conaffinity.copy())
        colliding = (contype != 0) | (conaffinity != 0)
        model.geom_contype[geoms[colliding]] = GHOST_BIT
        model.geom_conaffinity[geoms[colliding]] = GHOST_BIT

    def release(self, model: mujoco.MjModel, player_id: int) -> None:
        """Give the avatar its collisions back."""
        geoms, contype, conaffinity = self._saved.pop(player_id)
        model.geom_contype[geoms] = contype
        model.geom_conaffinity[geoms] = conaffinity

    def carry(self, model: mujoco.MjModel, geom_player: Ids) -> None:
        """A recompiled room (`model`): its world marked, and the ghosts still in it made
        ghosts again (its geoms have their compiled bits)."""
        mark_world(model, geom_player)
        ghosts = [pid for pid in self._saved if (geom_player == pid).any()]
        self._saved = {}
        for pid in ghosts:
            self.add(model, geom_player, pid)
