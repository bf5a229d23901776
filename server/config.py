"""Server configuration: one frozen object, built once at the edge (CLI, environment, file)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from pliant.server.threads import PHYSICS_REALTIME_PRIORITY
from pliant.shared.avatar import TIMESTEP
from pliant.shared.config import check_range
from pliant.shared.errors import ConfigError


@dataclass(frozen=True)
class RoomConfig:
    """How one room runs.

    Attributes:
        timestep: physics step [s] (the paper's 2 ms by default).
        snapshot_rate: state broadcasts per second [Hz].
        max_players: avatars at most.
        require_token: joining needs a token issued through the REST API.
        resume_s: how long a disconnected player's avatar waits for its owner [s].
        realtime_priority: the physics thread's SCHED_FIFO priority where the OS
            grants it (1 to 99), 0 for normal scheduling; see pliant.server.threads.
        max_lag_s: the most a player's jitter buffer may hold records back beyond their
            reference transit [s]; later records are dropped and counted (jitter.py).
    """

    timestep: float = TIMESTEP
    snapshot_rate: float = 60.0
    max_players: int = 32
    require_token: bool = False
    resume_s: float = 10.0
    realtime_priority: int = PHYSICS_REALTIME_PRIORITY
    max_lag_s: float = 0.25

    def __post_init__(self) -> None:
        check_range("timestep", self.timestep, 1e-4, 0.01)
        check_range("snapshot_rate", self.snapshot_rate, 1.0, 240.0)
        if self.snapshot_rate * self.timestep > 1.0:
            raise ConfigError("snapshot_rate must not exceed the physics rate (1 / timestep)")
        check_range("max_players", self.max_players, 1, 64)
        check_range("resume_s", self.resume_s, 0.0, 3600.0)
        check_range("realtime_priority", self.realtime_priority, 0, 99)
        check_range("max_lag_s", self.max_lag_s, 0.01, 10.0)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RoomConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown room settings {sorted(unknown)}; known: {sorted(known)}")
        return cls(**d)


@dataclass(frozen=True)
class ServerConfig:
    """The whole server.

    Attributes:
        host, port: where to listen.
        admin_key: needed for creating/deleting rooms and issuing tokens
            (environment PLIANT_ADMIN_KEY); None leaves the REST API open.
        max_rooms: rooms at most.
        room: defaults for new rooms.
        rooms: rooms created at start-up: name -> scene name.
        connections_per_s: WebSocket connections one address may open per second,
            sustained [1/s]; more are refused at once (HTTP 403, before the upgrade).
        connection_burst: how many one address may open at once beyond that rate.
        max_handshakes: connections at most that have not been answered yet (no
            Welcome or Refuse); more are refused with `busy`.
        shutdown_grace_s: on SIGTERM, how long the server waits [s] at most for its
            connections to take their Bye (the first half) and to close (the second),
            before it exits anyway; with nobody connected it waits for neither.
        health_port: where a thread of its own answers GET /healthz (on `host`),
            which a busy event loop cannot delay (server/health.py); 0 takes a free
            port, None (the default) serves /healthz on `port` alone.
    """

    host: str = "127.0.0.1"
    port: int = 8000
    admin_key: str | None = None
    max_rooms: int = 16
    room: RoomConfig = RoomConfig()
    rooms: tuple[tuple[str, str], ...] = (("demo", "paper"),)
    connections_per_s: float = 50.0
    connection_burst: float = 250.0
    max_handshakes: int = 256
    shutdown_grace_s: float = 5.0
    health_port: int | None = None

    def __post_init__(self) -> None:
        check_range("port", self.port, 0, 65535)
        if self.health_port is not None:
            check_range("health_port", self.health_port, 0, 65535)
            if self.health_port == self.port and self.port != 0:
                raise ConfigError(f"health_port must differ from port ({self.port})")
        check_range("max_rooms", self.max_rooms, 1, 1024)
        check_range("connections_per_s", self.connections_per_s, 0.01, 1e6)
        check_range("connection_burst", self.connection_burst, 1.0, 1e6)
        check_range("max_handshakes", self.max_handshakes, 1, 100_000)
        check_range("shutdown_grace_s", self.shutdown_grace_s, 0.0, 600.0)
        if self.admin_key is not None and len(self.admin_key) < 8:
            raise ConfigError("PLIANT_ADMIN_KEY must be at least 8 characters")

    @classmethod
    def load(
        cls, path: Path | None = None, environ: Mapping[str, str] | None = None, **overrides: Any
    ) -> ServerConfig:
        """From a JSON file (optional), then the environment, then explicit overrides."""
        env = os.environ if environ is None else environ
        data: dict[str, Any] = {}
        if path is not None:
            try:
                data = json.loads(Path(path).read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise ConfigError(f"cannot read server config {path}: {e}") from None
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"{path}: unknown settings {sorted(unknown)}; known: {sorted(known)}")
        if "room" in data:
            data["room"] = RoomConfig.from_dict(data["room"])
        if "rooms" in data:
            data["rooms"] = tuple((str(k), str(v)) for k, v in dict(data["rooms"]).items())
        if env.get("PLIANT_ADMIN_KEY"):
            data["admin_key"] = env["PLIANT_ADMIN_KEY"]
        cfg = cls(**data)
        return replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
