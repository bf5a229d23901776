"""`pliant load`: replaying bots against a running server, its /metrics scraped throughout.

N bots (`pliant.client.replay`: recorded Upstream streams, no simulation of their own)
start joining a room over `ramp` seconds; each plays until `duration` seconds after the
start of the run, counted from its Welcome (the time its join took is not counted).
Each measures its snapshot rate, gaps, Errors, reconnects and latency (input -> its avatar
in a snapshot); the server's /metrics is scraped every `scrape_s` (players, real-time
factor, tick lateness, bytes, resets, the process's CPU and RSS), and the kernel's queues of
the connections to the server's port read at the same time (`socket_queues`: what the
server has not read, what the bots could not send). A child process runs the
machine's floor meanwhile: a loop on the room's 2 ms schedule that does nothing, whose
lateness is what the OS alone costs (`pliant.bench.server_joins.floor`, through the room's Ticker).

The report (`load.json`, `load.png`; pliant.bench.load_report) states the soak's figures:
RSS growth after the first 5 minutes, tick lateness p99.9 against the floor's, reconnects,
resets, errors.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from pliant.bench.scrape import Scrape, SocketQueues, socket_queues
from pliant.client.replay import ReplayBot, ReplayStats, UpstreamStream, record_stream
from pliant.shared.errors import ConfigError

SCRAPE_S = 1.0  # [s] between /metrics scrapes
FLOOR_STEP_S = 0.002  # [s] the floor loop's schedule (the room's default step)


@dataclass(frozen=True)
class LoadConfig:
    """server: http(s)://host:port; room: created (scene `empty`) if missing; bots; ramp
    [s] over which they start joining; duration [s]: bot i plays duration - ramp i / bots
    seconds from its Welcome (a join's own time, a compile on a busy server, is not
    counted, so that every bot plays on a slow machine too); motion: what they replay."""

    server: str
    room: str
    bots: int
    ramp: float
    duration: float
    motion: str = "clip:punch"
    scrape_s: float = SCRAPE_S
    admin_key: str | None = None

    def __post_init__(self) -> None:
        if not self.server.startswith(("http://", "https://")):
            raise ConfigError(f"--server {self.server!r}: give http://HOST:PORT")
        if not 1 <= self.bots <= 64:
            raise ConfigError(f"--bots {self.bots}: 1 to 64")
        if not 0.0 <= self.ramp < self.duration:
            raise ConfigError(f"--ramp {self.ramp} must be in [0, --duration {self.duration})")
        if not 0.1 <= self.scrape_s <= 60.0:
            raise ConfigError(f"scrape interval {self.scrape_s} s: 0.1 to 60")

    @property
    def ws(self) -> str:
        return "ws" + self.server.removeprefix("http") + f"/ws/{self.room}"


@dataclass
class LoadRun:
    """What a run collected: the bots' stats, the scrapes, the floor's lateness [s], and
    the clock's value at the start [s]."""

    config: LoadConfig
    bots: list[ReplayStats]
    scrapes: list[Scrape]
    floor: list[float]
    t0: float
    room_info: dict[str, Any]
    load_cpu_s: float = float("nan")  # this process's CPU while the bots played [s]
    load_wall_s: float = float("nan")  # ... and the wall time it took [s]
    #: the kernel's queues of the connections to the server's port, at every scrape (on
    #: this machine: empty lists for a server elsewhere, but for the bots' own side)
    queues: list[SocketQueues] = field(default_factory=list)


def _cpu_s() -> float:
    """This process's CPU time so far, every thread [s]."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


async def _ensure_room(client: httpx.AsyncClient, cfg: LoadConfig) -> None:
    r = await client.get(f"/rooms/{cfg.room}")
    if r.status_code == 200:
        return
    headers = {"X-Admin-Key": cfg.admin_key} if cfg.admin_key else {}
    body = {"name": cfg.room, "scene": "empty", "config": {"max_players": max(cfg.bots, 32)}}
    made = await client.post("/rooms", json=body, headers=headers)
    if made.status_code != 201:
        raise ConfigError(
            f"room {cfg.room!r} is not on {cfg.server} and creating it failed: "
            f"{made.status_code} {made.text}"
        )


def _floor_process(seconds: float) -> subprocess.Popen[bytes]:
    code = (
        "import json, sys; from pliant.bench.server_joins import floor; "
        f"late = floor({max(int(seconds / FLOOR_STEP_S), 1)}, {FLOOR_STEP_S}); "
        "sys.stdout.write(json.dumps(late.tolist()))"
    )
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)


async def _scrape_loop(
    client: httpx.AsyncClient,
    cfg: LoadConfig,
    out: list[Scrape],
    queues: list[SocketQueues],
    stop: asyncio.Event,
) -> None:
    port = httpx.URL(cfg.server).port or (443 if cfg.server.startswith("https") else 80)
    while not stop.is_set():
        t = time.monotonic()
        queues.append(socket_queues(port, t))
        with contextlib.suppress(httpx.HTTPError):
            r = await client.get("/metrics")
            if r.status_code == 200:
                out.append(Scrape.of(time.monotonic(), r.text, cfg.room))
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), max(cfg.scrape_s - (time.monotonic() - t), 0.0))


async def run_load(cfg: LoadConfig, stream: UpstreamStream | None = None) -> LoadRun:
    """Run the bots and the scraper; `stream`: the records to replay (default: recorded
    here from `cfg.motion`, one loop of it)."""
    if stream is None:
        stream = await asyncio.to_thread(record_stream, cfg.motion)
    assert stream is not None
    limits = httpx.Limits(max_keepalive_connections=0)  # a busy server closes idle ones
    async with httpx.AsyncClient(base_url=cfg.server, timeout=30.0, limits=limits) as client:
        try:
            await _ensure_room(client, cfg)
        except httpx.HTTPError as e:
            raise ConfigError(f"cannot reach {cfg.server}: {e!r}") from None
        scrapes: list[Scrape] = []
        queues: list[SocketQueues] = []
        stop = asyncio.Event()
        t0 = time.monotonic()
        floor = _floor_process(cfg.duration)
        scraper = asyncio.create_task(_scrape_loop(client, cfg, scrapes, queues, stop))
        phase = max(stream.length // max(cfg.bots, 1), 1)
        bots = [
            ReplayBot(cfg.ws, stream, f"load{i}", phase=(i * phase) % stream.length)
            for i in range(cfg.bots)
        ]

        async def one(i: int, bot: ReplayBot) -> ReplayStats:
            start = cfg.ramp * i / cfg.bots
            await asyncio.sleep(start)
            return await bot.run(cfg.duration - start)

        cpu0, wall0 = _cpu_s(), time.monotonic()
        try:
            stats = await asyncio.gather(*(one(i, b) for i, b in enumerate(bots)))
        finally:
            stop.set()
            await scraper
        cpu_s, wall_s = _cpu_s() - cpu0, time.monotonic() - wall0
        info_r = await client.get(f"/rooms/{cfg.room}")
        info: dict[str, Any] = info_r.json() if info_r.status_code == 200 else {}
    out, _ = await asyncio.to_thread(floor.communicate)
    floor_late = json.loads(out or b"[]")
    return LoadRun(cfg, list(stats), scrapes, floor_late, t0, info, cpu_s, wall_s, queues)


def run(cfg: LoadConfig, out_dir: Path) -> dict[str, Any]:
    """Run, write `load.json` and `load.png` into out_dir; -> the report."""
    from pliant.bench.load_report import plot, report

    result = asyncio.run(run_load(cfg))
    rep = report(result)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "load.json").write_text(json.dumps(rep, indent=2))
    plot(rep, out_dir / "load.png")
    return rep
