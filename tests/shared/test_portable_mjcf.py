"""The avatar MJCF without MuJoCo 4.x's input declarations: the same model, no declaration.
(That MuJoCo 3.x, the browser's, loads it: tests/web/test_golden_js.py.)"""

from __future__ import annotations

import mujoco
import numpy as np

from pliant.shared.avatar import AvatarModel
from pliant.shared.portable_mjcf import portable_mjcf


def test_the_avatar_mjcf_declares_no_inputs(avatar: AvatarModel) -> None:
    assert " input=" not in avatar.mjcf
    assert avatar.mjcf.count("<general ") == avatar.nv


def test_stripping_the_declarations_keeps_the_simulation() -> None:
    xml = """<mujoco><worldbody><body><joint name="j"/><geom size="0.1"/></body></worldbody>
        <actuator><position joint="j" kp="10" kv="2"/><velocity joint="j" kv="3"/></actuator>
        </mujoco>"""
    spec = mujoco.MjSpec.from_string(xml)
    spec.compile()
    written = spec.to_xml()
    portable = portable_mjcf(written)
    assert " input=" not in portable
    a, b = mujoco.MjModel.from_xml_string(written), mujoco.MjModel.from_xml_string(portable)
    for name in ("actuator_gainprm", "actuator_biasprm", "actuator_gaintype", "actuator_biastype"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    da, db = mujoco.MjData(a), mujoco.MjData(b)
    da.ctrl[:] = db.ctrl[:] = [0.5, 0.1]
    for _ in range(50):
        mujoco.mj_step(a, da)
        mujoco.mj_step(b, db)
    np.testing.assert_array_equal(da.qpos, db.qpos)
