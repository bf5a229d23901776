"""A per-client jitter buffer: from Upstream batches, as they arrive, to one record per
main-simulation tick. Pure: every time is passed in.

The record for tick T is the one of client step s = T - lag. A record of step s that
arrives at (fractional) tick a has transit x = a - s; it is on time if x <= lag. Per batch
the buffer measures x of the batch's first record (the one needed earliest), keeps an
exponentially weighted mean and variance of it, and aims at

    target_lag = ceil(mean + clamp(margin * stddev, min_margin, max_margin))     [steps]

The lag moves one step at a time toward the target: up at most every `grow_interval`
ticks (one record is played twice), down at most every `shrink_interval` ticks (one is
skipped). That also absorbs drift between the client's and the server's step clocks.
A lag more than `excess` steps above its target (the buffer holds more than it needs)
comes down every `fast_shrink_interval` ticks instead: after a stall the lag is back
within about a second, by skipping records, never by a reset.

A stall (of the link, or of either end's loop) delivers its batches late and together.
Their transits are a spike, not the link's delay (a playout-delay controller's "spike
mode"): a batch whose transit is off the mean by more than max(spike * stddev,
min_spike) is left out of the averages (so is one far below it: a room that stalled and
catches up reads early arrivals), so that a stall does not raise the target at all,
unless such batches keep arriving for `spike_hold` seconds (of arrival time: a stall's
burst arrives within moments), which is a lasting change of the delay: those enter the
averages as usual.

A missing record: the last one is held for `hold_steps` ticks (HOLDING), then its
torques fade linearly to zero over `decay_steps` ticks (DECAYING), then the targets are
held with zero torque (STARVED): the avatar falls back to PD tracking alone. Before any
record arrived `pop` returns None. After `resync_after` starved ticks, or when the client's
step counter jumps, the lag is anchored afresh on the next batch.

Latency cost: a record waits lag - x ticks; on average about (n - 1) / 2 steps of batching
plus margin * stddev of jitter plus the rounding up (docs/protocol.md, "Jitter buffer").
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.shared.config import KStiff
from pliant.shared.errors import ConfigError
from pliant.shared.protocol.messages import Upstream

Array = npt.NDArray[np.float64]


class PlayoutStatus(enum.Enum):
    PLAYING = "playing"  # the record for this tick is here
    HOLDING = "holding"  # it is not: the last record is repeated
    DECAYING = "decaying"  # still not: the last record, torques fading to zero
    STARVED = "starved"  # the last targets with zero torques (None if nothing ever came)


@dataclass(frozen=True, eq=False)
class Record:
    """One client tracking step."""

    targets: Array  # (nq,)
    k_stiff: KStiff  # checked on arrival (check_upstream_k_stiff)
    torques: Array | None = None  # (nv,), None in thin mode
    target_velocities: Array | None = None  # (nq,)


def records_of(msg: Upstream) -> list[Record]:
    """The batch's records, in step order (array rows are views, not copies)."""
    return [
        Record(
            msg.targets[i],
            KStiff(float(msg.k_stiff[i])),
            None if msg.torques is None else msg.torques[i],
            None if msg.target_velocities is None else msg.target_velocities[i],
        )
        for i in range(msg.n)
    ]


@dataclass(frozen=True)
class JitterStats:
    status: PlayoutStatus
    lag: int  # [steps] client step = server tick - lag
    target_lag: int  # [steps]
    slack: float  # [steps] lag - mean transit of a batch's first record
    jitter: float  # [steps] standard deviation of that transit
    mean_wait: float  # [s] how long played records waited in the buffer, on average
    buffered: int
    counts: dict[str, int] = field(default_factory=dict)
    # played, held, decayed, starved, late, skipped, repeated, missing, duplicate, resyncs


_NO_STEP = 2**62  # later than any step: `_oldest` of an empty buffer

_COUNTS: tuple[str, ...] = ("played", "held", "decayed", "starved", "late", "skipped")
_COUNTS += ("repeated", "missing", "duplicate", "resyncs")


class JitterBuffer:
    def __init__(
        self,
        timestep: float,
        *,
        hold_steps: int = 25,
        decay_steps: int = 50,
        margin: float = 4.0,
        min_margin: float = 1.0,
        max_margin: float = 150.0,
        alpha: float = 1 / 32,
        initial_jitter: float = 2.0,
        grow_interval: int = 10,
        shrink_interval: int = 50,
        excess: int = 4,
        fast_shrink_interval: int = 2,
        spike: float = 3.0,
        min_spike: float = 2.0,
        spike_hold: float = 0.25,
        capacity: int = 1024,
        resync_after: int = 500,
    ):
        """timestep: [s] of the main simulation (and nominally of the client's steps);
        steps and ticks below are counts of it. alpha: weight of a batch in the averages."""
        if not 0 < timestep <= 1:
            raise ConfigError(f"timestep must be in (0, 1] s, got {timestep}")
        if hold_steps < 0 or decay_steps < 1:
            raise ConfigError("hold_steps must be >= 0 and decay_steps >= 1")
        if not (0 < alpha <= 1 and margin >= 0 and 0 <= min_margin <= max_margin):
            raise ConfigError("need 0 < alpha <= 1, margin >= 0, 0 <= min_margin <= max_margin")
        if min(grow_interval, shrink_interval, fast_shrink_interval, capacity, resync_after) < 1:
            raise ConfigError("intervals, capacity and resync_after must be >= 1")
        if excess < 1 or spike <= 0 or min_spike <= 0 or spike_hold < 0:
            raise ConfigError("need excess >= 1, spike > 0, min_spike > 0, spike_hold >= 0")
        self.timestep = timestep
        self.hold_steps = hold_steps
        self.decay_steps = decay_steps
        self.margin = margin
        self.min_margin = min_margin
        self.max_margin = max_margin
        self.alpha = alpha
        self.initial_jitter = initial_jitter
        self.grow_interval = grow_interval
        self.shrink_interval = shrink_interval
        self.excess = excess
        self.fast_shrink_interval = fast_shrink_interval
        self.spike = spike
        self.min_spike = min_spike
        self.spike_hold = spike_hold
        self._spike_since: float | None = None  # arrival [s] of the first batch of a spike
        self.capacity = capacity
        self.resync_after = resync_after
        self._records: dict[int, tuple[Record, float]] = {}  # step -> (record, arrival [s])
        self._oldest = _NO_STEP  # no step in _records is older (a bound: pop scans below it)
        self._pending: list[tuple[int, float]] = []  # (first step, arrival [s]) not yet seen
        self._ref: tuple[int, float] | None = None  # (tick, time [s]) of the last pop
        self._anchored = False
        self._mean = 0.0
        self._var = 0.0
        self._lag = 0
        self._last_slew = -(2**62)
        self._played_step: int | None = None  # client step of the last pop
        self._applied: int | None = None  # client step of the last record played
        self._last: Record | None = None
        self._missing_run = 0
        self._wait = 0.0
        self._waits = 0
        self._status = PlayoutStatus.STARVED
        self._counts = dict.fromkeys(_COUNTS, 0)

    # --- input -------------------------------------------------------------------------

    def push(self, first_step: int, records: list[Record], arrival_time: float) -> None:
        """Records of client steps first_step, first_step + 1, ..., arrived at `arrival_time`
        [s], on the clock that `pop` gets as `now`."""
        if not records:
            return
        last_step = first_step + len(records) - 1
        if (self._anchored and self._missing_run > self.resync_after) or (
            self._played_step is not None
            and (
                first_step > self._played_step + self.capacity
                or last_step < self._played_step - self.capacity
            )
        ):
            self._resync()
        for i, rec in enumerate(records):
            step = first_step + i
            if self._played_step is not None and step <= self._played_step:
                self._counts["late"] += 1
            elif step in self._records:
                self._counts["duplicate"] += 1
            elif self._played_step is None or step <= self._played_step + self.capacity:
                self._records[step] = (rec, arrival_time)
                self._oldest = min(self._oldest, step)
        self._pending.append((first_step, arrival_time))
        if self._ref is not None:
            self._absorb_pending()

    def push_upstream(self, msg: Upstream, arrival_time: float) -> None:
        self.push(msg.first_step, records_of(msg), arrival_time)

    def _resync(self) -> None:
        self._anchored = False
        self._spike_since = None
        self._missing_run = 0
        self._pending.clear()
        self._records.clear()
        self._oldest = _NO_STEP
        self._played_step = None
        self._counts["resyncs"] += 1

    def _absorb_pending(self) -> None:
        assert self._ref is not None
        ref_tick, ref_time = self._ref
        for first_step, arrival in self._pending:
            x = ref_tick + (arrival - ref_time) / self.timestep - first_step
            if not self._anchored:
                self._mean, self._var = x, self.initial_jitter**2
                self._lag = self._target()
                self._anchored = True
                continue
            diff = x - self._mean
            if abs(diff) > max(self.spike * math.sqrt(self._var), self.min_spike):
                if self._spike_since is None:
                    self._spike_since = arrival
                if arrival - self._spike_since < self.spike_hold:
                    continue  # a stall's burst (module doc)
            else:
                self._spike_since = None
            incr = self.alpha * diff
            self._mean += incr
            self._var = (1 - self.alpha) * (self._var + diff * incr)
        self._pending.clear()

    def _target(self) -> int:
        extra = min(self.max_margin, max(self.min_margin, self.margin * math.sqrt(self._var)))
        return math.ceil(self._mean + extra)

    # --- output ------------------------------------------------------------------------

    def pop(self, server_tick: int, now: float) -> tuple[Record | None, PlayoutStatus]:
        """The record to apply at main-simulation tick `server_tick`, at time `now` [s]."""
        self._ref = (server_tick, now)
        self._absorb_pending()
        if not self._anchored:
            return self._miss()
        self._slew(server_tick)
        step = server_tick - self._lag
        previous = self._played_step
        stale = []
        if self._oldest < step:  # something is older than this step: drop it
            stale = [s for s in self._records if s < step]
            for s in stale:
                del self._records[s]
            self._oldest = min(self._records, default=_NO_STEP)
        self._counts["skipped"] += len(stale)
        if previous is not None and self._last is not None:
            self._counts["missing"] += max(0, step - previous - 1 - len(stale))
        self._played_step = step
        if previous is not None and step == previous:
            self._counts["repeated"] += 1
            if self._missing_run or self._last is None:
                return self._miss()
            self._counts["played"] += 1
            return self._last, self._status
        found = self._records.pop(step, None)
        if found is not None and step == self._oldest:
            self._oldest = step + 1  # still a bound: whatever is left is newer
        if found is None:
            if self._last is not None:
                self._counts["missing"] += 1
            return self._miss()
        record, arrival = found
        self._applied = step
        self._waits += 1
        self._wait += (now - arrival - self._wait) / min(self._waits, 256)
        self._last = record
        self._missing_run = 0
        self._counts["played"] += 1
        self._status = PlayoutStatus.PLAYING
        return record, self._status

    def _slew(self, tick: int) -> None:
        target = self._target()
        if target > self._lag and tick - self._last_slew >= self.grow_interval:
            self._lag += 1
            self._last_slew = tick
        elif target < self._lag and tick - self._last_slew >= (
            self.fast_shrink_interval if self._lag > target + self.excess else self.shrink_interval
        ):
            self._lag -= 1
            self._last_slew = tick

    def _miss(self) -> tuple[Record | None, PlayoutStatus]:
        self._missing_run += 1
        k = self._missing_run
        last = self._last
        if last is None:
            self._status = PlayoutStatus.STARVED
        elif k <= self.hold_steps:
            self._status = PlayoutStatus.HOLDING
        elif k < self.hold_steps + self.decay_steps:
            self._status = PlayoutStatus.DECAYING
            factor = 1.0 - (k - self.hold_steps) / self.decay_steps
            last = _scaled(last, factor)
        else:
            self._status = PlayoutStatus.STARVED
            last = _scaled(last, 0.0)
        name = {"holding": "held", "decaying": "decayed", "starved": "starved"}
        self._counts[name[self._status.value]] += 1
        return last, self._status

    @property
    def applied_step(self) -> int | None:
        """The client step of the record last played (what `pop` returned as PLAYING;
        held, decayed or repeated ticks leave it): the Snapshot's `echo`. None before any."""
        return self._applied

    def stats(self) -> JitterStats:
        return JitterStats(
            status=self._status,
            lag=self._lag,
            target_lag=self._target() if self._anchored else self._lag,
            slack=self._lag - self._mean if self._anchored else 0.0,
            jitter=math.sqrt(self._var),
            mean_wait=self._wait,
            buffered=len(self._records),
            counts=dict(self._counts),
        )


def _scaled(record: Record, factor: float) -> Record:
    changes: dict[str, Any] = {}
    if record.torques is not None:
        changes["torques"] = record.torques * factor
    return replace(record, **changes) if changes else record
