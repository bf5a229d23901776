"""Offscreen pictures of recorded poses (the contact and motion reports' frames)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pliant.bench.render import images

BOX = """<mujoco><worldbody><light pos="0 0 3"/>
<body><freejoint/><geom type="box" size=".2 .2 .2" rgba="1 0 0 1"/></body>
</worldbody></mujoco>"""


def test_each_pose_is_drawn_where_it_was_placed_and_the_camera_aimed() -> None:
    model = mujoco.MjModel.from_xml_string(BOX)
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = 2.0, 90.0, 0.0
    aimed: list[float] = []

    def place(d: mujoco.MjData, q: np.ndarray) -> None:
        d.qpos[:] = q

    def aim(d: mujoco.MjData, c: mujoco.MjvCamera) -> None:  # after mj_forward
        aimed.append(float(d.xpos[1, 0]))
        c.lookat[:] = [0.0, 0.0, 0.0]

    here = np.array([0.0, 0, 0, 1, 0, 0, 0])
    away = np.array([5.0, 0, 0, 1, 0, 0, 0])  # out of the picture
    shots = images(model, [here, away], (48, 64), cam, place, aim)  # (H, W)
    if not shots:
        pytest.skip("no offscreen GL context here (MUJOCO_GL=osmesa needs libOSMesa)")
    assert aimed == [0.0, 5.0]
    assert [s.shape for s in shots] == [(48, 64, 3)] * 2
    red = [int(np.sum((s[..., 0] > 150) & (s[..., 1] < 80))) for s in shots]
    assert red[0] > 100 and red[1] == 0


def test_without_a_display_or_gl_setting_there_are_no_pictures(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    model = mujoco.MjModel.from_xml_string(BOX)
    assert images(model, [np.zeros(7)], (8, 8), mujoco.MjvCamera(), lambda d, q: None) == []
