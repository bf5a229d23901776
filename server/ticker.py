"""The fixed-rate tick loop of a physics thread, with named hooks (dm_control's style).

One `Ticker` owns the pacing of a room's physics thread and of the benchmarks
that measure it: a deadline every `timestep` seconds on an injected clock,
the sleep until it (lent to background work through an `IdleGate`), no
catching up in a burst after a stall (more than `stall_s` behind, the
schedule restarts), and the thread's scheduling (`PhysicsPriority`: real
time where granted, given up while the loop cannot keep real time).

A tick, in order:

    before_tick hooks   (a room: install membership changes, run `Room.call` jobs)
    step()              (a room: apply the players' records, MainSimulation.step)
    after_step hooks    (a room: a Snapshot when one is due)
    after_tick hooks    (a room: its metrics; a benchmark: the tick's timings)

then the sleep until the next deadline. An exception from the step or a hook
ends the loop (and propagates out of `run`): a room treats that as its
physics failing (see `Room`). The floor of a machine (what the OS alone
costs a thread woken every `timestep`) is this loop with a step that does
nothing.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from pliant.server.idle import IdleGate
from pliant.server.threads import SWITCH_INTERVAL_S, PhysicsPriority

Clock = Callable[[], float]
A = TypeVar("A")

#: A loop this far behind its schedule [s] restarts it from now rather than catching
#: up in a burst of ticks (a stall of the machine, not of the simulation).
STALL_S = 0.25


@dataclass(frozen=True, slots=True)
class Tick:
    """One tick as the ticker ran it, times on the ticker's clock [s].

    Attributes:
        index: ticks run before it by this ticker (0 for the first).
        deadline: when it was due to start.
        start: when it started (before the `before_tick` hooks).
        stepped: when the step began (after the `before_tick` hooks).
        end: when the `after_step` hooks were done.
        next_deadline: when the next tick is due.
    """

    index: int
    deadline: float
    start: float
    stepped: float
    end: float
    next_deadline: float

    @property
    def lateness(self) -> float:
        """How late it started [s] (negative: early, which the loop never is by more than
        the clock's resolution)."""
        return self.start - self.deadline

    @property
    def seconds(self) -> float:
        """How long it ran, hooks included [s]."""
        return self.end - self.start

    @property
    def overrun(self) -> float:
        """How far it ended past the next tick's deadline [s] (negative: time to sleep)."""
        return self.end - self.next_deadline


class Hook(Generic[A]):
    """Functions called in the order they were added, each with one argument.

    Added and removed from any thread; the ticking thread iterates a copy."""

    def __init__(self) -> None:
        self._fns: tuple[Callable[[A], None], ...] = ()

    def add(self, fn: Callable[[A], None]) -> Callable[[], None]:
        """-> a function that removes `fn` again."""
        self._fns = (*self._fns, fn)

        def remove() -> None:
            self._fns = tuple(f for f in self._fns if f is not fn)

        return remove

    def __call__(self, arg: A) -> None:
        for fn in self._fns:
            fn(arg)

    def __bool__(self) -> bool:
        return bool(self._fns)


class Ticker:
    """Runs `step` every `timestep` seconds of the clock, with hooks around it.

    `run` ticks on the calling thread until `stop` (or `ticks` ticks); `start` runs it
    on a thread of its own. `priority`, if given, is the thread's scheduling: started
    when the loop starts, told of every tick, stopped when it ends; `on_priority` is
    called (on the ticking thread) whenever its state changes, at the start included.
    `idle`, if given, is lent every sleep.
    """

    def __init__(
        self,
        timestep: float,
        step: Callable[[], None],
        *,
        clock: Clock = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        idle: IdleGate | None = None,
        priority: PhysicsPriority | None = None,
        on_priority: Callable[[PhysicsPriority], None] | None = None,
        stall_s: float = STALL_S,
        name: str = "ticker",
        on_error: Callable[[BaseException], None] | None = None,
    ) -> None:
        """timestep: [s] between deadlines (> 0); stall_s: [s] behind which the schedule
        restarts; name: the thread's name (`start`)."""
        if not timestep > 0.0:
            raise ValueError(f"a ticker's timestep must be positive, got {timestep!r} s")
        self.timestep = timestep
        self.step = step
        self.clock, self.sleep = clock, sleep
        self.idle = idle
        self.priority = priority
        self.on_priority = on_priority
        self.stall_s = stall_s
        self.name = name
        self.before_tick: Hook[int] = Hook()  # called with the index of the tick to run
        self.after_step: Hook[int] = Hook()  # called with the index of the tick running
        self.after_tick: Hook[Tick] = Hook()
        self.ticks = 0  # ticks run so far
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: list[BaseException] = []
        self.on_error = on_error

    # --- on the calling thread --------------------------------------------------------

    def run(self, ticks: int | None = None) -> None:
        """Tick until `stop` is called (or `ticks` more ticks have run)."""
        p = self.priority
        if p is not None:
            p.start()
            self._priority_changed()
        try:
            self._loop(None if ticks is None else self.ticks + ticks)
        finally:
            if p is not None:
                p.stop()

    def _priority_changed(self) -> None:
        if self.on_priority is not None and self.priority is not None:
            self.on_priority(self.priority)

    def _loop(self, last: int | None) -> None:
        h, clock, p = self.timestep, self.clock, self.priority
        before, after_step, after_tick = self.before_tick, self.after_step, self.after_tick
        deadline = clock()
        while not self._stop.is_set() and (last is None or self.ticks < last):
            start = clock()
            if before:
                before(self.ticks)
            stepped = clock()
            self.step()
            if after_step:
                after_step(self.ticks)
            end = clock()
            tick = Tick(self.ticks, deadline, start, stepped, end, deadline + h)
            self.ticks += 1
            if after_tick:
                after_tick(tick)
            deadline += h
            late = end - deadline
            if p is not None and p.tick(end, -late):
                self._priority_changed()
            if late < 0:
                if self.idle is None:
                    self.sleep(-late)
                else:
                    with self.idle.lend(-late):
                        self.sleep(-late)
            elif late > self.stall_s:  # a stall: no burst of ticks to catch up
                deadline = clock()

    # --- on a thread of its own -------------------------------------------------------

    def start(self, ticks: int | None = None) -> None:
        """Run on a new thread (`running` while it does). The interpreter's switch
        interval is lowered to SWITCH_INTERVAL_S first (a busy asyncio thread must not
        hold the GIL for ticks). An exception ends the thread: `on_error` is called with
        it there, and `join` raises it."""
        if self._thread is not None:
            return
        if sys.getswitchinterval() > SWITCH_INTERVAL_S:
            sys.setswitchinterval(SWITCH_INTERVAL_S)
        self._stop.clear()
        self._error.clear()
        self._thread = threading.Thread(target=self._body, args=(ticks,), name=self.name)
        self._thread.daemon = True
        self._thread.start()

    def _body(self, ticks: int | None) -> None:
        try:
            self.run(ticks)
        except BaseException as e:
            self._error.append(e)
            if self.on_error is not None:
                self.on_error(e)

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the loop to end after the tick under way, and wait for its thread."""
        self._stop.set()
        t, self._thread = self._thread, None
        if t is not None and t is not threading.current_thread():
            t.join(timeout)

    def join(self, timeout: float | None = None) -> None:
        """Wait for a thread started with `ticks` to end; re-raise what ended it."""
        t = self._thread
        if t is not None:
            t.join(timeout)
            if not t.is_alive():
                self._thread = None
        if self._error:
            raise self._error[0]

    @property
    def running(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive()
