"""A client that reconnects in a loop, against a real server: it is refused beyond its
address's connection rate, before the upgrade, while a watcher keeps its snapshots and
/healthz keeps answering; and the gate's rules on their own.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator

import httpx
import pytest
import websockets
from websockets.asyncio.client import connect

from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.server.gate import ConnectionGate
from pliant.shared.protocol import Bye, Snapshot


async def probe(url: str, every: float, stop: asyncio.Event) -> list[float]:
    """GET /healthz again and again until `stop` -> how long each took [s] (a timeout of
    5 s counts as 5 s)."""
    took = []
    async with httpx.AsyncClient(base_url=url, timeout=5.0) as client:
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                r = await client.get("/healthz")
                assert r.status_code == 200, r.text
            except httpx.TimeoutException:
                pass
            took.append(time.monotonic() - t0)
            await asyncio.sleep(every)
    return took


async def snapshot_gaps(peer, stop: asyncio.Event) -> list[float]:
    """The time between the bystander's snapshots until `stop` [s]."""
    gaps, last = [], time.monotonic()
    while not stop.is_set():
        try:
            await peer.next(Snapshot, timeout=0.5)
        except TimeoutError:
            continue
        now = time.monotonic()
        gaps.append(now - last)
        last = now
    gaps.append(time.monotonic() - last)
    return gaps


@pytest.fixture(scope="module")
def strict() -> Iterator[BackgroundServer]:
    """A server allowing one connection a second from an address, 5 at once."""
    cfg = ServerConfig(rooms=(("lobby", "empty"),), connections_per_s=1.0, connection_burst=5.0)
    with BackgroundServer(cfg) as bg:
        yield bg


def test_a_reconnecting_flood_is_refused_before_the_upgrade_and_healthz_answers(
    strict, hello, wire
) -> None:
    async def scenario() -> tuple[int, int, float, list[float], list[float], Bye | None]:
        watcher = await wire.Peer.open(strict.ws_url("lobby"))
        await watcher.join(hello("watcher", mode="spectator"))
        stop = asyncio.Event()
        health = asyncio.create_task(probe(strict.url, 0.2, stop))
        gaps = asyncio.create_task(snapshot_gaps(watcher, stop))
        counts = {"open": 0, "refused": 0}

        async def reconnect() -> None:
            while counts["open"] + counts["refused"] < 60:
                try:
                    ws = await connect(strict.ws_url("lobby"), open_timeout=5)
                except websockets.InvalidStatus as e:
                    assert e.response.status_code == 403
                    counts["refused"] += 1
                    continue
                counts["open"] += 1
                await ws.close()

        t0 = time.monotonic()
        await asyncio.gather(*(reconnect() for _ in range(4)))
        elapsed = time.monotonic() - t0
        stop.set()
        took, between = await health, await gaps
        bye = next((x for x in watcher.seen if isinstance(x, Bye)), None)
        await watcher.close()
        return counts["open"], counts["refused"], elapsed, took, between, bye

    opened, refused, elapsed, took, between, bye = wire.run(scenario(), timeout=120.0)
    assert opened + refused >= 60
    assert opened <= 5 + 1.0 * elapsed + 1  # the burst, then one a second (the watcher's)
    assert bye is None
    assert max(took) < 4.5, f"/healthz took {max(took):.2f} s"
    assert max(between) < 3.0, f"a snapshot gap of {max(between):.2f} s"


def test_the_gate_counts_per_address_and_caps_handshakes() -> None:
    gate = ConnectionGate(per_s=2.0, burst=3.0, max_handshakes=4)
    assert [gate.admit("a", 0.0) is None for _ in range(4)] == [True, True, True, False]
    assert gate.admit("b", 0.0) is None  # another address has its own bucket
    assert "busy" in (gate.admit("c", 0.0) or "")  # four handshakes under way
    gate.answered()
    assert gate.admit("c", 0.0) is None
    assert "too many connections from a" in (gate.admit("a", 0.1) or "")
    gate.answered()
    assert gate.admit("a", 0.6) is None  # a second token after half a second
    assert gate.refused == 3
