"""The client step: one avatar's command for the next step, as the server will apply it.

What a performer's client computes each step, and the one loop that `Player`, the bots
and the benchmarks all run: sample the motion source, put the target, its velocity and
k_stiff on the wire's fixed-point grid (`UpstreamEncoding`: 2^-11 rad, 2^-7 rad/s,
2^-8), then, for PLIANT in full mode, step the tracking simulation on the performer's
own (unrounded) target and velocity, compute its feedforward torque against the main
servos on the grid's target (what the server's servos get), clamp it to the avatar's
bounds as the server clamps it and put it on the grid too (2^-4 N m), carrying each
step's rounding into the next (error feedback): the torque the server applies then adds
up to the tracking simulation's within half a step at all times, instead of drifting by
a rounding error each step. Over the hug actor's motion in free space through the codec
(a probe, 1-3 s), the main simulation followed the tracking simulation to 1.1e-5 rad RMS
with the feedback, 6.8e-5 with plain rounding; 5.2e-6 with no quantisation at all.

The tracking simulation used to follow the grid's target itself: a moving target
crosses a grid line (0.49 mrad or mm) every few steps, the x1000 servos followed each
such stair, and the torque (the root's force most) jumped by up to hundreds of newtons
from one step to the next. On the bundled clips that was most of the Upstream: the
punch 56 kB/s (torques 779 bytes of a 10-record batch), now 41 (475); the walk 54 ->
38; `pliant bench motion` the same to 3e-6 rad (fidelity 5.2e-5 and 5.2e-5 on the
walk, RMS, max and slips within 0.3 deg and 2.3 mm/s).

The server decodes the same numbers bit for bit (encoding a value on the grid is
lossless), so the two ends act on the same command, and a benchmark that feeds
`StepCommand`s to a local `MainSimulation` measures the loop the client ships.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import MotionSource
from pliant.client.motion.sampling import TargetStream
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import UNIT_K_STIFF, KStiff, Method
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.protocol import UpstreamEncoding
from pliant.shared.protocol.upstream_encoding import (
    COLUMN_MIN_BITS,
    MAX_BITS,
    Bits,
    column_offsets,
    quantise,
)

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StepCommand:
    """One step's command, every value on the wire's grid.

    Attributes:
        step: the client's step index.
        target: (nv,) servo targets [rad | m].
        torque: (nv,) feedforward torque [N m | N]; None unless this client tracks (PLIANT,
            full mode).
        k_stiff: the main gains' multiplier.
        target_velocity: (nv,) [rad/s | m/s].
        tracking_q: (nv,) the tracking simulation's state before the step (what the main
            simulation reproduces in free space); None unless this client tracks.
        clamped: whether the tracking torque had to be clamped to the avatar's torque
            bounds (the main simulation then cannot reproduce the tracking one).
    """

    step: int
    target: Array
    torque: Array | None
    k_stiff: KStiff
    target_velocity: Array
    tracking_q: Array | None
    clamped: bool = False


def on_grid(x: Array, bits: Bits, field: str) -> Array:
    """x rounded to the fixed-point grid of step 2^-bits (one for all, or one per column),
    as the Upstream codec rounds it (ProtocolError naming `field` if it is beyond the
    codec's range)."""
    scale = np.ldexp(1.0, -np.asarray(bits, dtype=np.int64))
    out: Array = quantise(x, bits, field).astype(np.float64) * scale
    return out


#: The torque step of a DoF whose main servo damps with kv [N m s/rad or N s/m]:
#: kv / TORQUE_STEP_PER_KV, the nearest power of two (2^-20 to 2^8), so that a step of any
#: DoF's torque makes the same velocity error (step / kv) and so about the same error of
#: the motion. The punch (`bench.motion.run_clip`, 2.1 s beside the floor, fidelity as
#: main against tracking simulation) measured 3.6e-4 rad RMS at 1 and 7.1e-4 at 0.5, for
#: 6.2 and 5.6 kB/s of torques (the uniform 2^-4 N m: 5.3e-5 rad, 24 kB/s); the budget
#: over the network is 2e-3.
TORQUE_STEP_PER_KV = 0.5
#: The targets of a tracked avatar: 2^-6 rad for the joints and 2^-10 for the root's six
#: (m and rad). The main servos' stairs on that grid (kp times a step: 0.16 N m at kp 10,
#: 4.9 N at the root's 5000) are within the torque's steps, and the torque cancels them.
#: The root at 2^-8 (3.9 mm) cost the punch 0.13 kB/s less for the same fidelity in
#: `bench motion` (7.1e-4 rad), but 3e-4 rad more through the room's records path
#: (tests/client/test_upstream_budget.py).
TRACKED_TARGET_BITS, ROOT_TARGET_BITS, ROOT_DOFS = 6, 10, 6
#: The target velocities of a tracked avatar (the main simulation uses them only to
#: resynchronise after a stall, `server/records.py`): 1 rad/s, 0.5 at most off.
TRACKED_VELOCITY_BITS = 0


def tracking_encoding(avatar: AvatarModel) -> UpstreamEncoding:
    """The Upstream encoding of a client that runs the tracking simulation (PLIANT, full
    mode): since its torque cancels the main servos' own error on the grid's target, what
    moves the avatar off the tracking simulation is only the torque's rounding, so every
    DoF gets the torque step that has the same effect on its motion (`TORQUE_STEP_PER_KV`,
    from the gains the Welcome carries), coarse targets and velocities, and the torques
    and velocities predicted by first differences (coarse values dither, and a dithering
    column costs less so)."""
    base = UpstreamEncoding()
    lo, hi = COLUMN_MIN_BITS - base.torque_bits, MAX_BITS - base.torque_bits
    torque = column_offsets(avatar.kv, TORQUE_STEP_PER_KV / (1 << base.torque_bits), lo, hi)
    n_root = min(ROOT_DOFS, avatar.nv)
    targets = (ROOT_TARGET_BITS - TRACKED_TARGET_BITS,) * n_root + (0,) * (avatar.nv - n_root)
    return UpstreamEncoding(
        target_bits=TRACKED_TARGET_BITS,
        torque_bits=base.torque_bits,
        velocity_bits=TRACKED_VELOCITY_BITS,
        stiffness_bits=base.stiffness_bits,
        order=2,
        torque_order=1,
        velocity_order=1,
        target_offsets=targets,
        torque_offsets=torque,
    )


def k_stiff_on_grid(k: KStiff, bits: int) -> KStiff:
    """k_stiff rounded to the grid of step 2^-bits, as the codec rounds it: still a
    KStiff, since both ends of the range are integers and so on every grid."""
    return KStiff(float(np.floor(k * float(1 << bits) + 0.5)) / float(1 << bits))


class MethodDriver:
    """Samples the motion and, for PLIANT with `tracks`, runs the tracking simulation.

    `tracks=False` is a thin client (the server runs the tracking simulation) or a method
    without feedforward: then `torque` is None. `use_target_velocity` defaults to what
    the client ships (`PlayerOptions`): the tracker's servo damps the error velocity
    (beyond the paper, which damps the velocity itself: `PliantTracker`'s default).
    Without it a clip's tracking torque fights the motion (the bundled punch: 430 N m
    at an ankle, 36 resets in 3 s of the main simulation; with it 12 N m, none)."""

    def __init__(
        self,
        avatar: AvatarModel,
        method: Method,
        source: MotionSource,
        timestep: float,
        *,
        use_target_velocity: bool = True,
        tracks: bool = True,
        encoding: UpstreamEncoding | None = None,
    ) -> None:
        self.avatar = avatar
        self.method = method
        self.stream = TargetStream(source, avatar, timestep)
        self.tracker = (
            PliantTracker(avatar, use_target_velocity=use_target_velocity)
            if method is Method.PLIANT and tracks
            else None
        )
        if encoding is None:  # a tracking client's torque makes coarse steps exact
            encoding = UpstreamEncoding() if self.tracker is None else tracking_encoding(avatar)
        self.encoding = encoding
        self.step_index = 0
        self._torque_residual = np.zeros(avatar.nv)  # rounding carried to the next step
        q0, _ = self.stream.at(0.0)
        self.initial_qpos = on_grid(q0, self.encoding.bits("targets"), "target")
        if self.tracker is not None:
            self.tracker.reset(self.initial_qpos)

    def next(self, k_stiff: KStiff = UNIT_K_STIFF) -> StepCommand:
        """The command for the next step, under the performer's k_stiff."""
        e = self.encoding
        i = self.step_index
        q, qd = self.stream.at_step(i)
        target = on_grid(q, e.bits("targets"), "target")
        velocity = on_grid(qd, e.bits("target_velocities"), "target velocity")
        k = k_stiff_on_grid(k_stiff, e.stiffness_bits)
        torque = tracking_q = None
        clamped = False
        if self.tracker is not None:
            tracking_q = self.tracker.tracking.data.qpos.copy()
            rec = self.tracker.step(q, k, qd, main_target=target)
            lo, hi = self.avatar.torque_bounds  # as the server clamps it
            clamped = bool(np.any((rec.torque < lo) | (rec.torque > hi)))
            want = np.minimum(np.maximum(rec.torque, lo), hi) + self._torque_residual
            torque = on_grid(want, e.bits("torques"), "torque")
            self._torque_residual = want - torque  # (nv,) |.| <= half a step [N m]
        self.step_index += 1
        return StepCommand(i, target, torque, k, velocity, tracking_q, clamped)

    def skip(self, steps: int) -> None:
        """Leave out the next `steps` steps (a client behind its clock keeps to it, as the
        browser performer does): the next command is for step_index + steps. The tracking
        simulation is put on that step's target, moving at its velocity, rather than made
        to catch up in one step (at x1000 gains, a torque the main simulation would get)."""
        if steps <= 0:
            return
        self.step_index += steps
        if self.tracker is not None:
            q, qd = self.stream.at_step(self.step_index)
            self.tracker.reset(self.avatar.clamp(q - self.stream.timestep * qd), qd)

    @property
    def tracking_qpos(self) -> Array | None:
        """The tracking simulation's current state (when this driver tracks)."""
        if self.tracker is None:
            return None
        out: Array = self.tracker.tracking.data.qpos.copy()
        return out
