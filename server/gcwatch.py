"""The interpreter's garbage collections, timed, as the physics threads see them.

A collection holds the GIL from start to end, whatever thread started it, so
every room's physics thread waits for it. A full collection visits every object
the process has: at start-up the server holds about 80 000 (its modules, the
app, MuJoCo's bindings), and one full collection of them took 13 to 18 ms here
(6 to 9 steps at the default 2 ms; timed by hand). The interpreter runs one
rarely (when a quarter as many objects again have survived): with 8 bots
joining a server process (a throwaway probe), no collection during the run took
more than 4 ms. So nothing is done about them (gc.freeze of the start-up
objects was tried: no gain in the joins' lateness over 3 runs each, all in this
machine's noise). `GcPauses` times every collection for /metrics
(`pliant_gc_pause_seconds`, `pliant_gc_pause_longest_seconds`) so that a
deployment sees it if that changes.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

from pliant.server.metrics import Histogram

GC_BUCKETS_S = (0.0001, 0.00025, 0.0005, 0.001, 0.002, 0.004, 0.008, 0.016, 0.032, 0.064)


class GcPauses:
    """Times every collection of this process (gc.callbacks) into a histogram.

    The callback runs inside the collection, on the thread that started it, and
    takes no lock (a lock there could wait on a thread that is itself stopped by
    the collection); a reader may see a histogram one observation behind.
    """

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self.seconds = Histogram(GC_BUCKETS_S)
        self.longest_s = 0.0
        self._clock = clock
        self._started = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._started = self._clock()
            return
        dt = self._clock() - self._started
        self.seconds.observe(dt)
        self.longest_s = max(self.longest_s, dt)

    def install(self) -> None:
        if self not in gc.callbacks:
            gc.callbacks.append(self)

    def uninstall(self) -> None:
        if self in gc.callbacks:
            gc.callbacks.remove(self)


#: The process's one watcher (installed by the app's start-up).
GC_PAUSES = GcPauses()
