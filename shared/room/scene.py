"""Room scenes: the floor and the props, described in JSON files.

A scene file looks like::

    {"name": "paper", "props": [
        {"name": "bottle", "shape": "cylinder", "size": [0.045, 0.15],
         "mass": 1.5, "pos": [0.5, -0.3, 1.05], "free": true},
        {"name": "wall", "shape": "box", "size": [0.05, 1.0, 1.2],
         "pos": [1.2, 0, 1.2], "free": false}]}

Sizes are MuJoCo's half-sizes [m]; mass [kg] for free props; `vel`
(optional, free props) is the initial linear velocity [m/s]; `quat` the
orientation (w, x, y, z). The floor (z = 0) is always there.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco

from pliant.shared.avatar import CONTACT_SOLIMP, CONTACT_SOLREF
from pliant.shared.errors import ConfigError

SHAPES = {
    "box": (mujoco.mjtGeom.mjGEOM_BOX, 3),
    "sphere": (mujoco.mjtGeom.mjGEOM_SPHERE, 1),
    "capsule": (mujoco.mjtGeom.mjGEOM_CAPSULE, 2),
    "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, 2),
}


def _vec(name: str, key: str, value: Any, n: int) -> tuple[float, ...]:
    if not isinstance(value, Sequence) or len(value) != n:
        raise ConfigError(f"prop {name!r}: {key} must be {n} numbers, got {value!r}")
    out = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in out):
        raise ConfigError(f"prop {name!r}: {key} has a non-finite number")
    return out


@dataclass(frozen=True)
class Prop:
    """One object of the scene; free props move, fixed ones are part of the world."""

    name: str
    shape: str
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    mass: float = 1.0
    free: bool = True
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.4, 0.6, 0.8, 1.0)
    friction: float = 0.8

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Prop:
        name = str(d.get("name", ""))
        if not name or not name.replace("_", "").isalnum():
            raise ConfigError(f"prop name {name!r} must be a non-empty identifier")
        shape = str(d.get("shape"))
        if shape not in SHAPES:
            raise ConfigError(f"prop {name!r}: shape {shape!r} is not one of {sorted(SHAPES)}")
        n = SHAPES[shape][1]
        size = _vec(name, "size", d.get("size"), n)
        if any(s <= 0 for s in size):
            raise ConfigError(f"prop {name!r}: sizes must be positive")
        mass = float(d.get("mass", 1.0))
        if not (math.isfinite(mass) and 0 < mass <= 1000):
            raise ConfigError(f"prop {name!r}: mass {mass} kg is out of range (0, 1000]")
        pos = _vec(name, "pos", d.get("pos"), 3)
        quat = _vec(name, "quat", d.get("quat", (1, 0, 0, 0)), 4)
        vel = _vec(name, "vel", d.get("vel", (0, 0, 0)), 3)
        rgba = _vec(name, "rgba", d.get("rgba", (0.4, 0.6, 0.8, 1.0)), 4)
        return cls(
            name,
            shape,
            size,
            (pos[0], pos[1], pos[2]),
            mass,
            bool(d.get("free", True)),
            (quat[0], quat[1], quat[2], quat[3]),
            (vel[0], vel[1], vel[2]),
            (rgba[0], rgba[1], rgba[2], rgba[3]),
            float(d.get("friction", 0.8)),
        )


@dataclass(frozen=True)
class Scene:
    name: str = "empty"
    props: tuple[Prop, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        names = [p.name for p in self.props]
        if len(set(names)) != len(names):
            raise ConfigError(f"scene {self.name!r} has duplicate prop names")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scene:
        props = d.get("props", [])
        if not isinstance(props, list):
            raise ConfigError("scene props must be a list")
        return cls(str(d.get("name", "scene")), tuple(Prop.from_dict(p) for p in props))

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        p = Path(path)
        try:
            return cls.from_dict(json.loads(p.read_text()))
        except json.JSONDecodeError as e:
            raise ConfigError(f"{p}:{e.lineno}: not valid JSON: {e.msg}") from None

    @classmethod
    def builtin(cls, name: str) -> Scene:
        """A scene shipped with the server (shared/room/scenes/NAME.json)."""
        files = resources.files("pliant.shared.room") / "scenes"
        f = files / f"{name}.json"
        if not f.is_file():
            known = sorted(
                x.name.removesuffix(".json") for x in files.iterdir() if x.name.endswith(".json")
            )
            raise ConfigError(f"unknown scene {name!r}; built-in scenes: {known}")
        return cls.from_dict(json.loads(f.read_text()))


def _texture(
    spec: mujoco.MjSpec,
    name: str,
    kind: mujoco.mjtTexture,
    builtin: mujoco.mjtBuiltin,
    size: int,
    rgb: tuple[list[float], list[float]],
) -> None:
    """A square texture of one of MuJoCo's builtins (gradient, checker) in two colours."""
    tex = spec.add_texture(name=name, type=kind, builtin=builtin, width=size, height=size)
    tex.rgb1, tex.rgb2 = rgb


def add_scene(spec: mujoco.MjSpec, scene: Scene) -> None:
    """Add the floor, a light and the scene's props to a spec (props named `prop/NAME`)."""
    world = spec.worldbody
    tex, builtin = mujoco.mjtTexture, mujoco.mjtBuiltin
    sky = ([0.75, 0.82, 0.9], [0.3, 0.35, 0.42])
    _texture(spec, "sky", tex.mjTEXTURE_SKYBOX, builtin.mjBUILTIN_GRADIENT, 64, sky)
    grid = ([0.55, 0.57, 0.6], [0.48, 0.5, 0.53])
    _texture(spec, "grid", tex.mjTEXTURE_2D, builtin.mjBUILTIN_CHECKER, 256, grid)
    mat = spec.add_material(name="floor")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    mat.texrepeat = [8, 8]
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.05])
    floor.material = "floor"
    floor.rgba = [0.55, 0.57, 0.6, 1.0]
    floor.friction = [1.0, 0.005, 0.0001]
    floor.solref, floor.solimp = list(CONTACT_SOLREF), list(CONTACT_SOLIMP)
    world.add_light(
        name="sun", pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )
    for p in scene.props:
        gtype = SHAPES[p.shape][0]
        size = list(p.size) + [0.0] * (3 - len(p.size))
        if p.free:
            body = world.add_body(name=f"prop/{p.name}", pos=list(p.pos), quat=list(p.quat))
            body.add_freejoint(name=f"prop/{p.name}")
            geom = body.add_geom(name=f"prop/{p.name}", type=gtype, size=size, mass=p.mass)
        else:
            geom = world.add_geom(
                name=f"prop/{p.name}", type=gtype, size=size, pos=list(p.pos), quat=list(p.quat)
            )
        geom.rgba = list(p.rgba)
        geom.friction = [p.friction, 0.005, 0.0001]
        geom.solref, geom.solimp = list(CONTACT_SOLREF), list(CONTACT_SOLIMP)
