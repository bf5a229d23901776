"""The health responder (server/health.py): GET /healthz on a port and thread of its own,
against a real server; and the rule on its own (a stalled loop, a stopped room)."""

from __future__ import annotations

import asyncio

import httpx

from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.server.health import BEAT_S, LOOP_STALL_S, LoopBeat, health


def test_the_responder_answers_on_its_own_port_and_names_a_stopped_room(wire) -> None:
    cfg = ServerConfig(rooms=(("a", "empty"), ("b", "empty")), health_port=0)
    with BackgroundServer(cfg) as bg:
        assert bg.health_url is not None and f":{bg.port}/" not in bg.health_url
        r = httpx.get(bg.health_url, timeout=10.0)
        assert r.status_code == 200
        body = r.json()
        assert body["status"] == "ok" and body["rooms"] == 2
        assert 0.0 <= body["loop_lag_s"] < LOOP_STALL_S
        assert httpx.head(bg.health_url, timeout=10.0).status_code == 200
        other = httpx.get(bg.health_url.replace("/healthz", "/metrics"), timeout=10.0)
        assert other.status_code == 404
        wire.break_physics(bg.server.hubs["b"].room)
        r = httpx.get(bg.health_url, timeout=10.0)
        assert r.status_code == 503
        assert "'b'" in r.json()["detail"] and "the simulation broke" in r.json()["detail"]
        # the service's own /healthz says the same
        assert httpx.get(bg.url + "/healthz", timeout=10.0).status_code == 503
    assert bg.health_url is not None
    try:
        httpx.get(bg.health_url, timeout=2.0)
    except httpx.ConnectError:
        pass  # stopped with the server
    else:
        raise AssertionError("the health responder outlived the server")


def test_off_by_default() -> None:
    with BackgroundServer(ServerConfig(rooms=())) as bg:
        assert bg.health_url is None


def test_a_loop_silent_for_longer_than_the_stall_limit_is_unhealthy() -> None:
    now = [100.0]
    beat = LoopBeat(clock=lambda: now[0])

    async def one_beat() -> None:
        task = asyncio.create_task(beat.run())
        await asyncio.sleep(0)
        task.cancel()

    asyncio.run(one_beat())
    assert health({}, beat.lag(now[0] + BEAT_S)) == (
        200,
        {"status": "ok", "rooms": 0, "loop_lag_s": 0.0},
    )
    status, body = health({}, beat.lag(now[0] + BEAT_S + LOOP_STALL_S + 1.0))
    assert status == 503 and "has not run for 31.0 s" in body["detail"]
    assert health({}) == (200, {"status": "ok", "rooms": 0})  # no heartbeat: no lag
