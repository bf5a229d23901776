"""Motion clips that ship with Pliant (client/clips/, DeepMimic format, zlib licence)."""

from __future__ import annotations

from importlib import resources

from pliant.client.motion.deepmimic import load_deepmimic
from pliant.client.motion.pose import Clip
from pliant.shared.errors import MotionError
from pliant.shared.skeleton import Skeleton

CLIPS = {
    "punch": "humanoid3d_punch.txt",
    "walk": "humanoid3d_walk.txt",
    "dance": "humanoid3d_dance_a.txt",
    "run": "humanoid3d_run.txt",
}


def builtin_clip(name: str, skeleton: Skeleton | None = None, loop: bool | None = None) -> Clip:
    """A bundled clip retargeted onto `skeleton` (default: the 1.6 m default skeleton)."""
    try:
        fname = CLIPS[name]
    except KeyError:
        raise MotionError(f"unknown clip {name!r}; bundled clips: {sorted(CLIPS)}") from None
    with resources.as_file(resources.files("pliant.client") / "clips" / fname) as path:
        clip = load_deepmimic(path, skeleton)
    if loop is not None and loop != clip.loop:
        clip = Clip(
            clip.bones, clip.root_positions, clip.rotations, clip.frame_time, loop, clip.source
        )
    return clip
