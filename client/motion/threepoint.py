"""Three-point VR input (headset and two controllers) to joint targets by inverse kinematics.

The paper's VR avatars follow a headset and two hand controllers through
Final IK; here mink (differential IK on MuJoCo, QP solved by daqp) does the
same. The samples and the device sites are in `threepoint_devices` (re-exported
here), the synthetic tracks in `threepoint_tracks`.

The legs are not tracked: they stay at the standing pose (frozen exactly as
an equality constraint). The hips keep under the head horizontally, turn
with the head's yaw and stay upright; they go down only when the eyes drop
more than `crouch_slack` below standing height (bending explains the first
part of a drop, crouching the rest).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import Pose
from pliant.client.motion.qpos_pose import qpos_to_pose
from pliant.client.motion.threepoint_devices import (
    DEVICES,
    SITES,
    ThreePointSample,
    site_model,
    sites_sample,
    standing_qpos,
)
from pliant.client.motion.threepoint_tracks import ScriptedThreePoint
from pliant.shared.avatar import AvatarModel
from pliant.shared.rotations import quat_from_axis_angle, quat_mul, quat_to_mat

__all__ = [
    "DEVICES",
    "SITES",
    "IKCosts",
    "ScriptedThreePoint",
    "ThreePointIK",
    "ThreePointMotion",
    "ThreePointSample",
    "scripted_three_point",
    "site_model",
    "sites_sample",
    "standing_qpos",
]

Array = npt.NDArray[np.float64]
LEG_BONES = ("UpperLeg", "LowerLeg", "Foot", "Toes")
#: IK solutions kept: a warm-started solve depends on the one before it, so a tick solved
#: again after it left the cache could differ; `TargetStream` reads up to 2 ticks back
#: and about 8 ahead of its step (the feet's stance, `plant`).
_TICKS_KEPT = 32


@dataclass(frozen=True)
class IKCosts:
    """Task weights (1 m of position error weighs like 1 rad of orientation error)."""

    head_position: float = 3.0  # the view comes first
    head_orientation: float = 1.5
    hand_position: float = 1.0
    hand_orientation: float = 0.3
    root_position: tuple[float, float, float] = (1.0, 1.0, 2.0)  # hips x, y, z
    root_orientation: tuple[float, float, float] = (2.0, 2.0, 0.1)  # roll, pitch, yaw
    posture: float = 0.005  # toward the standing pose, per rad
    lm_damping: float = 0.5  # hand tasks, tames unreachable targets


class ThreePointIK:
    """Differential IK from three device poses to joint targets (nv,), warm-started.

    Args:
        avatar: the avatar; the IK owns its own MjModel/MjData with device sites.
        eye_offset, palm_fraction: where the devices sit on the body (see `site_model`).
        rate: device sample rate [Hz]; one solve per sample.
        iterations: IK steps per solve.
        max_speed: joint speed limit [rad/s] of every tracked hinge (root slides: 1/5 of it, m/s).
        crouch_slack: eye drop below standing [m] absorbed by bending before the hips go down.
        reach_slack: a hand target farther than the arm's reach plus this [m] from the
            shoulder is pulled in along the line to it: the arm points at it, the body
            leans at most a little.
        costs: task weights.
        standing: (nv,) posture target and start pose; default `standing_qpos` (arms lowered,
            elbows bent: the T pose's straight elbow sits on its limit, where IK stalls).
    """

    def __init__(
        self,
        avatar: AvatarModel,
        *,
        eye_offset: tuple[float, float, float] = (0.08, 0.0, 0.10),
        palm_fraction: float = 0.35,
        rate: float = 60.0,
        iterations: int = 1,
        max_speed: float = 15.0,
        crouch_slack: float = 0.12,
        reach_slack: float = 0.05,
        costs: IKCosts | None = None,
        standing: Array | None = None,
    ) -> None:
        c = costs or IKCosts()
        self.avatar = avatar
        self.model = site_model(avatar, eye_offset, palm_fraction)
        self.configuration = mink.Configuration(self.model)
        self.data = self.configuration.data
        self.iterations = iterations
        self.dt = 1.0 / (rate * iterations)
        self.crouch_slack = crouch_slack
        self.reach_slack = reach_slack
        self.legs = np.array([d.bone.endswith(LEG_BONES) for d in avatar.dofs])
        self.head = mink.FrameTask("head_eye", "site", c.head_position, c.head_orientation)
        self.hands = [
            mink.FrameTask(n, "site", c.hand_position, c.hand_orientation, lm_damping=c.lm_damping)
            for n in SITES[1:]
        ]
        self.root = mink.FrameTask("hips", "body", c.root_position, c.root_orientation)
        weights = np.where(self.legs, 0.0, c.posture)
        weights[:6] = 0.0
        self.posture = mink.PostureTask(self.model, cost=weights)
        self.standing = standing_qpos(avatar) if standing is None else standing
        self.posture.set_target(self.standing)
        self.tasks = [self.head, *self.hands, self.root, self.posture]
        self.freeze = mink.DofFreezingTask(self.model, [int(i) for i in np.flatnonzero(self.legs)])
        speeds = {
            d.name: max_speed / 5.0 if d.kind == "slide" else max_speed
            for d, leg in zip(avatar.dofs, self.legs, strict=True)
            if not leg
        }
        self.limits = [mink.ConfigurationLimit(self.model), mink.VelocityLimit(self.model, speeds)]
        # at the T pose: the eyes relative to the hips, each arm's reach (shoulder to palm)
        self._fk = data = mujoco.MjData(self.model)
        rest = sites_sample(self.model, data, avatar.rest_qpos())
        self._eye_from_hips = rest.head_pos - avatar.root_rest_position()
        self._shoulders = [self.model.body(f"{s}UpperArm").id for s in ("left", "right")]
        self._reach = [
            float(np.linalg.norm(p - data.xpos[b]))
            for (p, _), b in zip(rest.site_targets()[1:], self._shoulders, strict=True)
        ]
        self.reset()

    @property
    def q(self) -> Array:
        """The current solution (nv,): joint targets, clamped to the joint ranges."""
        return np.asarray(self.data.qpos, dtype=np.float64).copy()

    def reset(self, q: Array | None = None) -> None:
        """Restart from q (nv,), default the standing pose; the legs go to the standing pose."""
        q0 = self.standing.copy() if q is None else np.array(q, dtype=np.float64)
        q0[self.legs] = self.standing[self.legs]
        self.configuration.update(self.avatar.clamp(q0))

    def root_target(self, sample: ThreePointSample) -> tuple[Array, float]:
        """Hips target for a sample: world position (3,) [m] and yaw [rad]."""
        r = quat_to_mat(sample.head_quat)
        fwd = r[:, 0] + r[:, 2]  # forward, robust to looking down
        yaw = math.atan2(fwd[1], fwd[0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        off = self._eye_from_hips
        pos = sample.head_pos - np.array([cy * off[0] - sy * off[1], sy * off[0] + cy * off[1], 0])
        rest = self.avatar.root_rest_position()
        drop = rest[2] + off[2] - sample.head_pos[2]
        pos[2] = rest[2] - max(0.0, drop - self.crouch_slack)
        return pos, yaw

    def solve(self, sample: ThreePointSample) -> Array:
        """Joint targets (nv,) for one sample: `iterations` IK steps from the last solution."""
        targets = sample.site_targets()
        for k, b in enumerate(self._shoulders):  # out of reach: aim at it, do not drag the body
            d = targets[k + 1][0] - self.data.xpos[b]
            n = float(np.linalg.norm(d))
            if n > self._reach[k] + self.reach_slack:
                r = (self._reach[k] + self.reach_slack) / n
                targets[k + 1] = (self.data.xpos[b] + r * d, targets[k + 1][1])
        for task, (p, quat) in zip([self.head, *self.hands], targets, strict=True):
            task.set_target(mink.SE3(np.concatenate([quat, p])))
        pos, yaw = self.root_target(sample)
        self.root.set_target(mink.SE3(np.concatenate([quat_from_axis_angle((0, 0, 1), yaw), pos])))
        for _ in range(self.iterations):
            v = mink.solve_ik(
                self.configuration,
                self.tasks,
                self.dt,
                solver="daqp",
                damping=1e-4,
                limits=self.limits,
                constraints=[self.freeze],
            )
            q = self.avatar.clamp(self.configuration.integrate(v, self.dt))
            q[self.legs] = self.standing[self.legs]
            self.configuration.update(q)
        return self.q

    def site_poses(self) -> ThreePointSample:
        """The devices' poses that the current solution reaches."""
        return sites_sample(self.model, self._fk, self.q)

    def pose_error(self, sample: ThreePointSample) -> Array:
        """(3,) distance [m] of head_eye, left_palm, right_palm from the sample's positions."""
        reached = self.site_poses().site_targets()
        return np.array(
            [
                np.linalg.norm(a[0] - b[0])
                for a, b in zip(reached, sample.site_targets(), strict=True)
            ]
        )

    def orientation_error(self, sample: ThreePointSample) -> Array:
        """(3,) rotation angle [rad] between the reached and the sampled device orientations."""
        reached = self.site_poses().site_targets()
        out = []
        for (_, qa), (_, qb) in zip(reached, sample.site_targets(), strict=True):
            w = abs(quat_mul(np.array([qa[0], *(-qa[1:])]), qb)[0])
            out.append(2.0 * math.acos(min(1.0, w)))
        return np.array(out)


class ThreePointMotion:
    """Joint targets from a three-point track: one IK solve per device tick, linear in between.

    samples: t [s] -> ThreePointSample. Times are sampled on the grid k / rate
    (give `ik` the same rate: it sets the velocity limit's step); the recent
    ticks are cached, so a monotonic reader solves each tick once. `pose_at`
    makes it a MotionSource for `TargetStream`; `qpos_at` avoids the Euler
    round trip, which is inexact where an upper arm's twist reaches +/-90 deg.
    """

    def __init__(
        self,
        samples: Callable[[float], ThreePointSample],
        avatar: AvatarModel,
        ik: ThreePointIK | None = None,
        rate: float = 60.0,
        duration: float = math.inf,
    ) -> None:
        self.samples = samples
        self.avatar = avatar
        self.ik = ik or ThreePointIK(avatar, rate=rate)
        self.rate = rate
        self._duration = duration
        self._cache: dict[int, Array] = {}

    @property
    def duration(self) -> float:
        return self._duration

    def _tick(self, k: int) -> Array:
        q = self._cache.get(k)
        if q is None:
            q = self.ik.solve(self.samples(k / self.rate))
            if len(self._cache) >= _TICKS_KEPT:
                self._cache.pop(next(iter(self._cache)))
            self._cache[k] = q
        return q

    def qpos_at(self, t: float) -> Array:
        """Joint targets (nv,) at time t [s]."""
        x = max(t, 0.0) * self.rate
        k = math.floor(x)
        u = x - k
        qa = self._tick(k)
        if u < 1e-9:
            return qa.copy()
        out: Array = (1.0 - u) * qa + u * self._tick(k + 1)
        return out

    def pose_at(self, t: float) -> Pose:
        return qpos_to_pose(self.avatar, self.qpos_at(t))

    @property
    def frame_period(self) -> float:
        """[s] between device ticks (a `FramedSource`: `TargetStream` converts ticks only)."""
        return 1.0 / self.rate

    def frame_pose(self, k: int) -> Pose:
        return qpos_to_pose(self.avatar, self._tick(max(k, 0)))

    def frame_qpos(self, k: int) -> Array:
        """Joint targets (nv,) of tick k (what `TargetStream` reads: no Euler round trip)."""
        return self._tick(max(k, 0)).copy()


def scripted_three_point(kind: str, avatar: AvatarModel | None = None) -> ScriptedThreePoint:
    """A synthetic track ("wave", "reach", "nod"): t [s] -> ThreePointSample (threepoint_tracks)."""
    return ScriptedThreePoint(kind) if avatar is None else ScriptedThreePoint(kind, avatar)
