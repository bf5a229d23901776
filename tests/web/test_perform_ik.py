"""The performer page's three-point IK (web/src/ik.js, in Node through web/tools/oracle.mjs)
against the Python client's (client/motion/threepoint.py, mink) on the same samples: both
reach the devices' poses, and a controller moved 30 cm moves the avatar's hand 30 cm, as
the headset test in a real room expects of the page."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from pliant.client.motion.threepoint import ThreePointIK, ThreePointSample, sites_sample
from pliant.shared.avatar import AvatarModel
from pliant.shared.portable_mjcf import portable_mjcf

Js = Callable[[dict[str, Any]], Any]
Array = npt.NDArray[np.float64]

#: The page's own avatar description (the Hello's): where its palms sit on the hands.
DESCRIPTION = json.loads(
    (Path(__file__).resolve().parents[2] / "web" / "src" / "default_avatar.json").read_text()
)
SOLVES = 40  # per sample: the page solves once per frame, warm-started


def js_ik(js: Js, avatar: AvatarModel, samples: list[dict[str, Any]]) -> list[dict[str, Any]]:
    answer = js(
        {
            "op": "ik",
            "mjcf": portable_mjcf(avatar.mjcf),
            "joint_names": list(avatar.joint_names),
            "avatar": DESCRIPTION,
            "samples": samples,
            "solves": SOLVES,
        }
    )
    return list(answer["results"])


def as_js(s: ThreePointSample) -> dict[str, list[float]]:
    return {
        "headPos": s.head_pos.tolist(),
        "headQuat": s.head_quat.tolist(),
        "leftPos": s.left_pos.tolist(),
        "leftQuat": s.left_quat.tolist(),
        "rightPos": s.right_pos.tolist(),
        "rightQuat": s.right_quat.tolist(),
    }


def as_python(s: dict[str, list[float]]) -> ThreePointSample:
    keys = ("headPos", "headQuat", "leftPos", "leftQuat", "rightPos", "rightQuat")
    return ThreePointSample(*(np.asarray(s[k], dtype=np.float64) for k in keys))


def python_wrists(ik: ThreePointIK, sample: ThreePointSample) -> tuple[Array, Array]:
    """Python's palm and eye errors [m] (3,) after SOLVES solves, and its wrists (2, 3)."""
    for _ in range(SOLVES):
        ik.solve(sample)
    data = ik._fk
    data.qpos[:] = ik.q
    mujoco.mj_kinematics(ik.model, data)
    wrists = np.array([data.xpos[ik.model.body(f"{s}Hand").id] for s in ("left", "right")])
    return ik.pose_error(sample), wrists


def reached(result: dict[str, Any], sample: ThreePointSample) -> Array:
    """The page's eye and palm errors [m] (3,)."""
    got = [result["eye"], *result["palms"]]
    want = [sample.head_pos, sample.left_pos, sample.right_pos]
    return np.array([np.linalg.norm(np.subtract(a, b)) for a, b in zip(got, want, strict=True)])


def test_the_page_reaches_the_device_poses_python_reaches(avatar: AvatarModel, js: Js) -> None:
    """Poses of the standing avatar with the arms, spine and head moved: their eyes and
    palms (Python's device sites) as samples; both IKs reach them, the page's as closely."""
    ik = ThreePointIK(avatar)
    data = mujoco.MjData(ik.model)
    rng = np.random.default_rng(3)
    names = avatar.joint_names
    moved = [i for i, n in enumerate(names) if n.startswith(("left", "right", "spine", "neck"))]
    moved = [i for i in moved if not ik.legs[i]]
    samples = []
    for _ in range(6):
        q = ik.standing.copy()
        for i in moved:
            lo, hi = avatar.dofs[i].range or (-0.3, 0.3)
            q[i] = q[i] + 0.4 * (rng.uniform(lo, hi) - q[i])  # within reach of standing
        samples.append(sites_sample(ik.model, data, q))
    page = js_ik(js, avatar, [as_js(s) for s in samples])
    for sample, result in zip(samples, page, strict=True):
        python, _ = python_wrists(ik, sample)
        mine = reached(result, sample)
        assert np.all(python < 0.01), python  # the samples are reachable
        assert np.all(mine < 0.01), (mine, python)
        assert np.all(mine <= python + 0.003), (mine, python)


#: A controller's grip as a Quest's sits when its ray points forward: turned 45 deg up about
#: the grip's X axis (what iwer's Quest 3 profile gives; a WebXR quaternion x, y, z, w).
GRIP_TILT = {"x": 0.3826834, "y": 0.0, "z": 0.0, "w": 0.9238795}


def xr(right_z: float) -> dict[str, Any]:
    """WebXR poses (local-floor, metres) of the headset test: a Quest 3 at the origin, 1.54 m
    eyes, looking down -Z; the grips in front of the chest, the right one at `right_z`."""
    level = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    return {
        "xr": {
            "head": {"position": {"x": 0.0, "y": 1.54, "z": 0.0}, "orientation": level},
            "left": {"position": {"x": -0.2, "y": 0.93, "z": 0.0}, "orientation": GRIP_TILT},
            "right": {"position": {"x": 0.2, "y": 1.13, "z": right_z}, "orientation": GRIP_TILT},
        }
    }


def test_a_controller_moved_30_cm_moves_the_hand_30_cm(avatar: AvatarModel, js: Js) -> None:
    """The headset test's move, through the page's own WebXR mapping and calibration: the
    wrist (the snapshot's hand body) moves 30 cm forward, in the page and in Python alike.
    Before the grip's orientation was mapped onto the hand bone's, it moved 36.9 cm."""
    start, end = js_ik(js, avatar, [xr(-0.10), xr(-0.40)])
    for r in (start, end):
        assert np.all(reached(r, as_python(r["sample"])) < 0.005)
    moved = np.subtract(end["wrists"][1], start["wrists"][1])
    assert abs(np.linalg.norm(moved) - 0.30) < 0.005, moved
    assert moved[0] > 0.295  # forward: the avatar's +X
    left = np.subtract(end["wrists"][0], start["wrists"][0])
    assert np.linalg.norm(left) < 0.005  # the other hand stays
    ik = ThreePointIK(avatar)
    python = [python_wrists(ik, as_python(r["sample"]))[1] for r in (start, end)]
    assert np.linalg.norm((python[1] - python[0])[1] - moved) < 0.005
    for r, w in zip((start, end), python, strict=True):
        np.testing.assert_allclose(r["wrists"], w, atol=0.005)


@pytest.mark.parametrize("hand", [0, 1])
def test_an_unreachable_palm_target_is_pointed_at(avatar: AvatarModel, js: Js, hand: int) -> None:
    """A controller 3 m from the shoulder (the Python IK's test): the arm points at it, the
    body leans at most a little, the joints stay in their ranges."""
    ik = ThreePointIK(avatar)
    s = as_js(sites_sample(ik.model, mujoco.MjData(ik.model), ik.standing))
    key = ("leftPos", "rightPos")[hand]
    far = np.array([1.5, (2.5, -2.5)[hand], 1.8])
    s[key] = far.tolist()
    (r,) = js_ik(js, avatar, [s])
    q = np.array(r["q"])
    lo, hi = avatar.limits
    assert np.all(np.isfinite(q)) and np.all((q >= lo - 1e-9) & (q <= hi + 1e-9))
    shoulder = np.array(r["shoulders"][hand])
    a, b = np.array(r["palms"][hand]) - shoulder, far - shoulder
    assert np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))) < 10.0
    assert np.linalg.norm(np.subtract(r["eye"], s["headPos"])) < 0.03
