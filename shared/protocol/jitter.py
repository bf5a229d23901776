"""A per-client jitter buffer: from Upstream batches, as they arrive, to one record per
main-simulation tick. Pure: every time is passed in.

The record for tick T is the one of client step s = T - lag. A record of step s that
arrives at (fractional) tick a has transit x = a - s; it is on time if x <= lag. Per batch
the buffer measures x of the batch's first record (the one needed earliest), keeps an
exponentially weighted mean and mean absolute deviation (`dev`, a robust spread: one
outlier moves it by alpha * |diff|, not a stddev's alpha * diff^2) of it, and aims at

    target_lag = min(ceil(mean + clamp(margin * dev, min_margin, max_margin)), cap)  [steps]

The lag cap: `cap = floor(ref + max_lag / timestep)`, where `ref` (the reference transit)
follows the mean down at once and up by at most `max_drift` steps per tick (1 %: twice
the client clock drift the buffer is tested for). The lag never exceeds the cap. A batch
whose transit is beyond it is too late: its records were (or will be) dropped and
counted (`late`; the batch in `beyond_cap`), never applied, and it enters neither the
averages nor a new anchor: an upstream queue (a server that reads a connection ever
later) cannot drag the lag after it. While they are late the player holds, decays, then
falls back to PD; when batches come back on time the stream resumes, without a reset.

The lag moves one step at a time toward the target: up at most every `grow_interval`
ticks (one record is played twice), down at most every `shrink_interval` ticks (one is
skipped). That also absorbs drift between the client's and the server's step clocks.
A lag more than `excess` steps above its target (the buffer holds more than it needs)
comes down every `fast_shrink_interval` ticks instead: after a stall the lag is back
within about a second, by skipping records, never by a reset.

A stall (of the link, or of either end's loop) delivers its batches late and together.
Their transits are a spike, not the link's delay (a playout-delay controller's "spike
mode"): a batch whose transit is off the mean by more than max(spike * dev,
min_spike) is left out of the averages (so is one far below it: a room that stalled and
catches up reads early arrivals), so that a stall does not raise the target at all,
unless such batches keep arriving for `spike_hold` seconds (of arrival time: a stall's
burst arrives within moments), which is a lasting change of the delay: those enter the
averages as usual.

A missing record: the last one is held for `hold_steps` ticks (HOLDING), then its
torques fade linearly to zero over `decay_steps` ticks (DECAYING), then the targets are
held with zero torque (STARVED): the avatar falls back to PD tracking alone. Before any
record arrived `pop` returns None. When the client's step counter jumps (more than
`capacity` steps from the newest step received: a restarted numbering) the lag is
anchored afresh on that batch. Nothing else re-anchors it: not a long starvation (before
the cap, 500 starved ticks re-anchored the lag on whatever came next: a queue's or an
outage's late backlog), so a client must keep to its own step clock (the browser
performer and the bots skip ahead when they fall behind it); within the cap the
reference follows a slow clock drift.

Latency cost: a record waits lag - x ticks; on average about (n - 1) / 2 steps of batching
plus margin * dev of jitter plus the rounding up (docs/protocol.md, "Jitter buffer").
"""

from __future__ import annotations

import enum
import math
from collections import deque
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
    dev: float = 0.0  # [steps] its mean absolute deviation (what the margin multiplies)
    # played, held, decayed, starved, late, skipped, repeated, missing, duplicate, resyncs,
    # beyond_cap (batches whose transit was beyond the cap: their records are late)
    cap: int = 0  # [steps] the most the lag may be (ref + max_lag)
    wait_p50: float = 0.0  # [s] the median wait of the last WAITS played records
    wait_p99: float = 0.0  # [s] and their 99th percentile
    last_batch: tuple[int, float] | None = None  # (first step, arrival [s]) of the newest batch


WAITS = 512  # played records whose waits the stats' percentiles are taken over
_NO_STEP = 2**62  # later than any step: `_oldest` of an empty buffer

_COUNTS: tuple[str, ...] = ("played", "held", "decayed", "starved", "late", "skipped")
_COUNTS += ("repeated", "missing", "duplicate", "resyncs", "beyond_cap")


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
        spike: float = 4.0,
        min_spike: float = 2.0,
        spike_hold: float = 0.25,
        capacity: int = 1024,
        max_lag: float = 0.25,
        max_drift: float = 0.01,
    ):
        """timestep: [s] of the main simulation (and nominally of the client's steps);
        steps and ticks below are counts of it. alpha: weight of a batch in the averages.
        max_lag: [s] the most the lag may exceed the reference transit; max_drift: [steps
        per tick] how fast that reference may rise (module doc)."""
        if not 0 < timestep <= 1:
            raise ConfigError(f"timestep must be in (0, 1] s, got {timestep}")
        if hold_steps < 0 or decay_steps < 1:
            raise ConfigError("hold_steps must be >= 0 and decay_steps >= 1")
        if not (0 < alpha <= 1 and margin >= 0 and 0 <= min_margin <= max_margin):
            raise ConfigError("need 0 < alpha <= 1, margin >= 0, 0 <= min_margin <= max_margin")
        if min(grow_interval, shrink_interval, fast_shrink_interval, capacity) < 1:
            raise ConfigError("intervals and capacity must be >= 1")
        if excess < 1 or spike <= 0 or min_spike <= 0 or spike_hold < 0:
            raise ConfigError("need excess >= 1, spike > 0, min_spike > 0, spike_hold >= 0")
        if not (max_lag > 0 and 0 <= max_drift < 1):
            raise ConfigError("need max_lag > 0 s and 0 <= max_drift < 1 steps per tick")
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
        self.max_lag = max_lag
        self.max_drift = max_drift
        self._max_lag_steps = max_lag / timestep
        self._records: dict[int, tuple[Record, float]] = {}  # step -> (record, arrival [s])
        self._oldest = _NO_STEP  # no step in _records is older (a bound: pop scans below it)
        self._pending: list[tuple[int, float]] = []  # (first step, arrival [s]) not yet seen
        self._ref: tuple[int, float] | None = None  # (tick, time [s]) of the last pop
        self._anchored = False
        self._mean = 0.0
        self._var = 0.0
        self._dev = 0.0
        self._ref_x = 0.0  # [steps] the reference transit the cap is measured from
        self._ref_tick: int | None = None  # the tick `_ref_x` was last moved at
        self._newest: int | None = None  # the newest client step received
        self._lag = 0
        self._last_slew = -(2**62)
        self._played_step: int | None = None  # client step of the last pop
        self._applied: int | None = None  # client step of the last record played
        self._last: Record | None = None
        self._missing_run = 0
        self._wait = 0.0
        self._waits = 0
        self._recent: deque[float] = deque(maxlen=WAITS)  # waits [s] of the last played
        self._last_batch: tuple[int, float] | None = None
        self._status = PlayoutStatus.STARVED
        self._counts = dict.fromkeys(_COUNTS, 0)

    # --- input -------------------------------------------------------------------------

    def push(self, first_step: int, records: list[Record], arrival_time: float) -> None:
        """Records of client steps first_step, first_step + 1, ..., arrived at `arrival_time`
        [s], on the clock that `pop` gets as `now`."""
        if not records:
            return
        last_step = first_step + len(records) - 1
        newest = self._newest
        if self._played_step is not None and (
            first_step > self._played_step + self.capacity
            or (newest is not None and last_step < newest - self.capacity)
        ):
            self._resync()
        self._newest = last_step if self._newest is None else max(self._newest, last_step)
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
        self._last_batch = (first_step, arrival_time)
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
        self._newest = None
        self._counts["resyncs"] += 1

    def _absorb_pending(self) -> None:
        assert self._ref is not None
        ref_tick, ref_time = self._ref
        for first_step, arrival in self._pending:
            x = ref_tick + (arrival - ref_time) / self.timestep - first_step
            if not self._anchored:
                self._mean, self._var, self._dev = x, self.initial_jitter**2, self.initial_jitter
                self._ref_x, self._ref_tick = x, ref_tick
                self._lag = self._target()
                self._anchored = True
                continue
            if x > self._ref_x + self._max_lag_steps:
                self._counts["beyond_cap"] += 1  # too late: no average, no anchor
                continue
            diff = x - self._mean
            if abs(diff) > max(self.spike * self._dev, self.min_spike):
                if self._spike_since is None:
                    self._spike_since = arrival
                if arrival - self._spike_since < self.spike_hold:
                    continue  # a stall's burst (module doc)
            else:
                self._spike_since = None
            incr = self.alpha * diff
            self._mean += incr
            self._var = (1 - self.alpha) * (self._var + diff * incr)
            self._dev += self.alpha * (abs(diff) - self._dev)
        self._pending.clear()

    def _cap(self) -> int:
        return math.floor(self._ref_x + self._max_lag_steps)

    def _target(self) -> int:
        extra = min(self.max_margin, max(self.min_margin, self.margin * self._dev))
        return min(math.ceil(self._mean + extra), self._cap())

    def _follow_ref(self, tick: int) -> None:
        """The reference transit follows the mean: down at once, up by max_drift a tick."""
        if self._ref_tick is None:
            return
        rise = self.max_drift * max(0, tick - self._ref_tick)
        self._ref_x = min(self._mean, self._ref_x + rise)
        self._ref_tick = tick

    # --- output ------------------------------------------------------------------------

    def pop(self, server_tick: int, now: float) -> tuple[Record | None, PlayoutStatus]:
        """The record to apply at main-simulation tick `server_tick`, at time `now` [s]."""
        self._ref = (server_tick, now)
        self._absorb_pending()
        if not self._anchored:
            return self._miss()
        self._follow_ref(server_tick)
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
        self._recent.append(now - arrival)
        self._last = record
        self._missing_run = 0
        self._counts["played"] += 1
        self._status = PlayoutStatus.PLAYING
        return record, self._status

    def _slew(self, tick: int) -> None:
        target = self._target()
        if self._lag > self._cap():  # never above the cap: skip what it takes at once
            self._lag = self._cap()
            self._last_slew = tick
            return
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
    def late_records(self) -> int:
        """How many records arrived after their tick (dropped, never applied): `late`."""
        return self._counts["late"]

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
            dev=self._dev,
            cap=self._cap() if self._anchored else self._lag,
            mean_wait=self._wait,
            wait_p50=_percentile(self._recent, 0.5),
            wait_p99=_percentile(self._recent, 0.99),
            last_batch=self._last_batch,
            buffered=len(self._records),
            counts=dict(self._counts),
        )


def _percentile(values: deque[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _scaled(record: Record, factor: float) -> Record:
    changes: dict[str, Any] = {}
    if record.torques is not None:
        changes["torques"] = record.torques * factor
    return replace(record, **changes) if changes else record
