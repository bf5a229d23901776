"""A VMC performer for `pliant bench client`: a bundled clip sent at 60 Hz in real time.

Runs as its own process (`python -m pliant.bench.client_vmc_sender --port P`), as a
VTuber tool would, and sends with python-osc's own client and builders, not Pliant's
`VmcSender`: Root/Pos, a Bone/Pos per bone the clip drives, OK and T (the time since it
started [s], on its own clock), in bundles of at most 1400 bytes. The axes are converted
here from the VMC specification (Unity: +X right, +Y up, +Z forward, left-handed), not
with Pliant's helpers. It sends until killed, until --seconds have passed or until the
process that started it is gone.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import UDPClient

from pliant.client.motion.library import builtin_clip
from pliant.client.motion.pose import Pose
from pliant.shared.skeleton import default_skeleton


def _msg(address: str, *args: str | float | int) -> OscMessage:
    b = OscMessageBuilder(address=address)
    for a in args:
        b.add_arg(a)  # python-osc infers s / i / f
    return b.build()


def _unity(pos: np.ndarray, quat: np.ndarray) -> list[float]:
    """Pliant (forward, left, up) position and (w, x, y, z) -> Unity px py pz qx qy qz qw."""
    w, x, y, z = (float(v) for v in quat)
    return [-float(pos[1]), float(pos[2]), float(pos[0]), y, -z, -x, w]


def frame(pose: Pose, t: float) -> list[OscMessage]:
    hips = pose.root_position
    out = [
        _msg("/VMC/Ext/Root/Pos", "root", *_unity(np.array([hips[0], hips[1], 0.0]), np.eye(4)[0])),
        _msg(
            "/VMC/Ext/Bone/Pos", "Hips", *_unity(np.array([0, 0, hips[2]]), pose.rotation("hips"))
        ),
    ]
    for bone, q in pose.rotations.items():
        if bone != "hips":
            name = bone[0].upper() + bone[1:]  # VRM humanoid -> Unity HumanBodyBones
            out.append(_msg("/VMC/Ext/Bone/Pos", name, *_unity(np.zeros(3), q)))
    out.append(_msg("/VMC/Ext/OK", 1))
    out.append(_msg("/VMC/Ext/T", float(t)))
    return out


def bundles(messages: list[OscMessage], max_bytes: int = 1400) -> list[OscBundle]:
    out: list[OscBundle] = []
    batch, size = OscBundleBuilder(IMMEDIATELY), 16
    for m in messages:
        if size + 4 + m.size > max_bytes:
            out.append(batch.build())
            batch, size = OscBundleBuilder(IMMEDIATELY), 16
        batch.add_content(m)  # type: ignore[arg-type]
        size += 4 + m.size
    out.append(batch.build())
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--clip", default="dance")
    p.add_argument("--rate", type=float, default=60.0)
    p.add_argument("--seconds", type=float, default=600.0)
    a = p.parse_args()
    clip = builtin_clip(a.clip, default_skeleton(), loop=True)
    client = UDPClient("127.0.0.1", a.port)
    start = time.monotonic()
    parent = os.getppid()
    k = 0
    while (now := time.monotonic() - start) < a.seconds and os.getppid() == parent:
        for bundle in bundles(frame(clip.pose_at(now), now)):
            client.send(bundle)
        k += 1
        time.sleep(max(0.0, k / a.rate - (time.monotonic() - start)))


if __name__ == "__main__":
    main()
