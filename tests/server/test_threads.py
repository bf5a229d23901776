"""The OS set-up of a room's threads: real-time priority and when it is given back,
nice values, the physics thread's timer slack."""

from __future__ import annotations

import asyncio
import ctypes
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import pytest

from pliant.server.config import RoomConfig
from pliant.server.room import Room
from pliant.server.threads import (
    BACKGROUND_NICE,
    PhysicsPriority,
    RealtimeGuard,
    RealtimeSlots,
    in_background,
    realtime_now,
    set_normal,
    set_realtime,
    set_thread_nice,
    set_timer_slack,
)
from pliant.shared.room.scene import Scene

T = TypeVar("T")
linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux thread calls")
PR_GET_TIMERSLACK = 30


def on_a_thread(fn: Callable[[], T]) -> T:
    out: list[T] = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


def _granted() -> bool:
    return sys.platform.startswith("linux") and on_a_thread(lambda: set_realtime(1))


granted = pytest.mark.skipif(
    not _granted(), reason="the OS does not grant SCHED_FIFO here (needs CAP_SYS_NICE)"
)


@linux
def test_the_timer_slack_is_set_for_the_calling_thread_only() -> None:
    libc = ctypes.CDLL(None)

    def set_and_read() -> tuple[bool, int]:
        return set_timer_slack(1), int(libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))

    ok, slack = on_a_thread(set_and_read)
    assert ok and slack == 1
    assert int(libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)) != 1  # this thread kept its own


@linux
def test_a_lower_priority_is_set_for_the_calling_thread_only() -> None:
    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    def lower() -> tuple[bool, int]:
        ok = set_thread_nice(min(mine + 5, 19))
        return ok, os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    ok, nice = on_a_thread(lower)
    assert ok and nice == min(mine + 5, 19)
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine


@granted
def test_real_time_is_the_calling_threads_and_not_its_childrens() -> None:
    def go() -> tuple[bool, bool, bool]:
        assert set_realtime(5)
        child = on_a_thread(realtime_now)  # threads it starts get normal scheduling
        here = realtime_now()
        assert set_normal()
        return here, child, realtime_now()

    here, child, after = on_a_thread(go)
    assert here and not child and not after
    assert not realtime_now()  # the test's own thread never was


@granted
def test_compiles_run_at_the_lowest_priority_and_normal_scheduling() -> None:
    # the background thread may first be started by a real-time physics thread
    def start_it_from_real_time() -> tuple[int, bool]:
        assert set_realtime(5)

        async def there() -> tuple[int, bool]:
            return await in_background(
                lambda: (os.getpriority(os.PRIO_PROCESS, threading.get_native_id()), realtime_now())
            )

        return asyncio.run(there())

    nice, realtime = on_a_thread(start_it_from_real_time)
    assert nice == BACKGROUND_NICE and not realtime


def test_the_guard_gives_real_time_up_after_a_window_with_no_time_asleep() -> None:
    g = RealtimeGuard(window_s=1.0)
    h = 0.002
    # a room that keeps time: 1.5 ms of each 2 ms tick asleep
    assert all(g.tick(k * h, 0.0015) is None for k in range(1000))
    # then one that never sleeps: after a whole window of that, real time is given up
    changes = [g.tick(2.0 + k * h, 0.0) for k in range(1, 1001)]
    assert changes.count(False) == 1 and not g.realtime
    assert set(changes) == {None, False}


def test_catching_up_after_a_stall_keeps_real_time() -> None:
    g = RealtimeGuard(window_s=1.0)
    h, t = 0.002, 0.0
    for k in range(2000):  # a 0.1 s stall every second, then ticks back to back
        t += h
        stalled = k % 500 < 67
        assert g.tick(t, 0.0 if stalled else 0.0015) is None
    assert g.realtime


def test_the_guard_asks_again_after_a_window_mostly_asleep() -> None:
    g = RealtimeGuard(window_s=1.0, realtime=False)
    h = 0.002
    # busy, on normal scheduling: 0.2 of the time asleep is not enough
    assert all(g.tick(k * h, 0.0004) is None for k in range(1000))
    changes = [g.tick(2.0 + k * h, 0.0015) for k in range(1, 1001)]
    assert changes.count(True) == 1 and g.realtime


class _Clock:
    """Fake time: every reading costs `per_read` seconds (a tick that takes that long
    is behind real time); a sleep passes exactly as asked."""

    def __init__(self) -> None:
        self.t = 0.0
        self.per_read = 0.0

    def __call__(self) -> float:
        self.t += self.per_read
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s
        time.sleep(1e-4)  # really sleep a little: a real-time thread that never
        # blocks keeps its core from everything else


def _until(cond: Callable[[], bool], what: str, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


@granted
def test_a_room_behind_real_time_gives_its_real_time_priority_back() -> None:
    clock = _Clock()
    slots = RealtimeSlots(1)
    room = Room("behind", Scene(), clock=clock, sleep=clock.sleep, realtime_slots=slots)
    room.start()
    try:
        on_physics = room.call(lambda sim: realtime_now()).result(5)
        assert on_physics and room.info()["physics_realtime"]
        clock.per_read = 0.01  # every tick now takes longer than a step
        _until(lambda: not room.info()["physics_realtime"], "the priority given back")
        assert not room.call(lambda sim: realtime_now()).result(5)
        clock.per_read = 0.0  # and keeps time again
        _until(lambda: room.info()["physics_realtime"], "real time asked for again")
        assert room.call(lambda sim: realtime_now()).result(5)
    finally:
        room.stop()
    assert slots.taken == 0  # given back when the thread ended


@linux
def test_a_room_configured_without_real_time_runs_normal() -> None:
    clock = _Clock()
    room = Room(
        "normal",
        Scene(),
        RoomConfig(realtime_priority=0),
        clock=clock,
        sleep=clock.sleep,
        realtime_slots=RealtimeSlots(1),
    )
    room.start()
    try:
        assert not room.call(lambda sim: realtime_now()).result(5)
        assert not room.info()["physics_realtime"]
    finally:
        room.stop()


def test_slots_are_taken_up_to_their_number_and_given_back() -> None:
    slots = RealtimeSlots(2)
    assert slots.take() and slots.take() and not slots.take()
    slots.give()
    assert slots.taken == 1 and slots.take()
    assert RealtimeSlots().slots >= 1  # one core is left to the rest, but never zero slots


@granted
def test_a_physics_thread_without_a_free_slot_runs_normal_until_one_is_given_back() -> None:
    slots = RealtimeSlots(1)
    assert slots.take()  # another room holds the only slot

    def life() -> list[bool]:
        p = PhysicsPriority(5, slots, RealtimeGuard(window_s=0.1))
        seen = [p.start(), realtime_now()]
        for k in range(1, 60):  # asleep most of each tick: it would keep real time
            p.tick(0.01 * k, 0.008)
        seen.append(realtime_now())
        slots.give()  # the other room is done
        for k in range(60, 90):
            p.tick(0.01 * k, 0.008)
        seen += [p.realtime, realtime_now()]
        p.stop()
        seen.append(realtime_now())
        return seen

    start, at_start, waiting, got, on, stopped = on_a_thread(life)
    assert not start and not at_start and not waiting
    assert got and on  # asked again after a window, and this time a slot was free
    assert not stopped and slots.taken == 0


@granted
def test_two_rooms_with_one_slot_take_turns() -> None:
    slots = RealtimeSlots(1)
    clocks = [_Clock(), _Clock()]
    rooms = [
        Room(f"r{k}", Scene(), clock=c, sleep=c.sleep, realtime_slots=slots)
        for k, c in enumerate(clocks)
    ]
    for r in rooms:
        r.start()
    try:
        _until(lambda: all(r.tick > 0 for r in rooms), "both rooms ticking")
        held = [r.info()["physics_realtime"] for r in rooms]
        assert sorted(held) == [False, True]  # one of them only
        first = rooms[held.index(True)]
        other = rooms[held.index(False)]
        first.stop()
        _until(lambda: other.info()["physics_realtime"], "the other room taking the slot")
        assert other.call(lambda sim: realtime_now()).result(5)
    finally:
        for r in rooms:
            r.stop()
    assert slots.taken == 0
