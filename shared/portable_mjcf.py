"""MJCF text that MuJoCo 3.x (the browser's WebAssembly build) and 4.x both load.

MuJoCo 4.x's `MjSpec.to_xml` declares what a position servo's control is
(`<general input="pos">`). The declaration does not change the simulation (4.x's
XML reference: "does not affect the simulation"), and 3.14, the npm `@mujoco/mujoco`
build, refuses it on a fixed-gain actuator. The avatar's MJCF, which the Welcome sends
and its hash covers, is written without it.
"""

from __future__ import annotations

import re

_INPUT_DECLARATION = re.compile(r' input="(?:pos|vel|pressure)"')


def portable_mjcf(xml: str) -> str:
    """`xml` without the actuators' input declarations (fixed or affine gain only)."""
    return _INPUT_DECLARATION.sub("", xml)
