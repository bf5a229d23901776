"""The Agones SDK over its local REST port: a room server as an Agones GameServer.

On Kubernetes with Agones (https://agones.dev) every game-server pod has an SDK sidecar
that listens on localhost (REST on AGONES_SDK_HTTP_PORT, default 9358). The server
tells it, through the calls of the SDK's published REST definition
(sdks/swagger/sdk.swagger.json and beta.swagger.json of the Agones repository):

- ``POST /ready`` once its rooms can be joined (its own /healthz answers 200),
- ``POST /health`` every `health_period_s` from a thread of its own (the physics
  threads and the asyncio loop cannot hold it back) while every room's physics runs,
- ``POST /shutdown`` when it drains (the lifespan ends: SIGTERM, scale-down),
- the rooms it hosts as the Agones List ``rooms``
  (``POST /v1beta1/lists/rooms:addValue`` / ``:removeValue``) and its players as the
  Counter ``players`` (``PATCH /v1beta1/counters/players``), so that a
  GameServerAllocation finds the server that already holds a room
  (deploy/agones/allocation.yaml).

Off unless PLIANT_AGONES is "1" (or "true"); nothing here runs outside Agones then.
"""

from __future__ import annotations

import asyncio
import contextlib
import http.client
import json
import logging
import threading
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pliant.shared.errors import ConfigError, PliantError

log = logging.getLogger("pliant.server.agones")

#: The Agones List holding the names of the rooms this server runs (Fleet: spec.template.
#: spec.lists; the allocation selects on it).
ROOMS_LIST = "rooms"
#: The Agones Counter holding the players connected to this server, all rooms together.
PLAYERS_COUNTER = "players"
#: The SDK sidecar's REST port unless AGONES_SDK_HTTP_PORT says otherwise.
DEFAULT_SDK_HTTP_PORT = 9358


class AgonesError(PliantError):
    """The SDK sidecar refused a call or could not be reached."""


@dataclass(frozen=True)
class AgonesSettings:
    """Where the SDK sidecar is and how often the server reports.

    Attributes:
        port: the sidecar's REST port (AGONES_SDK_HTTP_PORT).
        host: the sidecar's address (always localhost in a pod).
        health_period_s: seconds between Health calls; below the Fleet's
            health.periodSeconds (deploy/agones/fleet.yaml: 5 s).
        sync_period_s: seconds between publishing the room list and player counter.
        timeout_s: seconds one REST call may take.
    """

    port: int = DEFAULT_SDK_HTTP_PORT
    host: str = "127.0.0.1"
    health_period_s: float = 2.0
    sync_period_s: float = 1.0
    timeout_s: float = 5.0

    @classmethod
    def from_environ(cls, environ: Mapping[str, str]) -> AgonesSettings | None:
        """The settings when PLIANT_AGONES enables the SDK, None when it is off."""
        flag = environ.get("PLIANT_AGONES", "").strip().lower()
        if flag in ("", "0", "false", "no"):
            return None
        if flag not in ("1", "true", "yes"):
            raise ConfigError(f"PLIANT_AGONES={flag!r}: use 1 (on) or 0 (off)")
        raw = environ.get("AGONES_SDK_HTTP_PORT", str(DEFAULT_SDK_HTTP_PORT))
        try:
            port = int(raw)
        except ValueError:
            raise ConfigError(f"AGONES_SDK_HTTP_PORT={raw!r} is not a port number") from None
        if not 1 <= port <= 65535:
            raise ConfigError(f"AGONES_SDK_HTTP_PORT={port} is out of range [1, 65535]")
        return cls(port=port)


class AgonesSdk:
    """The SDK's REST calls, blocking (run them off the event loop). Thread-safe: each
    call opens its own connection to the sidecar on localhost."""

    def __init__(self, settings: AgonesSettings) -> None:
        self.settings = settings

    def _call(self, method: str, path: str, body: Mapping[str, Any] | None = None) -> Any:
        conn = http.client.HTTPConnection(
            self.settings.host, self.settings.port, timeout=self.settings.timeout_s
        )
        try:
            data = json.dumps(body if body is not None else {}).encode()
            conn.request(method, path, data, {"Content-Type": "application/json"})
            resp = conn.getresponse()
            text = resp.read().decode(errors="replace")
        except OSError as e:
            raise AgonesError(
                f"Agones SDK at {self.settings.host}:{self.settings.port} ({method} {path}): {e}"
            ) from None
        finally:
            conn.close()
        if resp.status != 200:
            raise AgonesError(f"Agones SDK {method} {path}: HTTP {resp.status} {text.strip()}")
        return json.loads(text) if text.strip() else {}

    def ready(self) -> None:
        """The GameServer can take players (state Ready: allocatable)."""
        self._call("POST", "/ready")

    def health(self) -> None:
        """One health ping; Agones marks the GameServer Unhealthy when they stop."""
        self._call("POST", "/health")

    def shutdown(self) -> None:
        """The GameServer is done (state Shutdown: Agones deletes its pod)."""
        self._call("POST", "/shutdown")

    def game_server(self) -> dict[str, Any]:
        """The GameServer resource as the sidecar sees it (object_meta, status, ...)."""
        gs: dict[str, Any] = self._call("GET", "/gameserver")
        return gs

    def set_counter(self, name: str, count: int) -> None:
        """Sets a Counter's count (the Fleet declares the Counter and its capacity)."""
        self._call("PATCH", f"/v1beta1/counters/{name}", {"name": name, "count": str(int(count))})

    def list_values(self, name: str) -> list[str]:
        """A List's values."""
        values = self._call("GET", f"/v1beta1/lists/{name}").get("values", [])
        return [str(v) for v in values]

    def list_add(self, name: str, value: str) -> None:
        """Adds a value to a List; one there already (an allocation that named the room
        adds it: deploy/agones/allocation.yaml) is left as it is."""
        try:
            self._call("POST", f"/v1beta1/lists/{name}:addValue", {"value": value})
        except AgonesError as e:
            if "already exists" not in str(e):
                raise

    def list_remove(self, name: str, value: str) -> None:
        """Removes a value from a List; one not there is no error."""
        try:
            self._call("POST", f"/v1beta1/lists/{name}:removeValue", {"value": value})
        except AgonesError as e:
            if "not found. Value" not in str(e):
                raise


@dataclass(frozen=True)
class Published:
    """What the server hosts, as it publishes it: room names and players in all of them."""

    rooms: frozenset[str]
    players: int


class AgonesLifecycle:
    """Ready, Health, the room List and player Counter, and Shutdown, for one server.

    Args:
        sdk: the REST calls.
        state: what the server hosts now (called on the event loop).
        healthy: whether every room's physics runs (called from the health thread:
            it must only read plain attributes).
        joinable: whether the server answers players yet (its own /healthz), awaited
            on the event loop until true before Ready.
    """

    def __init__(
        self,
        sdk: AgonesSdk,
        state: Callable[[], Published],
        healthy: Callable[[], bool],
        joinable: Callable[[], Awaitable[bool]],
    ) -> None:
        self.sdk = sdk
        self._state = state
        self._healthy = healthy
        self._joinable = joinable
        self._published = Published(frozenset(), -1)
        self._stop = threading.Event()
        self._health_thread: threading.Thread | None = None
        self._task: asyncio.Task[None] | None = None
        self.ready_sent = asyncio.Event()

    async def start(self) -> None:
        """Starts the health thread and the task that publishes, then sends Ready."""
        self._health_thread = threading.Thread(
            target=self._health_loop, name="agones-health", daemon=True
        )
        self._health_thread.start()
        self._task = asyncio.create_task(self._run(), name="agones")

    async def _run(self) -> None:
        settings = self.sdk.settings
        while not await self._joinable():
            await asyncio.sleep(0.05)
        while not self.ready_sent.is_set():
            try:
                await self.sync()
                await asyncio.to_thread(self.sdk.ready)
            except AgonesError as e:  # the sidecar may start after the server
                log.warning("Agones: not Ready yet: %s", e)
                await asyncio.sleep(settings.sync_period_s)
                continue
            self.ready_sent.set()
            log.info("Agones: Ready (rooms %s)", sorted(self._published.rooms))
        while True:
            await asyncio.sleep(settings.sync_period_s)
            try:
                await self.sync()
            except AgonesError as e:  # a passing fault: the next round tries again
                log.warning("Agones: publishing rooms failed: %s", e)

    async def sync(self) -> None:
        """Publishes the rooms and the player count where they changed."""
        now = self._state()
        before = self._published
        for room in sorted(now.rooms - before.rooms):
            await asyncio.to_thread(self.sdk.list_add, ROOMS_LIST, room)
        for room in sorted(before.rooms - now.rooms):
            await asyncio.to_thread(self.sdk.list_remove, ROOMS_LIST, room)
        self._published = Published(now.rooms, before.players)
        if now.players != before.players:
            await asyncio.to_thread(self.sdk.set_counter, PLAYERS_COUNTER, now.players)
            self._published = now

    def _health_loop(self) -> None:
        period = self.sdk.settings.health_period_s
        while not self._stop.is_set():
            try:
                if self._healthy():
                    self.sdk.health()
            except AgonesError as e:
                log.warning("Agones: health ping failed: %s", e)
            except Exception:  # a bug: no ping this round (Agones notices), keep the thread
                log.exception("Agones: health check failed")
            self._stop.wait(period)

    async def stop(self) -> None:
        """The health pings and publishing end, then Shutdown to Agones (the server drains)."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, AgonesError):
                await self._task
        self._stop.set()
        if self._health_thread is not None:
            await asyncio.to_thread(self._health_thread.join, self.sdk.settings.timeout_s)
        try:
            await asyncio.to_thread(self.sdk.shutdown)
            log.info("Agones: Shutdown")
        except AgonesError as e:
            log.warning("Agones: Shutdown failed: %s", e)


def for_server(
    hubs: Mapping[str, Any], host: str, port: int, settings: AgonesSettings
) -> AgonesLifecycle:
    """The lifecycle of the app's server: `hubs` its rooms by name (each with `.room`),
    `host` and `port` where it listens (its /healthz is asked before Ready)."""
    probe_host = "127.0.0.1" if host in ("", "0.0.0.0") else "::1" if host == "::" else host

    def state() -> Published:
        rooms = list(hubs.values())
        return Published(frozenset(hubs), sum(h.room.metrics.players for h in rooms))

    def healthy() -> bool:
        return all(h.room.running for h in list(hubs.values()))

    async def joinable() -> bool:
        try:
            reader, writer = await asyncio.wait_for(
                asyncio.open_connection(probe_host, port), settings.timeout_s
            )
        except (OSError, TimeoutError):
            return False
        try:
            writer.write(f"GET /healthz HTTP/1.0\r\nHost: {probe_host}\r\n\r\n".encode())
            status = await asyncio.wait_for(reader.readline(), settings.timeout_s)
        except (OSError, TimeoutError):
            return False
        finally:
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()
        return status.split(b" ")[1:2] == [b"200"]

    return AgonesLifecycle(AgonesSdk(settings), state, healthy, joinable)
