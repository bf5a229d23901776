"""`pliant bench avatars`: VRM avatars as physical bodies, and two of them touching.

For each avatar (both shared VRM files and the default mannequin), avatars.json's
`avatars.<name>` holds:

- bones: Pliant bones mapped from the file (the default: all 22);
- mass_kg: the model's total mass;
- collider_volume_ratio: the colliders' volume over the skin's (None without a skin;
  overlapping colliders count twice, an open skin's volume is approximate);
- max_protrusion_mm: how far the colliders come out of the skin, on rays denser
  than the fit's (surface.protrusion; None without a skin); target <= 5;
- build_ms: reading, fitting and building the model, CPU time, nothing cached.

`pairs.<situation>` (hug, hit) runs the paper's situation under PLIANT with the first
VRM avatar acting on the second, and with two default avatars: penetration_mm (deepest
interpenetration of the two; target <= 10 and no worse than the default pair's) and
recovery_s (after the last contact until every hinge of the actor is back within 2 deg
of its input; target <= 1.5).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from pliant.bench.contact import RECOVERY_DEG
from pliant.client.driver import MethodDriver
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.client.situations import SITUATIONS, STANCE
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel, build_avatar
from pliant.shared.collider import Collider
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.vrm import description as vrm_desc
from pliant.shared.vrm.reader import VrmAvatar, read_vrm
from pliant.shared.vrm.surface import collider_points, protrusion

SHARED_AVATARS = Path(__file__).resolve().parents[1].parent / "shared" / "avatars"
GODETTE = SHARED_AVATARS / "godette" / "Godette_vrm_v4.vrm"
"""The shared VRM 0.x avatar (a VRoid-style person)."""
ROBOT = SHARED_AVATARS / "debug_robot" / "debug_robot.vrm"
"""The shared VRM 1.0 avatar (a robot: its "tower" is its gizmo mesh)."""
DEFAULT_FILES = (GODETTE, ROBOT)
PAIRS = ("hug", "hit")


def collider_volume(col: Collider) -> float:
    """[m^3] of one collider."""
    r = col.size[0]
    if col.kind == "box":
        return 8.0 * col.size[0] * col.size[1] * col.size[2]
    if col.kind == "sphere":
        return 4.0 / 3.0 * math.pi * r**3
    assert col.fromto is not None
    f = np.asarray(col.fromto)
    return math.pi * r * r * float(np.linalg.norm(f[3:] - f[:3])) + 4.0 / 3.0 * math.pi * r**3


def mesh_volume(vertices: np.ndarray[Any, Any], triangles: np.ndarray[Any, Any]) -> float:
    """[m^3] enclosed by the triangles (divergence theorem; exact for a closed skin)."""
    t = vertices[triangles]
    return abs(float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum()) / 6.0)


def max_protrusion(vrm: VrmAvatar, colliders: dict[str, Collider]) -> float:
    """[m] the furthest any collider's surface lies beyond the skin."""
    assert vrm.mesh is not None
    tris = vrm.mesh.vertices[vrm.mesh.triangles]
    rest = vrm.skeleton.rest_positions()
    worst = 0.0
    for name, col in colliders.items():
        pts, src = collider_points(col, dense=True)
        worst = max(worst, float(protrusion(pts + rest[name], src + rest[name], tris).max()))
    return worst


def avatar_figures(path: Path) -> tuple[dict[str, Any], AvatarModel]:
    """One VRM file's figures and its built model (the fit not taken from the cache)."""
    vrm_desc._fitted.clear()
    t0 = time.process_time()
    vrm = read_vrm(str(path))
    desc = vrm_desc.vrm_description(vrm)
    model = build_avatar(desc)
    build_ms = 1e3 * (time.process_time() - t0)
    figures: dict[str, Any] = {
        "file": path.name,
        "version": vrm.version,
        "bones": len(vrm.mapped),
        "synthesized": list(vrm.synthesized),
        "height_m": vrm.skeleton.height,
        "mass_kg": round(float(model.compile()[0].body_mass.sum()), 3),
        "fitted_colliders": len(desc.colliders),
        "collider_volume_ratio": None,
        "max_protrusion_mm": None,
        "build_ms": round(build_ms, 1),
    }
    if vrm.mesh is not None:
        cols = {c.bone: c for c in desc.colliders}
        vol = sum(collider_volume(c) for c in cols.values())
        figures["collider_volume_ratio"] = round(
            vol / mesh_volume(vrm.mesh.vertices, vrm.mesh.triangles), 4
        )
        figures["max_protrusion_mm"] = round(1e3 * max_protrusion(vrm, cols), 3)
        figures["vertices"] = len(vrm.mesh.vertices)
    return figures, model


def default_figures() -> tuple[dict[str, Any], AvatarModel]:
    t0 = time.process_time()
    model = build_avatar()
    build_ms = 1e3 * (time.process_time() - t0)
    return {
        "file": None,
        "bones": len(model.description.skeleton.names),
        "height_m": model.description.skeleton.height,
        "mass_kg": round(float(model.compile()[0].body_mass.sum()), 3),
        "fitted_colliders": 0,
        "collider_volume_ratio": None,
        "max_protrusion_mm": None,
        "build_ms": round(build_ms, 1),
    }, model


def _stance(avatar: AvatarModel) -> KeyframeMotion:
    return KeyframeMotion((Keyframe(0.0, STANCE),), avatar.description.skeleton, name="stance")


def run_pair(actor: AvatarModel, other: AvatarModel, situation: str) -> dict[str, float | None]:
    """One situation, PLIANT, `actor` acting on `other` (placed as the situation says)."""
    sit = SITUATIONS[situation](actor)
    h = TIMESTEP
    sim = MainSimulation(sit.scene(), h)
    sim.add_avatar(AvatarEntry(1, actor, Method.PLIANT, Placement()))
    sim.add_avatar(AvatarEntry(2, other, Method.PLIANT, sit.other))
    a = MethodDriver(actor, Method.PLIANT, sit.motion, h)
    b = MethodDriver(other, Method.PLIANT, _stance(other), h)
    sim.reset_avatar(1, a.initial_qpos)
    sim.reset_avatar(2, b.initial_qpos)
    geom_player = sim.room.geom_player
    hinge = np.array([d.kind == "hinge" for d in actor.dofs])
    n = round(sit.seconds / h)
    pen = 0.0
    contact = np.zeros(n, dtype=bool)
    err = np.zeros(n)
    for k in range(n):
        ca, cb = a.next(), b.next()
        for pid, c, av in ((1, ca, actor), (2, cb, other)):
            cmd = Command.check(av, c.target, c.torque, c.k_stiff, c.target_velocity)
            sim.set_command(pid, cmd)
        sim.step()
        d = sim.data
        for c in d.contact[: d.ncon]:
            owners = {int(geom_player[c.geom1]), int(geom_player[c.geom2])}
            if owners == {1, 2}:
                contact[k] = True
                pen = max(pen, -float(c.dist))
        q = sim.qpos(1)
        err[k] = float(np.degrees(np.max(np.abs(q[hinge] - ca.target[hinge]))))
    recovery: float | None = None
    if contact.any():
        after = err[int(np.nonzero(contact)[0][-1]) + 1 :]
        bad = np.nonzero(after > RECOVERY_DEG)[0]
        recovery = (
            0.0 if bad.size == 0 else (None if bad[-1] == after.size - 1 else (bad[-1] + 1) * h)
        )
    return {
        "penetration_mm": round(1e3 * pen, 3),
        "recovery_s": None if recovery is None else round(float(recovery), 3),
        "contact_s": round(float(contact.sum() * h), 3),
    }


def run(out_dir: Path, files: tuple[Path, ...] = DEFAULT_FILES) -> dict[str, Any]:
    """Write avatars.json into out_dir and return it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"timestep_s": TIMESTEP, "avatars": {}, "pairs": {}}
    models: dict[str, AvatarModel] = {}
    for path in files:
        figures, model = avatar_figures(path)
        name = path.stem
        report["avatars"][name] = figures
        models[name] = model
    report["avatars"]["default"], default = default_figures()
    names = [p.stem for p in files]
    if len(names) >= 2:
        for sit in PAIRS:
            report["pairs"][sit] = {
                "actor": names[0],
                "other": names[1],
                **run_pair(models[names[0]], models[names[1]], sit),
                "default": run_pair(default, default, sit),
            }
    (out_dir / "avatars.json").write_text(json.dumps(report, indent=2))
    return report
