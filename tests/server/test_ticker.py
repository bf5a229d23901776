"""The tick loop: its schedule (deadline, catching up, restarting after a stall), its hooks
in order, the sleeps it lends, its thread's scheduling and what ends it."""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Iterator

import pytest

from pliant.server.threads import PhysicsPriority, RealtimeSlots, realtime_now
from pliant.server.ticker import STALL_S, Tick, Ticker


class _Clock:
    """A clock that sleeps exactly as asked, plus the overshoot given for each sleep, and
    that advances `per_read` at every reading."""

    def __init__(self, overshoot: list[float] | None = None, per_read: float = 0.0):
        self.t = 0.0
        self.overshoot = overshoot or []
        self.per_read = per_read
        self.slept: list[float] = []

    def __call__(self) -> float:
        self.t += self.per_read
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s + (self.overshoot.pop(0) if self.overshoot else 0.0)


def _ticks(clock: _Clock, n: int, h: float = 0.002, step=lambda: None) -> list[Tick]:
    ticker = Ticker(h, step, clock=clock, sleep=clock.sleep)
    seen: list[Tick] = []
    ticker.after_tick.add(seen.append)
    ticker.run(ticks=n)
    return seen


def test_a_late_wake_makes_the_next_tick_late_and_the_one_after_catches_up() -> None:
    late = [t.lateness for t in _ticks(_Clock([0.0, 0.003, 0.0, 0.0]), 5)]
    # the second sleep overshot by 3 ms: the next tick is 3 ms late, and the one
    # after it starts at once (1 ms late: it catches up, it does not skip)
    assert late == pytest.approx([0.0, 0.0, 0.003, 0.001, 0.0])


def test_the_schedule_restarts_after_a_stall() -> None:
    late = [t.lateness for t in _ticks(_Clock([STALL_S + 0.1]), 3)]
    assert late[1] == pytest.approx(STALL_S + 0.1)
    assert late[2] == pytest.approx(0.0)  # a new schedule from the stall on


def test_each_tick_sleeps_until_its_next_deadline() -> None:
    clock = _Clock()

    def work() -> None:
        clock.t += 0.0005

    ticks = _ticks(clock, 4, step=work)
    assert clock.slept == pytest.approx([0.0015] * 4)
    assert [t.index for t in ticks] == [0, 1, 2, 3]
    for t in ticks:
        assert t.next_deadline == pytest.approx(t.deadline + 0.002)
        assert t.seconds == pytest.approx(0.0005)
        assert t.overrun == pytest.approx(-0.0015)


def test_hooks_run_in_their_order_around_the_step_and_can_be_removed() -> None:
    clock = _Clock()
    calls: list[str] = []
    ticker = Ticker(0.002, lambda: calls.append("step"), clock=clock, sleep=clock.sleep)
    ticker.before_tick.add(lambda k: calls.append(f"before {k}"))
    remove = ticker.before_tick.add(lambda k: calls.append(f"second before {k}"))
    ticker.after_step.add(lambda k: calls.append(f"after step {k}"))
    ticker.after_tick.add(lambda t: calls.append(f"after tick {t.index}"))
    ticker.run(ticks=1)
    assert calls == ["before 0", "second before 0", "step", "after step 0", "after tick 0"]
    calls.clear()
    remove()
    ticker.run(ticks=1)
    assert calls == ["before 1", "step", "after step 1", "after tick 1"]


def test_sleeps_are_lent_to_the_idle_gate() -> None:
    clock = _Clock()
    lent: list[float] = []

    class Gate:
        @contextlib.contextmanager
        def lend(self, seconds: float) -> Iterator[None]:
            lent.append(seconds)
            yield

    ticker = Ticker(0.002, lambda: None, clock=clock, sleep=clock.sleep, idle=Gate())  # type: ignore[arg-type]
    ticker.run(ticks=3)
    assert lent == clock.slept == pytest.approx([0.002] * 3)


def test_a_raising_hook_ends_the_thread_and_says_why() -> None:
    errors: list[BaseException] = []
    done = threading.Event()

    def failed(e: BaseException) -> None:
        errors.append(e)
        done.set()

    def boom(t: Tick) -> None:
        if t.index == 3:
            raise RuntimeError("a broken hook")

    ticker = Ticker(0.001, lambda: None, on_error=failed)
    ticker.after_tick.add(boom)
    ticker.start()
    assert done.wait(10)
    with pytest.raises(RuntimeError, match="a broken hook"):
        ticker.join(5)
    assert not ticker.running
    assert ticker.ticks == 4 and [str(e) for e in errors] == ["a broken hook"]


def test_stop_ends_a_running_thread() -> None:
    ticker = Ticker(0.001, lambda: None)
    went = threading.Event()
    ticker.after_tick.add(lambda t: went.set())
    ticker.start()
    assert went.wait(10) and ticker.running
    ticker.stop()
    assert not ticker.running


def test_a_timestep_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        Ticker(0.0, lambda: None)


def _realtime_granted() -> bool:
    out: list[bool] = []
    ticker = Ticker(0.001, lambda: out.append(realtime_now()))
    ticker.priority = PhysicsPriority(5, RealtimeSlots(1))
    ticker.start(ticks=1)
    ticker.join(10)
    return out == [True]


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or not _realtime_granted(),
    reason="the OS does not grant SCHED_FIFO here",
)
def test_a_loop_that_falls_behind_gives_its_real_time_priority_up() -> None:
    clock = _Clock(per_read=0.003)  # every reading 3 ms later: each tick overruns its 2 ms
    seen: list[bool] = []
    ticker = Ticker(0.002, lambda: None, clock=clock, sleep=lambda s: None)
    ticker.priority = PhysicsPriority(5, RealtimeSlots(1))
    ticker.after_tick.add(lambda t: seen.append(realtime_now()))
    ticker.start(ticks=600)
    ticker.join(30)
    assert seen[0] and not seen[-1]  # real-time at first, given up once behind
    assert not realtime_now()  # and the caller's thread was never real-time
