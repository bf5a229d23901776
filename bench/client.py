"""`pliant bench client`: the performer's client loop per input kind, against real time.

Per input kind (a bundled clip, a BVH file, live VMC at 60 Hz from a python-osc sender
in its own process, a three-point track through IK), the client's own loop runs as fast
as it can for `seconds` of motion: `Player.batch` (the real `MethodDriver`: targets,
PLIANT's tracking simulation, the wire's grid) and the real Upstream encoder
(`codec.encode` against the stream's history), batches of 10 steps as the client sends
them. Writes client.json, `inputs.<kind>`:

- realtime_factor: simulated time / wall time of input + tracking + encoding (VMC is
  parsed inside the loop; a receiver that parses in its own thread, as before, has
  that time added, as if it ran on the same core); the client keeps up with real time
  above 1, the target is 3;
- split_ms_per_step: where a step's time went: input (the source's poses: clip
  sampling, BVH frames, the IK of three-point, reading the VMC frame), pose_to_qpos
  (the rest of the targets: conversion to joint coordinates, the floor fit,
  interpolation, velocities), tracker (PliantTracker.step), driver (the grid and the
  torque's rounding), encode, vmc_parse (the receiver thread);
- steps, input_frames (poses the stream converted: frames for a framed source,
  distinct VMC frames for live input), vmc_frames (T messages received in the window)
  and vmc_parse_ms_per_frame (the receiver's time per frame of some 26 messages).

`compare=True` runs each kind a second time with the stream sampling every step
(`TargetStream(per_step=True)`, the loop before frames were converted once), into
`inputs.<kind>.per_step`, back to back in the same process. Plus client.png.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pliant.client.driver import MethodDriver
from pliant.client.motion.pose import MotionSource, Pose
from pliant.client.motion.sampling import TargetStream
from pliant.client.player import Player, PlayerOptions
from pliant.client.sources import LiveVmc, make_source
from pliant.shared.avatar import TIMESTEP
from pliant.shared.config import Method
from pliant.shared.errors import ConfigError
from pliant.shared.protocol.codec import encode
from pliant.shared.protocol.upstream_encoding import UpstreamHistory

KINDS = ("clip", "bvh", "vmc", "threepoint")
TARGET_FACTOR = 3.0
BATCH = 10  # steps per Upstream, as PlayerOptions sends them
BVH = Path("../shared/mocap/bvh/cmu_131_01.bvh")
VMC_WAIT_S = 30.0  # for the sender's first frames (a loaded machine starts slowly)


@dataclass
class Split:
    """Seconds spent per part of the loop."""

    input: float = 0.0
    pose_to_qpos: float = 0.0
    tracker: float = 0.0
    driver: float = 0.0
    encode: float = 0.0
    vmc_parse: float = 0.0


class _TimedSource:
    """A source whose pose reads are timed into a Split and counted (what the stream sees)."""

    def __init__(self, source: Any, split: Split) -> None:
        self._source, self._split = source, split
        self.poses = 0
        self._last: Pose | None = None

    def _timed(self, read: Callable[[], Pose]) -> Pose:
        t = time.perf_counter()
        pose = read()
        self._split.input += time.perf_counter() - t
        if pose is not self._last:
            self.poses += 1
            self._last = pose
        return pose

    def pose_at(self, t: float) -> Pose:
        return self._timed(lambda: self._source.pose_at(t))

    def frame_pose(self, k: int) -> Pose:
        return self._timed(lambda: self._source.frame_pose(k))

    def __getattr__(self, name: str) -> Any:
        """`frame_qpos` where the source has it (three-point), timed as input."""
        if name != "frame_qpos" or not hasattr(self._source, "frame_qpos"):
            raise AttributeError(name)
        read = self._source.frame_qpos

        def frame_qpos(k: int) -> Any:
            t = time.perf_counter()
            q = read(k)
            self._split.input += time.perf_counter() - t
            self.poses += 1
            return q

        return frame_qpos

    @property
    def frame_period(self) -> float:
        return float(self._source.frame_period)

    @property
    def duration(self) -> float:
        return float(self._source.duration)


def _timed_method(obj: Any, name: str, add: Callable[[float], None]) -> None:
    """Replace obj.name by a wrapper that adds each call's wall time [s]."""
    inner = getattr(obj, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            add(time.perf_counter() - t)

    setattr(obj, name, wrapper)


def run_kind(source: MotionSource, seconds: float, per_step: bool = False) -> dict[str, Any]:
    """The client loop over `seconds` of motion from `source`; one inputs.<kind> entry."""
    player = Player("ws://127.0.0.1:1/unused", source, PlayerOptions(method=Method.PLIANT))
    avatar = player.avatar
    drv = MethodDriver(avatar, Method.PLIANT, source, TIMESTEP, use_target_velocity=True)
    if per_step:
        drv.stream = TargetStream(source, avatar, TIMESTEP, per_step=True)
    player.driver = drv  # what Player.batch runs, as after a join
    split = Split()
    timed: Any = _TimedSource(source, split)  # stands in for the source: framed or not
    drv.stream.source = timed
    if getattr(drv.stream, "framed", None) is not None:  # (absent before frames were kept)
        drv.stream.framed = timed
    stream_s = [0.0]
    next_s = [0.0]
    measuring = [False]

    def add_stream(dt: float) -> None:
        stream_s[0] += dt

    def add_tracker(dt: float) -> None:
        split.tracker += dt

    def add_next(dt: float) -> None:
        next_s[0] += dt

    parse_in_loop = [0.0]  # parsed by the loop's own thread (inside its input time)

    def add_parse(dt: float) -> None:
        if measuring[0]:
            split.vmc_parse += dt
            if threading.current_thread() is threading.main_thread():
                parse_in_loop[0] += dt

    _timed_method(drv.stream, "at_step", add_stream)
    assert drv.tracker is not None
    _timed_method(drv.tracker, "step", add_tracker)
    _timed_method(drv, "next", add_next)
    receiver = source.receiver if isinstance(source, LiveVmc) else None
    if receiver is not None:
        _timed_method(receiver, "handle_datagram", add_parse)
    frames0 = 0 if receiver is None else receiver.stats.frames
    history = UpstreamHistory()
    n_batches = max(1, round(seconds / (BATCH * TIMESTEP)))
    nbytes = 0
    measuring[0] = True
    t0 = time.perf_counter()
    for _ in range(n_batches):
        msg = player.batch(BATCH)
        te = time.perf_counter()
        nbytes += len(encode(msg, upstream=history))
        split.encode += time.perf_counter() - te
    wall = time.perf_counter() - t0
    measuring[0] = False
    steps = n_batches * BATCH
    split.input -= parse_in_loop[0]  # counted as vmc_parse
    split.pose_to_qpos = stream_s[0] - split.input - parse_in_loop[0]
    split.driver = next_s[0] - stream_s[0] - split.tracker
    busy = wall + split.vmc_parse - parse_in_loop[0]  # a receiver thread's, on top
    out: dict[str, Any] = {
        "steps": steps,
        "sim_s": steps * TIMESTEP,
        "wall_s": wall,
        "realtime_factor": steps * TIMESTEP / busy,
        "input_frames": timed.poses,
        "bytes_per_s": nbytes / (steps * TIMESTEP),
        "split_ms_per_step": {k: v * 1e3 / steps for k, v in asdict(split).items()},
        "loop_other_ms_per_step": (wall - next_s[0] - split.encode) * 1e3 / steps,
    }
    if receiver is not None:
        out["vmc_frames"] = frames = receiver.stats.frames - frames0
        out["vmc_malformed"] = receiver.stats.malformed
        out["vmc_parse_ms_per_frame"] = split.vmc_parse * 1e3 / max(frames, 1)
        out["vmc_parsed_in_loop"] = parse_in_loop[0] > 0
    return out


def _vmc() -> tuple[LiveVmc, subprocess.Popen[bytes]]:
    from pliant.shared.avatar import build_avatar

    source = make_source("vmc:127.0.0.1:0", build_avatar())
    assert isinstance(source, LiveVmc)
    port = source.receiver.address[1]
    sender = subprocess.Popen(
        [sys.executable, "-m", "pliant.bench.client_vmc_sender", "--port", str(port)],
        stdout=subprocess.DEVNULL,
    )
    if not source.receiver.wait_for_frames(3, VMC_WAIT_S):
        sender.kill()
        sender.wait()
        source.close()
        raise ConfigError(f"the VMC sender sent no frame in {VMC_WAIT_S} s")
    return source, sender


def run(
    out_dir: Path,
    seconds: float = 4.0,
    kinds: tuple[str, ...] = KINDS,
    *,
    bvh: Path = BVH,
    compare: bool = False,
) -> dict[str, Any]:
    """Every kind in `kinds` for `seconds` of motion; writes client.json and client.png."""
    from pliant.shared.avatar import build_avatar

    for k in kinds:
        if k not in KINDS:
            raise ConfigError(f"unknown input kind {k!r}; choose from {KINDS}")
    if "bvh" in kinds and not bvh.is_file():
        raise ConfigError(f"--bvh {bvh}: no such file")
    if not (np.isfinite(seconds) and 0 < seconds <= 600):
        raise ConfigError(f"seconds = {seconds!r} must be in (0, 600]")
    avatar = build_avatar()
    specs = {"clip": "clip:dance", "bvh": f"file:{bvh}", "threepoint": "threepoint:wave"}
    inputs: dict[str, Any] = {}
    for kind in kinds:
        runs = [False, True] if compare else [False]
        result: dict[str, Any] = {}
        for per_step in runs:
            if kind == "vmc":
                source, sender = _vmc()
                try:
                    r = run_kind(source, seconds, per_step)
                finally:
                    sender.kill()
                    sender.wait()
                    source.close()
                spec = "vmc (python-osc sender, 60 Hz, clip:dance)"
            else:
                spec = specs[kind]
                r = run_kind(make_source(spec, avatar), seconds, per_step)
            if per_step:
                result["per_step"] = r
            else:
                result.update(spec=spec, **r)
        inputs[kind] = result
    report = {
        "timestep_s": TIMESTEP,
        "seconds": seconds,
        "target_realtime_factor": TARGET_FACTOR,
        "load_average": list(os.getloadavg()),
        "cpus": os.cpu_count(),
        "versions": {
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "numpy": np.__version__,
        },
        "split_keys": [f.name for f in fields(Split)],
        "inputs": inputs,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "client.json").write_text(json.dumps(report, indent=2))
    from pliant.bench.client_plot import plot

    plot(out_dir / "client.png", report)
    return report
