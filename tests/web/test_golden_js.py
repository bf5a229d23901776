"""Golden vectors between the page's JavaScript and the Python reference: the avatar MJCF
loads in the browser's MuJoCo 3.x and in 4.x, the browser tracker's torque equals the
Python one, and Upstream batches encoded in JavaScript decode in Python to the same
arrays (and are the same bytes)."""

from __future__ import annotations

import base64
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
import pytest

from pliant.shared.avatar import AvatarModel
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.portable_mjcf import portable_mjcf
from pliant.shared.protocol import Upstream, UpstreamHistory, decode, encode

Js = Callable[[dict[str, Any]], Any]


def test_the_avatar_mjcf_loads_in_mujoco_3_and_4(avatar: AvatarModel, js: Js) -> None:
    python = mujoco.MjModel.from_xml_string(avatar.mjcf)
    browser = js({"op": "load", "mjcf": avatar.mjcf})
    assert browser["version"].startswith("3.")
    assert mujoco.__version__.startswith("4.")
    assert (browser["nq"], browser["nv"], browser["nu"]) == (python.nq, python.nv, python.nu)
    assert (
        browser["integrator"] == int(mujoco.mjtIntegrator.mjINT_DISCRETE) == python.opt.integrator
    )


def test_mujoco_3_refuses_what_4_writes_unless_made_portable(js: Js) -> None:
    servo = """<mujoco><worldbody><body><joint name="j"/><geom size="0.1"/></body></worldbody>
        <actuator><position joint="j" kp="10"/></actuator></mujoco>"""
    spec = mujoco.MjSpec.from_string(servo)
    spec.compile()  # to_xml needs a compiled spec
    written = spec.to_xml()
    assert 'input="pos"' in written  # what 4.x writes
    assert "input is only available" in js({"op": "load", "mjcf": written})["error"]
    portable = portable_mjcf(written)
    assert js({"op": "load", "mjcf": portable})["nu"] == 1
    a, b = mujoco.MjModel.from_xml_string(written), mujoco.MjModel.from_xml_string(portable)
    np.testing.assert_array_equal(a.actuator_gainprm, b.actuator_gainprm)
    np.testing.assert_array_equal(a.actuator_biasprm, b.actuator_biasprm)


@pytest.mark.parametrize("k_stiff", [1.0, 4.5])
def test_the_browser_torque_equals_python(avatar: AvatarModel, js: Js, k_stiff: float) -> None:
    rng = np.random.default_rng(7)
    nv = avatar.nv
    q0 = avatar.rest_qpos() + rng.uniform(-0.2, 0.2, nv)
    v0 = rng.uniform(-1.0, 1.0, nv)
    target = avatar.rest_qpos() + rng.uniform(-0.3, 0.3, nv)
    velocity = rng.uniform(-0.5, 0.5, nv)
    tracker = PliantTracker(avatar, use_target_velocity=True)
    tracker.reset(q0, v0)
    steps = 5
    want = [tracker.step(target, k_stiff, velocity) for _ in range(steps)]
    got = js(
        {
            "op": "torque",
            "mjcf": avatar.mjcf,
            "kp": avatar.kp.tolist(),
            "kv": avatar.kv.tolist(),
            "q": q0.tolist(),
            "v": v0.tolist(),
            "target": target.tolist(),
            "target_velocity": velocity.tolist(),
            "k_stiff": k_stiff,
            "steps": steps,
        }
    )
    torques = np.array(got["torques"])
    assert np.abs(np.array([r.torque for r in want])).max() > 10.0  # a real torque, not zeros
    np.testing.assert_allclose(np.array(got["q"]), np.array([r.q for r in want]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(torques, np.array([r.torque for r in want]), rtol=0, atol=1e-6)


def test_js_encoded_upstream_decodes_in_python_to_the_same_arrays(js: Js) -> None:
    rng = np.random.default_rng(3)
    n, nq = 10, 53
    t = np.arange(4 * n)[:, None] * 0.002
    targets = np.sin(3.0 * t + rng.uniform(0, 6, nq)) * rng.uniform(0.1, 1.5, nq)
    velocities = np.cos(3.0 * t + rng.uniform(0, 6, nq)) * 4.0
    torques = rng.normal(0.0, 30.0, (4 * n, nq))
    k = np.clip(1.0 + 8.0 * np.abs(np.sin(t[:, 0])), 1.0, 9.0)
    batches = [
        Upstream(
            first_step=1000 + b * n,
            targets=targets[b * n : (b + 1) * n],
            k_stiff=k[b * n : (b + 1) * n],
            torques=None if b == 2 else torques[b * n : (b + 1) * n],  # a key batch again
            target_velocities=velocities[b * n : (b + 1) * n],
        )
        for b in range(4)
    ]
    request = [
        {
            "first_step": u.first_step,
            "nq": nq,
            "nv": 0 if u.torques is None else nq,
            "targets": u.targets.ravel().tolist(),
            "k_stiff": u.k_stiff.tolist(),
            "torques": None if u.torques is None else u.torques.ravel().tolist(),
            "target_velocities": u.target_velocities.ravel().tolist(),  # type: ignore[union-attr]
        }
        for u in batches
    ]
    frames = [
        base64.b64decode(f) for f in js({"op": "encode_upstream", "batches": request})["frames"]
    ]
    py_history, js_history = UpstreamHistory(), UpstreamHistory()
    for u, frame in zip(batches, frames, strict=True):
        assert frame == encode(u, upstream=py_history)  # byte for byte, delta batches too
        got = decode(frame, upstream=js_history)
        assert isinstance(got, Upstream)
        np.testing.assert_allclose(got.targets, u.targets, rtol=0, atol=2.0**-12)
        np.testing.assert_allclose(got.k_stiff, u.k_stiff, rtol=0, atol=2.0**-9)
        np.testing.assert_allclose(got.target_velocities, u.target_velocities, atol=2.0**-8)  # type: ignore[arg-type]
        if u.torques is not None:
            np.testing.assert_allclose(got.torques, u.torques, rtol=0, atol=2.0**-5)  # type: ignore[arg-type]
