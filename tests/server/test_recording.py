"""Recordings of a room: started and stopped over REST, written while players play, and what
is left of one when the server is killed with SIGKILL (at most the last second lost; a
torn final chunk skipped with a warning, never a crash)."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from pliant.bench.serverproc import ServerProcess
from pliant.cli.main import main
from pliant.client.motion.bvh import read_bvh
from pliant.client.replay import ReplayBot, UpstreamStream, record_stream
from pliant.shared.recording import MAGIC, parse_recording

pytestmark = pytest.mark.slow
KEY = "recording-admin-key"


@pytest.fixture(scope="module")
def stream() -> UpstreamStream:
    return record_stream("clip:punch")


def _client(url: str) -> httpx.AsyncClient:
    """A new connection per request: a busy server may close an idle keep-alive one just
    as it is reused."""
    return httpx.AsyncClient(
        base_url=url, timeout=30.0, limits=httpx.Limits(max_keepalive_connections=0)
    )


async def _until(
    client: httpx.AsyncClient, url: str, ok: object, timeout: float, what: str
) -> list[dict[str, object]]:
    deadline = time.monotonic() + timeout
    got: object = None
    while True:
        try:
            got = (await client.get(url)).json()
        except httpx.TransportError:  # a keep-alive connection the server just closed
            got = None
        if got is not None and callable(ok) and ok(got):
            return got  # type: ignore[return-value]
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}: {got}")
        await asyncio.sleep(0.05)


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory, stream: UpstreamStream) -> Iterator[dict]:  # type: ignore[type-arg]
    """Two players in a room with props, a recording, and the server killed with SIGKILL:
    the file, the server time just before the kill, the bots' names."""
    rec_dir = tmp_path_factory.mktemp("recordings")
    env = {"PLIANT_RECORDINGS_DIR": str(rec_dir), "PLIANT_ADMIN_KEY": KEY}
    with ServerProcess({"admin_key": KEY}, env=env) as srv:
        srv.create_room("rec", "paper", admin_key=KEY)
        url = f"{srv.ws}/ws/rec"
        bots = [ReplayBot(url, stream, f"bot{i}", phase=300 * i) for i in range(2)]
        result: dict[str, object] = {}

        async def scenario() -> None:
            tasks = [asyncio.create_task(b.run(120.0)) for b in bots]
            async with _client(srv.url) as c:
                await _until(
                    c, "/rooms/rec/geometry", lambda g: len(g["avatars"]) == 2, 60.0, "both avatars"
                )
                r = await c.post("/rooms/rec/recordings", headers={"X-Admin-Key": KEY})
                assert r.status_code == 201, r.text
                result["file"] = r.json()["file"]
                # two seconds of room (120 snapshots) on disk, then the kill
                await _until(
                    c,
                    "/rooms/rec/recordings",
                    lambda got: got[0]["frames"] >= 120,
                    60.0,
                    "two seconds recorded",
                )
                result["server_time"] = (await c.get("/rooms/rec")).json()["server_time"]
                assert srv.proc is not None
                os.kill(srv.proc.pid, signal.SIGKILL)
                srv.proc.wait()
            for b in bots:
                b.stop()
            await asyncio.gather(*tasks)

        asyncio.run(scenario())
        result["names"] = [b.stats.name for b in bots]
        yield result


def test_a_server_killed_with_sigkill_loses_at_most_the_last_second(killed: dict) -> None:  # type: ignore[type-arg]
    rec = parse_recording(Path(killed["file"]).read_bytes())
    assert rec.meta["room"] == "rec" and rec.meta["scene"] == "paper"
    assert sorted(p.name for p in rec.players.values()) == killed["names"]
    assert rec.frames, "no frame survived"
    last = rec.frames[-1].time
    assert last >= killed["server_time"] - 1.0, (last, killed["server_time"])
    # every avatar and every free prop is in each frame, ticks in order
    ids = set(rec.players)
    assert all(set(f.bodies) == ids for f in rec.frames[-30:])
    assert {"bottle"} <= set(rec.frames[-1].props)
    ticks = [f.tick for f in rec.frames]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)


def test_a_torn_final_chunk_is_skipped_with_a_warning(
    killed: dict,  # type: ignore[type-arg]
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    data = Path(killed["file"]).read_bytes()
    whole = parse_recording(data)
    torn = tmp_path / "torn.plrec"
    torn.write_bytes(data[:-7])  # the kill cut the last chunk's write short
    rec = parse_recording(torn.read_bytes())
    assert len(rec.warnings) == 1 and "torn" in rec.warnings[0]
    assert 0 < len(rec.frames) < len(whole.frames)
    assert [f.tick for f in rec.frames] == [f.tick for f in whole.frames[: len(rec.frames)]]

    flipped = bytearray(data)
    flipped[-3] ^= 0x40  # a bit of the last chunk's payload
    bad = tmp_path / "flipped.plrec"
    bad.write_bytes(bytes(flipped))
    assert "checksum" in parse_recording(bytes(flipped)).warnings[0]

    # the exporter says so and writes what is intact
    out = tmp_path / "bot0.bvh"
    assert main(["record", "export", str(torn), "--player", "bot0", "--out", str(out)]) == 0
    assert "torn" in capsys.readouterr().err
    bvh = read_bvh(out)
    pid = next(p.player_id for p in rec.players.values() if p.name == "bot0")
    assert bvh.n_frames == sum(pid in f.bodies for f in rec.frames)


def test_a_file_that_is_not_a_recording_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "x.plrec"
    f.write_bytes(b"hello")
    assert main(["record", "export", str(f), "--player", "a"]) == 2
    f.write_bytes(MAGIC)
    assert main(["record", "export", str(f), "--player", "a"]) == 2


def test_recordings_over_rest(tmp_path: Path, stream: UpstreamStream) -> None:
    env = {"PLIANT_RECORDINGS_DIR": str(tmp_path)}
    with ServerProcess({"admin_key": KEY, "rooms": {"r": "empty"}}, env=env) as srv:
        bot = ReplayBot(f"{srv.ws}/ws/r", stream, "solo")

        async def scenario() -> None:
            task = asyncio.create_task(bot.run(120.0))
            h = {"X-Admin-Key": KEY}
            async with _client(srv.url) as c:
                assert (await c.post("/rooms/r/recordings")).status_code == 401
                assert (await c.post("/rooms/nope/recordings", headers=h)).status_code == 404
                bad = await c.post("/rooms/r/recordings", json={"name": "../x"}, headers=h)
                assert bad.status_code == 422
                await _until(
                    c, "/rooms/r/geometry", lambda g: len(g["avatars"]) == 1, 60.0, "the avatar"
                )
                r = await c.post("/rooms/r/recordings", json={"name": "take1"}, headers=h)
                assert r.status_code == 201 and r.json()["running"]
                again = await c.post("/rooms/r/recordings", json={"name": "take1"}, headers=h)
                assert again.status_code == 400 and "exists" in again.text
                await _until(
                    c, "/rooms/r/recordings", lambda g: g[0]["frames"] >= 30, 60.0, "frames"
                )
                assert (await c.delete("/rooms/r/recordings/take1")).status_code == 401
                stopped = await c.delete("/rooms/r/recordings/take1", headers=h)
                assert stopped.status_code == 200 and not stopped.json()["running"]
                gone = await c.delete("/rooms/r/recordings/take1", headers=h)
                assert gone.status_code == 404
                listed = (await c.get("/rooms/r/recordings")).json()
                assert listed == [stopped.json()]
            bot.stop()
            await task

        asyncio.run(scenario())
    rec = parse_recording((tmp_path / "take1.plrec").read_bytes())
    assert rec.warnings == []  # stopped cleanly: every chunk whole
    assert [p.name for p in rec.players.values()] == ["solo"]
    assert len(rec.frames) >= 30
