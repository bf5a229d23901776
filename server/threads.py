"""What a room's threads ask of the OS and the interpreter.

- A physics thread (one per room) holds a real-time priority (Linux SCHED_FIFO)
  where the OS grants it, so that a tick's wake-up takes a core at once from
  everything of normal priority (see "Join lateness" in docs/architecture.md for
  what it changed). It also asks for nice -10 (what counts when it runs with
  normal scheduling) and a 1 ns timer slack. The OS grants the first two to a
  process with CAP_SYS_NICE, or within its limits RLIMIT_RTPRIO and RLIMIT_NICE
  (`ulimits` in docker/compose.yaml); without them the thread keeps the default
  scheduling, and /metrics says so (`pliant_physics_realtime`).
- `RealtimeGuard` takes the real-time priority back from a physics thread that
  stops keeping real time, as it would otherwise hold a core from the asyncio
  loop and the other rooms; `RealtimeSlots` lets at most cpus - 1 physics
  threads hold it at once, so that rooms that each keep time cannot together
  take every core; `PhysicsPriority` is one thread's scheduling over its life.
- The background thread (model compiles, avatar builds) runs at the lowest
  priority, with normal scheduling whoever started it. (Giving it a real-time
  priority below the physics thread's, so that it cannot be preempted while it
  holds the GIL, was tried: no gain in the joins' lateness, and it would keep a
  core from the asyncio loop for a whole compile.)
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import ctypes
import functools
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")

#: The physics thread needs the GIL every tick (2 ms); with the interpreter's default
#: switch interval (5 ms) a busy asyncio thread (encoding snapshots) could hold it for
#: two and a half ticks. Room.start lowers the interval to this.
SWITCH_INTERVAL_S = 0.0005
#: OS priorities (nice values, Linux): the background thread that compiles models and
#: builds avatars runs at the lowest, so it never takes a core from a physics thread; a
#: physics thread asks for a higher one (granted with CAP_SYS_NICE or within RLIMIT_NICE;
#: without either, it keeps the default).
BACKGROUND_NICE = 19
PHYSICS_NICE = -10
#: The physics thread's SCHED_FIFO priority (1 to 99; low: the kernel's own real-time
#: threads keep precedence). RoomConfig.realtime_priority chooses it per room.
PHYSICS_REALTIME_PRIORITY = 10
#: How late the kernel may wake the physics thread from a sleep [ns] (Linux's default
#: timer slack is 50 us). `pliant bench server --quick --scenarios pairs --avatars 16`
#: reports the paced tick lateness: its p50 went from 0.11 to 0.06 ms; p99 and the
#: worst tick stay in this machine's noise.
PHYSICS_TIMER_SLACK_NS = 1
_PR_SET_TIMERSLACK = 29


def _linux() -> bool:
    return sys.platform.startswith("linux")


def set_thread_nice(nice: int) -> bool:
    """Set the calling thread's nice value (Linux: a thread id is a process id to
    setpriority). -> whether it worked."""
    if not _linux():  # elsewhere the id would name a process
        return False
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (AttributeError, OSError):
        return False
    return True


def set_timer_slack(ns: int) -> bool:
    """Set the calling thread's timer slack (Linux prctl). -> whether it worked."""
    if not _linux():
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_TIMERSLACK, ns, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def set_realtime(priority: int) -> bool:
    """Give the calling thread SCHED_FIFO at `priority` (Linux; pid 0 names the calling
    thread). Threads it starts get normal scheduling (SCHED_RESET_ON_FORK), not its
    priority. -> whether the OS granted it."""
    if not _linux():
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except (AttributeError, OSError):
        return False
    return True


def set_normal() -> bool:
    """Give the calling thread normal scheduling (SCHED_OTHER; its nice value stays).
    -> whether it worked."""
    if not _linux():
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        return False
    return True


def realtime_now() -> bool:
    """Whether the calling thread is scheduled SCHED_FIFO now."""
    if not _linux():
        return False
    policy = os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK
    return policy == os.SCHED_FIFO


def set_up_physics_thread() -> None:
    """What a physics thread asks for whatever its policy: a raised nice value and a
    1 ns timer slack (real time is `PhysicsPriority`'s)."""
    set_thread_nice(PHYSICS_NICE)
    set_timer_slack(PHYSICS_TIMER_SLACK_NS)


def set_up_background_thread() -> None:
    """Normal scheduling (a thread inherits its starter's) at the lowest priority."""
    set_normal()
    set_thread_nice(BACKGROUND_NICE)


@dataclass
class RealtimeGuard:
    """When a physics thread may keep its real-time priority.

    A real-time thread runs whenever it is runnable. That keeps ticks on time, but
    a room that falls behind real time never sleeps, and would then keep a core from
    the asyncio loop and the other rooms (the kernel leaves them 5 %). So the guard
    counts how much of each `window_s` the thread spent asleep between ticks: less
    than `give_up` of it, and the thread drops to normal scheduling; back on normal
    scheduling, more than `regain`, and it asks for real time again. A burst of
    ticks that catches up after a stall sleeps too little for a while, but not for
    a whole window, and keeps the priority.

    Attributes:
        realtime: whether the thread should hold real time now.
    """

    window_s: float = 1.0
    give_up: float = 0.05
    regain: float = 0.25
    realtime: bool = True
    _start: float | None = None  # the window's start [clock s]
    _slept: float = 0.0  # sleep in the window so far [s]

    def tick(self, now: float, sleep_s: float) -> bool | None:
        """Count one tick that ended at `now` and sleeps `sleep_s` (0 when it is late).
        -> True: ask for real time now; False: drop to normal now; None: no change."""
        if self._start is None:
            self._start = now
        self._slept += max(sleep_s, 0.0)
        span = now - self._start
        if span < self.window_s:
            return None
        asleep = self._slept / span
        self._start, self._slept = now, 0.0
        if self.realtime and asleep < self.give_up:
            self.realtime = False
            return False
        if not self.realtime and asleep > self.regain:
            self.realtime = True
            return True
        return None


def _cpus() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


class RealtimeSlots:
    """How many physics threads of the process may hold real time at once.

    Each RealtimeGuard watches its own thread only: five rooms that each keep real
    time at 40 % of a core would, all real-time on two cores, leave the asyncio
    loop nothing but the kernel's 5 %. So one core is always left to the rest:
    at most cpus - 1 physics threads hold real time (at least one). A room that
    finds no slot free runs with normal scheduling and asks again later.
    """

    def __init__(self, slots: int | None = None) -> None:
        self.slots = max(1, _cpus() - 1) if slots is None else slots
        self._taken = 0
        self._lock = threading.Lock()

    def take(self) -> bool:
        with self._lock:
            if self._taken >= self.slots:
                return False
            self._taken += 1
            return True

    def give(self) -> None:
        with self._lock:
            self._taken = max(0, self._taken - 1)

    @property
    def taken(self) -> int:
        with self._lock:
            return self._taken


#: The process's slots (rooms share them).
REALTIME_SLOTS = RealtimeSlots()


class PhysicsPriority:
    """A physics thread's scheduling over its life (call every method on that thread).

    `start` gives it nice -10 and a 1 ns timer slack, and real time at `priority`
    if a slot is free and the OS grants it; `tick` lets the guard give real time up
    while the thread cannot keep real time, and ask again (a slot permitting) once
    it can; `stop` gives it back. Once the OS refuses, it is not asked again.
    """

    def __init__(
        self, priority: int, slots: RealtimeSlots, guard: RealtimeGuard | None = None
    ) -> None:
        self.priority = priority
        self.slots = slots
        self.guard = guard or RealtimeGuard(realtime=False)
        self.refused = False  # the OS said no: normal scheduling for good
        self.enabled = priority > 0

    @property
    def realtime(self) -> bool:
        """Whether the thread runs real-time now (the guard holds the state)."""
        return self.guard.realtime

    def start(self) -> bool:
        """-> whether the thread runs real-time now."""
        set_up_physics_thread()
        self.guard.realtime = self.enabled and self._ask()
        return self.realtime

    def tick(self, now: float, sleep_s: float) -> bool:
        """Count one tick (see RealtimeGuard.tick). -> whether the scheduling changed."""
        if not self.enabled:
            return False
        change = self.guard.tick(now, sleep_s)
        if change is None:
            return False
        if change:
            self.guard.realtime = self._ask()  # no slot: ask again after a window
            return self.realtime
        self._drop()
        return True

    def stop(self) -> None:
        if self.realtime:
            self._drop()

    def _ask(self) -> bool:
        if not self.slots.take():
            return False
        if set_realtime(self.priority):
            return True
        self.slots.give()
        self.refused, self.enabled = True, False
        return False

    def _drop(self) -> None:
        set_normal()
        self.slots.give()
        self.guard.realtime = False


_background: concurrent.futures.ThreadPoolExecutor | None = None
_background_lock = threading.Lock()


def background_executor() -> concurrent.futures.ThreadPoolExecutor:
    """The one low-priority thread for model compiles and avatar builds."""
    global _background
    with _background_lock:
        if _background is None:
            _background = concurrent.futures.ThreadPoolExecutor(
                1,
                thread_name_prefix="pliant-compile",
                initializer=set_up_background_thread,
            )
        return _background


async def in_background(fn: Callable[..., T], *args: Any) -> T:
    """Run `fn(*args)` on the low-priority background thread (model compiles, avatar
    builds: MuJoCo work that takes tens of milliseconds of CPU)."""
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(background_executor(), functools.partial(fn, *args))
