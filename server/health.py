"""Health, answered from a thread of its own, so a busy event loop cannot delay it.

`/healthz` on the service's port is served by the event loop that also reads every
WebSocket: a loop busy with a flood answers it late. `HealthResponder` answers the same
`GET /healthz` on a port of its own (`ServerConfig.health_port`) from a thread with its
own small HTTP server (the standard library's), reading nothing but the rooms' state
and the loop's heartbeat:

    200 {"status": "ok", "rooms": N, "loop_lag_s": L}
    503 {"status": "failing", "detail": "..."}   a room's physics stopped, or the event
                                                 loop has not run for `LOOP_STALL_S`

It needs the GIL like any thread, so it answers within the interpreter's switch
interval (5 ms) of a busy loop, but not during a garbage collection pause.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from pliant.server.hub import Hub

log = logging.getLogger("pliant.health")

LOOP_STALL_S = 30.0  # [s] an event loop silent for this long is unhealthy
BEAT_S = 0.25  # [s] how often the loop stamps its heartbeat


class LoopBeat:
    """The event loop's heartbeat: `run()` (a task on the loop) stamps the time every
    `BEAT_S`; `lag(now)` from any thread says how long ago the last stamp was [s];
    `stalled()` how long, in all, the loop has been late so far [s] (every beat's lag,
    the current one included): the time in which it could read no socket, which the
    rate limits do not hold against a connection (shared/protocol/limits.py)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.last = clock()
        self._stalled = 0.0  # the lags of the beats so far [s]

    async def run(self) -> None:
        while True:
            now = self.clock()
            self._stalled += self.lag(now)
            self.last = now
            await asyncio.sleep(BEAT_S)

    def lag(self, now: float) -> float:
        return max(0.0, now - self.last - BEAT_S)

    def stalled(self) -> float:
        """[s] the loop's lateness so far, monotone (on the loop's thread)."""
        return self._stalled + self.lag(self.clock())


def health(hubs: Mapping[str, Hub], loop_lag_s: float | None = None) -> tuple[int, dict[str, Any]]:
    """(HTTP status, body) of a health probe: 503 if a room's physics stopped or the
    loop stalled for `LOOP_STALL_S`. Safe from any thread (reads a copy of `hubs`)."""
    rooms = list(hubs.items())
    stalled = {
        n: repr(h.room.error) if h.room.error else "stopped" for n, h in rooms if not h.room.running
    }
    if stalled:
        return 503, {"status": "failing", "detail": f"rooms not running: {stalled}"}
    body: dict[str, Any] = {"status": "ok", "rooms": len(rooms)}
    if loop_lag_s is not None:
        if loop_lag_s > LOOP_STALL_S:
            detail = f"the event loop has not run for {loop_lag_s:.1f} s"
            return 503, {"status": "failing", "detail": detail}
        body["loop_lag_s"] = round(loop_lag_s, 3)
    return 200, body


class HealthResponder:
    """`GET /healthz` (and HEAD) on `host:port` from a daemon thread; port 0 takes a free
    one (`port` says which, once started). Anything else is 404."""

    def __init__(self, hubs: Mapping[str, Hub], beat: LoopBeat, host: str, port: int) -> None:
        hubs_, beat_ = hubs, beat

        class Handler(BaseHTTPRequestHandler):
            def _answer(self, with_body: bool) -> None:
                if self.path.split("?", 1)[0] != "/healthz":
                    status, body = 404, {"detail": "only /healthz here"}
                else:
                    status, body = health(hubs_, beat_.lag(beat_.clock()))
                data = json.dumps(body).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                if with_body:
                    self.wfile.write(data)

            def do_GET(self) -> None:
                self._answer(True)

            def do_HEAD(self) -> None:
                self._answer(False)

            def log_message(self, format: str, *args: Any) -> None:
                pass  # a probe every few seconds is not worth a log line

        self._http = ThreadingHTTPServer((host, port), Handler)
        self._http.daemon_threads = True
        self.host = host
        self.port: int = self._http.server_address[1]
        self._thread: threading.Thread | None = None

    def start(self) -> HealthResponder:
        self._thread = threading.Thread(
            target=self._http.serve_forever, kwargs={"poll_interval": 0.2}, name="pliant-health"
        )
        self._thread.daemon = True
        self._thread.start()
        log.info("health on http://%s:%d/healthz", self.host, self.port)
        return self

    def stop(self) -> None:
        self._http.shutdown()
        self._http.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
