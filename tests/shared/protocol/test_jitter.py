"""The jitter buffer against simulated clients: steady, jittery, stalled and drifting."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from pliant.shared.errors import ConfigError
from pliant.shared.protocol.jitter import JitterBuffer, PlayoutStatus, Record, records_of
from pliant.shared.protocol.messages import Upstream

DT = 0.002  # [s] both simulations step at 500 Hz
BATCH = 10


def record(step: int) -> Record:
    return Record(targets=np.array([float(step)]), k_stiff=1.0, torques=np.array([10.0]))


@dataclass
class Run:
    buffer: JitterBuffer
    statuses: list[PlayoutStatus] = field(default_factory=list)
    played: list[float] = field(default_factory=list)  # targets[0]: the client step played
    torques: list[float] = field(default_factory=list)
    lags: list[int] = field(default_factory=list)  # [steps] after each pop
    targets: list[int] = field(default_factory=list)  # [steps] the lag it aims at
    caps: list[int] = field(default_factory=list)  # [steps] the most the lag may be

    def after(self, t: float) -> list[PlayoutStatus]:
        return self.statuses[int(t / DT) :]


def simulate(
    duration: float,
    *,
    latency: float = 0.030,
    jitter: Callable[[np.random.Generator], float] = lambda rng: 0.0,
    drift: float = 0.0,
    gap: tuple[float, float] | None = None,
    stall: tuple[float, float] | None = None,
    slow: tuple[float, float, float] | None = None,
    queue: tuple[float, float, float] | None = None,
    seed: int = 0,
    **options: float,
) -> Run:
    """A client stepping at DT / (1 + drift) sends a batch when its last step is done; the
    network delays it by latency + jitter and keeps the order (TCP). No batch is made in
    `gap` (the client stalled). The batches sent in `stall` arrive together at its end
    (a stalled link or loop: TCP delivers them late, in a burst). `slow` = (start, end,
    extra): batches sent in [start, end) take `extra` s longer. `queue` = (start, end,
    rate): an upstream queue that grows by `rate` s a second from start (the server reads
    the connection ever later) and drains at end. The server pops once
    per tick at T * DT; `Run.lags` has the buffer's lag after each pop."""
    rng = np.random.default_rng(seed)
    buffer = JitterBuffer(DT, **options)  # type: ignore[arg-type]
    client_dt = DT / (1.0 + drift)
    arrivals: list[tuple[float, int]] = []
    last_arrival = 0.0
    for first in range(0, int(duration / client_dt), BATCH):
        sent = (first + BATCH) * client_dt
        if gap is not None and gap[0] <= sent < gap[1]:
            continue
        if stall is not None and stall[0] <= sent < stall[1]:
            sent = stall[1]
        extra = slow[2] if slow is not None and slow[0] <= sent < slow[1] else 0.0
        if queue is not None and queue[0] <= sent < queue[1]:
            extra += queue[2] * (sent - queue[0])
        last_arrival = max(last_arrival, sent + latency + extra + jitter(rng))
        arrivals.append((last_arrival, first))
    run = Run(buffer)
    i = 0
    for tick in range(int(duration / DT)):
        now = tick * DT
        while i < len(arrivals) and arrivals[i][0] <= now:
            first = arrivals[i][1]
            buffer.push(first, [record(first + k) for k in range(BATCH)], arrivals[i][0])
            i += 1
        rec, status = buffer.pop(tick, now)
        run.statuses.append(status)
        run.played.append(np.nan if rec is None else float(rec.targets[0]))
        run.torques.append(np.nan if rec is None or rec.torques is None else float(rec.torques[0]))
        stats = buffer.stats()
        run.lags.append(stats.lag)
        run.targets.append(stats.target_lag)
        run.caps.append(stats.cap)
    return run


def test_steady_arrivals_need_little_delay() -> None:
    run = simulate(6.0)
    stats = run.buffer.stats()
    assert all(s is PlayoutStatus.PLAYING for s in run.after(0.5))
    assert stats.slack <= 2.5  # steps beyond the batch's first record's transit
    # A record waits for the rest of its batch ((n - 1) / 2 steps on average) and little else.
    assert stats.mean_wait <= ((BATCH - 1) / 2 + 3) * DT
    assert stats.counts["late"] == 0
    assert np.all(np.diff(run.played[int(0.5 / DT) :]) >= 0)


def test_jittery_arrivals_grow_the_delay_to_cover_them() -> None:
    def jitter(rng: np.random.Generator) -> float:
        return float(rng.uniform(0.0, 0.040))

    steady = simulate(10.0).buffer.stats()
    run = simulate(10.0, jitter=jitter)
    stats = run.buffer.stats()
    assert stats.jitter > 3.0
    assert stats.lag - steady.lag >= 10  # about 20 ms more to cover up to 40 ms of jitter
    late = [s for s in run.after(5.0) if s is not PlayoutStatus.PLAYING]
    assert len(late) / len(run.after(5.0)) < 0.01


def test_gap_holds_then_decays_then_starves_then_recovers() -> None:
    hold, decay = 25, 50
    run = simulate(5.0, gap=(2.0, 2.5), hold_steps=hold, decay_steps=decay)
    statuses = run.statuses
    start = int(2.0 / DT)
    first_miss = next(
        i for i in range(start, len(statuses)) if statuses[i] is not PlayoutStatus.PLAYING
    )
    window = statuses[first_miss : first_miss + hold + decay + 10]
    assert window[:hold] == [PlayoutStatus.HOLDING] * hold
    assert window[hold : hold + decay - 1] == [PlayoutStatus.DECAYING] * (decay - 1)
    assert set(window[hold + decay :]) == {PlayoutStatus.STARVED}
    # The last record is held; its torque fades linearly to zero.
    held = run.played[first_miss - 1]
    assert all(p == held for p in run.played[first_miss : first_miss + hold + decay + 10])
    torques = run.torques[first_miss : first_miss + hold + decay]
    assert torques[:hold] == [10.0] * hold
    assert np.all(np.diff(torques[hold:]) < 0)
    assert run.torques[first_miss + hold + decay + 5] == 0.0
    assert all(s is PlayoutStatus.PLAYING for s in run.after(2.7))


@pytest.mark.parametrize("seconds", [0.1, 0.3, 0.6])
def test_a_stall_does_not_leave_the_lag_high(seconds: float) -> None:
    # The link stalls: the batches of `seconds` arrive late, together. The buffer holds
    # through the gap, drops what came too late, plays the newest again at once, and
    # its lag (its latency) stays where the link's delay puts it: no reset.
    start, latency = 2.0, 0.030
    run = simulate(8.0, latency=latency, stall=(start, start + seconds))
    before = run.lags[int(start / DT) - 1]
    after = run.lags[int((start + seconds + latency) / DT) :]
    assert max(after) <= before + 2, f"lag {before} -> {max(after)} steps after the stall"
    burst = int((start + seconds + latency) / DT) + 1
    assert run.statuses[burst] is PlayoutStatus.PLAYING
    assert all(s is PlayoutStatus.PLAYING for s in run.statuses[burst:])
    counts = run.buffer.stats().counts
    assert counts["resyncs"] == 0
    assert counts["late"] > 0  # what the stall delayed past its tick was dropped


def test_a_lag_above_its_target_comes_down_within_a_second() -> None:
    # 2 s of a link 100 ms slower raise the lag by 50 steps; once the delay is back, the
    # lag follows its (falling) target within `excess` steps, skipping records faster
    # than the slow slew (one per 50 ticks) that took seconds to shed it.
    run = simulate(10.0, slow=(2.0, 4.0, 0.1))
    raised = max(run.lags[int(3.0 / DT) : int(4.2 / DT)])
    assert raised >= run.lags[int(1.9 / DT)] + 40
    excess = run.buffer.excess
    over = [lag - t for lag, t in zip(run.lags, run.targets, strict=True)][int(5.2 / DT) :]
    assert max(over) <= excess + 1, f"the lag stays {max(over)} steps above its target"
    assert run.lags[-1] <= run.lags[int(1.9 / DT)] + 2  # and the target comes back too


@pytest.mark.parametrize("drift", [0.005, -0.005])
def test_drifting_client_clock_slews_the_lag(drift: float) -> None:
    duration = 30.0
    run = simulate(duration, drift=drift)
    counts = run.buffer.stats().counts
    necessary = abs(drift) * duration / DT  # 75 records too many (or too few)
    if drift > 0:
        assert necessary - 5 <= counts["skipped"] <= necessary + 10
        assert counts["repeated"] <= 10
    else:
        assert necessary - 5 <= counts["repeated"] <= necessary + 15
        assert counts["skipped"] <= 10
    assert counts["late"] == 0
    playing = [s is PlayoutStatus.PLAYING for s in run.after(1.0)]
    assert sum(playing) / len(playing) > 0.999


@pytest.mark.parametrize(("rate", "end"), [(0.2, 6.0), (1.0, 4.0)])
def test_an_upstream_queue_cannot_drag_the_lag(rate: float, end: float) -> None:
    # Issue 15: batches that arrive ever later (a queue growing by `rate` s a second from
    # 2 s to `end`: up to 0.8 and 2 s late) are dropped and counted, never applied; the
    # lag stays under its cap instead of following them (before the cap it followed them
    # up by 0.1 step a tick, then re-anchored on them after 500 starved ticks); the
    # player holds, decays, then is on PD alone; once the queue drains the stream
    # resumes on time without a resync.
    start, latency = 2.0, 0.030
    drained = end + latency + rate * (end - start)  # the last queued batch arrives
    run = simulate(drained + 4.0, latency=latency, queue=(start, end, rate))
    buffer = run.buffer
    before = run.lags[int(start / DT) - 1]
    # the cap: max_lag above the reference, which rises by max_drift a tick at most
    allowed = buffer.max_lag / DT + buffer.max_drift * (drained - start) / DT
    during = max(run.lags[int(start / DT) :])
    assert during <= before + allowed + 2, f"lag {before} -> {during} steps"
    assert during < before + 0.5 * rate * (end - start) / DT  # far below the queue
    stats = buffer.stats()
    assert stats.counts["beyond_cap"] > 0
    assert stats.counts["late"] > 0
    assert stats.counts["resyncs"] == 0
    assert PlayoutStatus.STARVED in run.statuses[int(start / DT) :]  # then PD alone
    assert all(s is PlayoutStatus.PLAYING for s in run.after(drained + 0.3))
    assert run.lags[-1] <= before + 20  # and the lag comes back toward the link's delay


def test_the_lag_never_exceeds_its_cap() -> None:
    # However the transits spread, the lag stays within max_lag of the reference transit.
    def jitter(rng: np.random.Generator) -> float:
        return float(rng.exponential(0.15))

    run = simulate(10.0, jitter=jitter, max_lag=0.1)
    start = next(i for i, s in enumerate(run.statuses) if s is PlayoutStatus.PLAYING)
    lags, caps = np.array(run.lags[start:]), np.array(run.caps[start:])
    assert np.all(lags <= caps)
    # the cap rises no faster than max_drift (1 step per 100 ticks) over any stretch
    ticks = np.arange(len(caps))
    drifted = caps - 0.01 * ticks
    assert np.all(drifted <= np.minimum.accumulate(drifted) + 1)
    assert run.buffer.stats().counts["late"] > 0


def test_before_any_record_pop_returns_none() -> None:
    buffer = JitterBuffer(DT)
    assert buffer.pop(0, 0.0) == (None, PlayoutStatus.STARVED)


def test_late_and_duplicate_records_are_counted() -> None:
    buffer = JitterBuffer(DT, initial_jitter=0.0, min_margin=0.0)
    buffer.push(0, [record(k) for k in range(10)], 0.0)
    for tick in range(20):
        buffer.pop(tick, tick * DT)
    buffer.push(5, [record(k) for k in range(5, 15)], 20 * DT)
    counts = buffer.stats().counts
    assert counts["late"] >= 5
    assert counts["duplicate"] == 0
    buffer.push(100, [record(100)], 20 * DT)
    buffer.push(100, [record(100)], 20 * DT)
    assert buffer.stats().counts["duplicate"] == 1


def test_a_jump_in_client_steps_resyncs() -> None:
    buffer = JitterBuffer(DT)
    buffer.push(0, [record(k) for k in range(10)], 0.0)
    for tick in range(30):
        buffer.pop(tick, tick * DT)
    buffer.push(1_000_000, [record(1_000_000 + k) for k in range(10)], 30 * DT)
    played = [buffer.pop(tick, tick * DT)[0] for tick in range(30, 60)]
    assert buffer.stats().counts["resyncs"] == 1
    assert any(r is not None and r.targets[0] >= 1_000_000 for r in played)


def test_records_of_splits_a_batch() -> None:
    msg = Upstream(7, np.zeros((3, 2)), np.full(3, 2.0), np.ones((3, 4)))
    records = records_of(msg)
    assert len(records) == 3
    assert records[1].k_stiff == 2.0
    assert records[2].torques is not None and records[2].torques.shape == (4,)
    buffer = JitterBuffer(DT)
    buffer.push_upstream(msg, 0.0)
    assert buffer.stats().buffered == 3


@pytest.mark.parametrize(
    "options",
    [
        {"timestep": 0.0},
        {"timestep": DT, "decay_steps": 0},
        {"timestep": DT, "alpha": 0.0},
        {"timestep": DT, "max_lag": 0.0},
        {"timestep": DT, "max_drift": 1.0},
    ],
)
def test_bad_configuration_is_refused(options: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        JitterBuffer(**options)  # type: ignore[arg-type]
