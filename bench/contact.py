"""`pliant bench contact`: the paper's contact situations under each method.

Both avatars run the method being measured (so that under ONEWAY they pass
through each other, as the paper describes). For each situation and method
it records:

- max_penetration_mm: deepest interpenetration between the acting avatar and
  its target (the other avatar or the props);
- deflection_mm: largest distance between an acting body that touched the
  target and where the same method puts that body without anything to touch
  (the actor alone on the floor, same input, same method): what the contact
  did to the avatar, its yield;
- input_distance_mm: largest distance between such a body and where the input
  put it (the earlier measure: the method's tracking lag adds to the yield,
  0.2 m at 5 m/s for PD-STRONG's 44 ms);
- recovery_s: time after the last contact until every hinge of the acting
  avatar is within 2 deg of its target for good (None if never);
- object_peak_speed: fastest a target prop moved [m/s].

Writes contact.json and one picture of frames per situation.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.bench.render import images
from pliant.client.driver import MethodDriver
from pliant.client.situations import SITUATIONS, Situation
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel, build_avatar
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]

METHODS = (Method.ONEWAY, Method.PD_WEAK, Method.PD_STRONG, Method.PLIANT)
RECOVERY_DEG = 2.0


@dataclass
class Run:
    metrics: dict[str, float | None]
    frames: list[Array]  # full qpos at the situation's frame times
    sim: MainSimulation


def free_bodies(
    avatar: AvatarModel,
    sit: Situation,
    method: Method,
    timestep: float = TIMESTEP,
    *,
    touched_avatar: bool = False,
) -> Array:
    """(n, bodies, 3) world positions of the acting avatar's bodies, per step, when it
    runs the situation's input under `method` alone on the floor: no other avatar, no
    prop. The reference of `deflection_mm`: where the method itself puts each body,
    lag and all, when nothing is touched. With `touched_avatar`, the same for the other
    avatar (at its place, its own input, nobody touching it): the reference of
    `other_deflection_mm`."""
    sim = MainSimulation(Scene(), timestep)
    motion, place = (sit.other_motion, sit.other) if touched_avatar else (sit.motion, Placement())
    sim.add_avatar(AvatarEntry(1, avatar, method, place))
    actor = MethodDriver(avatar, method, motion, timestep)
    sim.reset_avatar(1, actor.initial_qpos)
    bodies = sim.room.avatars[1].bodies
    n = round(sit.seconds / timestep)
    out = np.zeros((n, bodies.stop - bodies.start, 3))
    for k in range(n):
        c = actor.next()
        sim.set_command(1, Command.check(avatar, c.target, c.torque, c.k_stiff, c.target_velocity))
        sim.step()
        out[k] = sim.data.xpos[bodies]
    return out


def run_situation(
    avatar: AvatarModel, sit: Situation, method: Method, timestep: float = TIMESTEP
) -> Run:
    sim = MainSimulation(sit.scene(), timestep)
    sim.add_avatar(AvatarEntry(1, avatar, method, Placement()))
    sim.add_avatar(AvatarEntry(2, avatar, method, sit.other))
    actor = MethodDriver(avatar, method, sit.motion, timestep)
    other = MethodDriver(avatar, method, sit.other_motion, timestep)
    sim.reset_avatar(1, actor.initial_qpos)
    sim.reset_avatar(2, other.initial_qpos)
    m = sim.model
    room = sim.room
    a_geoms = np.nonzero(room.geom_player == 1)[0]
    if sit.target == ("avatar",):
        t_geoms = set(np.nonzero(room.geom_player == 2)[0].tolist())
    else:
        t_geoms = {m.geom(f"prop/{n}").id for n in sit.target}
    a_set = set(a_geoms.tolist())
    kin_m, kin_d = avatar.compile()
    a_bodies = room.avatars[1].bodies
    hinge = np.array([d.kind == "hinge" for d in avatar.dofs])
    launch = sit.extra.get("launch_t")
    cube_vel = None
    if launch is not None:
        cube_q0, cube_vel = sim.prop_state("cube")
        qa, va = room.prop_address("cube")

    n = round(sit.seconds / timestep)
    frame_steps = {round(t / timestep) for t in sit.frames}
    frames: list[Array] = []
    pen = 0.0
    touched: set[int] = set()
    free = free_bodies(avatar, sit, method, timestep)  # (n, bodies, 3)
    deflect = np.zeros((n, a_bodies.stop - a_bodies.start))
    on_avatar = sit.target == ("avatar",)
    o_bodies = room.avatars[2].bodies
    o_touched: set[int] = set()
    o_free = free_bodies(avatar, sit, method, timestep, touched_avatar=True) if on_avatar else None
    o_deflect = np.zeros((n, o_bodies.stop - o_bodies.start))
    off_input = np.zeros_like(deflect)
    err = np.zeros(n)
    in_contact = np.zeros(n, dtype=bool)
    peak_speed = 0.0
    for k in range(n):
        ca, cb = actor.next(), other.next()
        for pid, c in ((1, ca), (2, cb)):
            cmd = Command.check(avatar, c.target, c.torque, c.k_stiff, c.target_velocity)
            sim.set_command(pid, cmd)
        if launch is not None and cube_vel is not None:
            if k * timestep < launch:
                sim.data.qpos[qa : qa + 7] = cube_q0
                sim.data.qvel[va : va + 6] = 0.0
            elif k == round(launch / timestep):
                sim.data.qvel[va : va + 6] = cube_vel
        sim.step()
        d = sim.data
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in a_set and g2 in t_geoms) or (g2 in a_set and g1 in t_geoms):
                in_contact[k] = True
                pen = max(pen, -float(c.dist))
                touched.add(int(m.geom_bodyid[g1 if g1 in a_set else g2]) - a_bodies.start)
                if on_avatar:
                    o_touched.add(int(m.geom_bodyid[g2 if g1 in a_set else g1]) - o_bodies.start)
        kin_d.qpos[:] = ca.target
        mujoco.mj_kinematics(kin_m, kin_d)
        deflect[k] = np.linalg.norm(d.xpos[a_bodies] - free[k], axis=1)
        if o_free is not None:
            o_deflect[k] = np.linalg.norm(d.xpos[o_bodies] - o_free[k], axis=1)
        off_input[k] = np.linalg.norm(d.xpos[a_bodies] - kin_d.xpos[1:], axis=1)
        q = sim.qpos(1)
        err[k] = float(np.degrees(np.max(np.abs(q[hinge] - ca.target[hinge]))))
        if sit.target != ("avatar",):
            for name in sit.target:
                if name in room.props:
                    peak_speed = max(peak_speed, float(np.linalg.norm(sim.prop_velocity(name))))
        if k in frame_steps:
            frames.append(d.qpos.copy())

    metrics: dict[str, float | None] = {
        "max_penetration_mm": 1e3 * pen,
        "deflection_mm": _deflection(deflect, in_contact, sorted(touched), timestep),
        "input_distance_mm": _deflection(off_input, in_contact, sorted(touched), timestep),
        "recovery_s": _recovery(in_contact, err, timestep),
        "contact_s": float(in_contact.sum() * timestep),
    }
    if on_avatar:
        metrics["other_deflection_mm"] = _deflection(
            o_deflect, in_contact, sorted(o_touched), timestep
        )
    if sit.target != ("avatar",) and any(t in room.props for t in sit.target):
        metrics["object_peak_speed"] = peak_speed
    return Run(metrics, frames, sim)


def _deflection(
    deflect: Array, in_contact: npt.NDArray[np.bool_], bodies: list[int], h: float
) -> float:
    """Max distance [mm] of the touched bodies from a reference (deflect: (n, bodies) [m]).

    Over the contact window: from the first contact to 0.3 s after the last.
    """
    if not bodies:
        return 0.0
    hits = np.nonzero(in_contact)[0]
    window = deflect[hits[0] : hits[-1] + round(0.3 / h) + 1][:, bodies]
    return 1e3 * float(window.max())


def _recovery(in_contact: npt.NDArray[np.bool_], err: Array, h: float) -> float | None:
    if not in_contact.any():
        return None
    last = int(np.nonzero(in_contact)[0][-1])
    after = err[last + 1 :]
    bad = np.nonzero(after > RECOVERY_DEG)[0]
    if bad.size == 0:
        return 0.0
    if bad[-1] == after.size - 1:
        return None
    return float((bad[-1] + 1) * h)


def render_frames(
    sim: MainSimulation, sit: Situation, frames: list[Array], size: tuple[int, int]
) -> list[Any]:
    """RGB images (H, W, 3) of the recorded states, or [] when no GL context can be made."""
    cam = mujoco.MjvCamera()
    cam.lookat[:] = sit.camera[:3]
    cam.distance = sit.camera[3]
    cam.azimuth, cam.elevation = sit.view

    def place(d: mujoco.MjData, q: Array) -> None:
        d.qpos[:] = q

    return images(sim.model, frames, size, cam, place)


def _picture(
    path: Path, sit: Situation, rows: dict[str, list[Any]], results: dict[str, Any]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [k for k, v in rows.items() if v]
    if not labels:
        return
    cols = len(sit.frames)
    fig, axes = plt.subplots(
        len(labels), cols, figsize=(2.6 * cols, 2.1 * len(labels)), squeeze=False
    )
    for r, label in enumerate(labels):
        for c in range(cols):
            ax = axes[r][c]
            ax.imshow(rows[label][c])
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"t = {sit.frames[c]:.2f} s", fontsize=9)
        res = results[label]
        axes[r][0].set_ylabel(f"{label}\npen {res['max_penetration_mm']:.0f} mm", fontsize=8)
    fig.suptitle(f"{sit.name}: {sit.description}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run(out_dir: Path, names: list[str] | None = None, frames: bool = True) -> dict[str, Any]:
    avatar = build_avatar()
    out_dir.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"timestep_s": TIMESTEP, "situations": {}}
    for name in names or list(SITUATIONS):
        sit = SITUATIONS[name](avatar)
        results: dict[str, Any] = {}
        pictures: dict[str, list[Any]] = {}
        for method in METHODS:
            r = run_situation(avatar, sit, method)
            results[method.value] = r.metrics
            if frames:
                pictures[method.value] = render_frames(r.sim, sit, r.frames, (240, 320))
        report["situations"][name] = results
        if frames:
            _picture(out_dir / f"contact_{name}.png", sit, pictures, results)
    (out_dir / "contact.json").write_text(json.dumps(report, indent=2))
    return report
