"""Input sources of the desktop client and the bots, from a command-line spec.

Specs:
- `clip:NAME` a bundled DeepMimic clip (punch, walk, dance, run), looped;
- `file:PATH` a BVH (.bvh) or DeepMimic (.txt/.json) file;
- `vmc:PORT` live VMC (OSC over UDP) from a VTuber tool, on 127.0.0.1:PORT
  (`vmc:HOST:PORT` to listen elsewhere);
- `scripted:NAME` the paper's scenes (sweep, hit, slap, stroke, hug, bump,
  wall; the acting role) or `stance`;
- `threepoint:NAME` head and hands through IK (wave, reach, nod).
Playback options: --speed scales time, --no-loop plays a file once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from pliant.client.motion.pose import Clip, FramedSource, MotionSource, Pose
from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import ConfigError
from pliant.shared.skeleton import Skeleton


@dataclass(frozen=True)
class TimeScaled:
    """Plays a source at `speed` times its pace."""

    source: MotionSource
    speed: float

    def pose_at(self, t: float) -> Pose:
        return self.source.pose_at(t * self.speed)

    @property
    def duration(self) -> float:
        return self.source.duration / self.speed


@dataclass(frozen=True)
class TimeScaledFrames(TimeScaled):
    """A framed source (`FramedSource`) played at `speed`: the same frames, closer in time."""

    source: FramedSource

    @property
    def frame_period(self) -> float:
        return self.source.frame_period / self.speed

    def frame_pose(self, k: int) -> Pose:
        return self.source.frame_pose(k)


class LiveVmc:
    """The latest pose a VMC sender sent (the rest pose until the first frame)."""

    def __init__(self, host: str, port: int, skeleton: Skeleton) -> None:
        from pliant.client.input.vmc import VmcReceiver
        from pliant.client.motion.scripted import rest_pose

        self.receiver = VmcReceiver(host, port).start()
        self._rest = rest_pose(skeleton)

    def pose_at(self, t: float) -> Pose:
        """The latest complete frame (the same object until the next one arrives)."""
        return self.receiver.latest_pose() or self._rest

    @property
    def duration(self) -> float:
        return math.inf

    def close(self) -> None:
        self.receiver.close()


def _looped(clip: Clip, loop: bool) -> Clip:
    return Clip(clip.bones, clip.root_positions, clip.rotations, clip.frame_time, loop, clip.source)


def make_source(
    spec: str, avatar: AvatarModel, *, speed: float = 1.0, loop: bool = True
) -> MotionSource:
    """A motion source from a spec (see the module doc); errors name what was wrong."""
    kind, _, arg = spec.partition(":")
    skel = avatar.description.skeleton
    source: MotionSource
    if kind == "clip":
        from pliant.client.motion.library import builtin_clip

        source = builtin_clip(arg, skel, loop=loop)
    elif kind == "file":
        path = Path(arg)
        if path.suffix.lower() == ".bvh":
            from pliant.client.motion.bvh import load_bvh

            source = _looped(load_bvh(path, skel), loop)
        else:
            from pliant.client.motion.deepmimic import load_deepmimic

            source = _looped(load_deepmimic(path, skel), loop)
    elif kind == "vmc":
        host, _, port = arg.rpartition(":")
        try:
            source = LiveVmc(host or "127.0.0.1", int(port), skel)
        except ValueError:
            raise ConfigError(f"vmc source needs a port, e.g. vmc:39539; got {spec!r}") from None
    elif kind == "scripted":
        from pliant.client.scenarios import role_motion

        source = role_motion(arg, "actor", avatar)
    elif kind == "threepoint":
        from pliant.client.motion.threepoint import ThreePointMotion, scripted_three_point

        source = ThreePointMotion(scripted_three_point(arg, avatar), avatar)
    else:
        raise ConfigError(
            f"unknown input {spec!r}; use clip:NAME, file:PATH, vmc:PORT, "
            "scripted:NAME or threepoint:NAME"
        )
    if not (math.isfinite(speed) and 0.05 <= speed <= 20):
        raise ConfigError(f"speed = {speed!r} is out of range [0.05, 20]")
    if speed == 1.0:
        return source
    return (
        TimeScaledFrames(source, speed)
        if isinstance(source, FramedSource)
        else TimeScaled(source, speed)
    )
