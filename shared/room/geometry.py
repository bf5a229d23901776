"""What a viewer needs to draw a room: every body's primitive geoms, as JSON."""

from __future__ import annotations

from typing import Any

import mujoco

from pliant.shared.room.model import RoomModel

_TYPES = {
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
}


def _geom(m: mujoco.MjModel, g: int) -> dict[str, Any]:
    """One geom as JSON: type, size, pose relative to its body, colour."""
    return {
        "type": _TYPES[int(m.geom_type[g])],
        "size": [round(float(x), 5) for x in m.geom_size[g]],
        "pos": [round(float(x), 5) for x in m.geom_pos[g]],
        "quat": [round(float(x), 6) for x in m.geom_quat[g]],
        "rgba": [round(float(x), 3) for x in m.geom_rgba[g]],
    }


def _geoms(model: mujoco.MjModel, body: int) -> list[dict[str, Any]]:
    return [
        _geom(model, g)
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == body and int(model.geom_type[g]) in _TYPES
    ]


def room_geometry(room: RoomModel, names: dict[int, str]) -> dict[str, Any]:
    """JSON for the spectator page (web/): floor, avatars by player id, props by name.

    Geom pos/quat are relative to their body, in MuJoCo conventions; the bodies
    of an avatar are in snapshot order. Fixed props (walls, tables) are listed
    under `fixed` with world poses.
    """
    m = room.model
    avatars = {}
    for pid, idx in room.avatars.items():
        bodies = [
            {"name": m.body(b).name.split("/", 1)[-1], "geoms": _geoms(m, b)}
            for b in range(idx.bodies.start, idx.bodies.stop)
        ]
        color = [round(float(x), 3) for x in m.geom_rgba[idx.geoms.start]]
        avatars[str(pid)] = {
            "name": names.get(pid, f"player {pid}"),
            "color": color,
            "bodies": bodies,
        }
    props = {name: {"geoms": _geoms(m, b)} for name, b in room.props.items()}
    fixed = []
    for g in range(m.ngeom):
        name = m.geom(g).name
        if m.geom_bodyid[g] == 0 and name.startswith("prop/") and int(m.geom_type[g]) in _TYPES:
            fixed.append({"name": name[5:], **_geom(m, g)})
    return {"floor": {"size": [10.0, 10.0]}, "avatars": avatars, "props": props, "fixed": fixed}
