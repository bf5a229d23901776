"""A flood of valid frames at the default limits, over real websockets: one connection
(in a process of its own) sends small valid frames as fast as its socket takes them,
while a well-behaved delta client plays and a probe asks the health responder
(ServerConfig.health_port, a thread of its own) and /healthz on the service's port.

The flooder is cut by the documented limit (Error `rate_limited`, then after
`flood_grace_s` of drops Bye `rate_limited: ...` and close code 1008), served no more
than the frame limit allows meanwhile; the good client keeps its snapshots and its
connection; the health responder answers every probe throughout.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from pliant.client.replay import ReplayBot, UpstreamStream, record_stream
from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.server.session import HANG_UP_S
from pliant.shared.protocol import Limits

ROOM = "lobby"

# The flooder: Hello as a player, then Ping frames (valid, 20 bytes) as fast as the socket
# takes them until the server closes; a second thread reads. Prints what it saw as JSON.
FLOODER = r"""
import json, sys, threading, time
from websockets.sync.client import connect
from websockets.exceptions import ConnectionClosed
from pliant.shared.avatar import AvatarDescription
from pliant.shared.protocol import Bye, Error, Hello, Ping, Pong, Welcome, decode, encode
from pliant.shared.protocol import SnapshotHistory

url = sys.argv[1]
seen = {"errors": [], "bye": None, "pongs": 0, "welcome": False, "sent": 0}
with connect(url, max_size=2**24, open_timeout=30, close_timeout=5) as ws:
    history = SnapshotHistory()
    ws.send(encode(Hello("flooder", avatar=AvatarDescription().to_dict())))
    welcomed = threading.Event()

    def read():
        try:
            for frame in ws:
                msg = decode(frame, snapshots=history)
                if isinstance(msg, Welcome):
                    seen["welcome"] = True
                    welcomed.set()
                elif isinstance(msg, Pong):
                    seen["pongs"] += 1
                elif isinstance(msg, Error):
                    seen["errors"].append(msg.code)
                elif isinstance(msg, Bye):
                    seen["bye"] = msg.reason
        except ConnectionClosed:
            pass
        finally:
            welcomed.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    welcomed.wait(60)
    print("flooding", flush=True)
    frame = encode(Ping(0.0))
    t0 = time.monotonic()
    try:
        while True:
            ws.send(frame)
            seen["sent"] += 1
    except ConnectionClosed:
        pass
    seen["flood_s"] = time.monotonic() - t0
    reader.join(10)
    seen["close_code"] = ws.close_code
print(json.dumps(seen), flush=True)
"""


@pytest.fixture(scope="module")
def stream() -> UpstreamStream:
    return record_stream("clip:punch", seconds=2.0)


@pytest.fixture(scope="module")
def flooded() -> Iterator[BackgroundServer]:
    """The service at its default limits, with the health responder on a free port."""
    cfg = ServerConfig(rooms=((ROOM, "empty"),), health_port=0)
    with BackgroundServer(cfg) as bg:
        yield bg


class Probe:
    """GETs `url` every `every` s from a thread of its own until stopped; keeps
    (sent at, took [s], status or None for no answer within `timeout`)."""

    def __init__(self, url: str, every: float = 0.1, timeout: float = 5.0) -> None:
        self.url, self.every, self.timeout = url, every, timeout
        self.answers: list[tuple[float, float, int | None]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(timeout=self.timeout) as client:
            while not self._stop.is_set():
                t0 = time.monotonic()
                try:
                    status: int | None = client.get(self.url).status_code
                except httpx.HTTPError:
                    status = None
                self.answers.append((t0, time.monotonic() - t0, status))
                self._stop.wait(self.every)

    def __enter__(self) -> Probe:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=self.timeout + 1.0)

    def between(self, lo: float, hi: float) -> list[tuple[float, float, int | None]]:
        return [a for a in self.answers if lo <= a[0] < hi]


def test_a_flood_of_valid_frames_is_cut_by_the_limit_and_hurts_nobody_else(
    flooded: BackgroundServer, stream: UpstreamStream
) -> None:
    limits = Limits()  # the defaults: the server runs with them
    assert flooded.server.limits == limits
    assert flooded.health_url is not None

    async def scenario() -> tuple[ReplayBot, dict[str, object], float, float]:
        good = ReplayBot(flooded.ws_url(ROOM), stream, "good")
        playing = asyncio.create_task(good.run(3600.0))
        while good.stats.joined_at is None and not playing.done():
            await asyncio.sleep(0.02)  # an event the bot sets: its Welcome
        assert not playing.done(), good.stats.errors
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-c",
            FLOODER,
            flooded.ws_url(ROOM),
            stdout=subprocess.PIPE,
        )
        assert proc.stdout is not None
        try:
            line = await asyncio.wait_for(proc.stdout.readline(), 60.0)
            assert line.strip() == b"flooding", line
            t_flood = time.monotonic()
            out = await asyncio.wait_for(proc.stdout.readline(), 60.0)  # the flooder is cut
            t_cut = time.monotonic()
        finally:
            if proc.returncode is None:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(proc.wait(), 30.0)  # it prints, then exits
            if proc.returncode is None:
                proc.kill()
            await proc.wait()
        seen = json.loads(out)
        # the good client plays on: 60 more snapshots after the cut (about 1 s)
        after = good.stats.snapshots + 60
        while good.stats.snapshots < after and not playing.done():
            await asyncio.sleep(0.02)
        good.stop()
        await playing
        return good, seen, t_flood, t_cut

    with Probe(flooded.health_url) as beside, Probe(flooded.url + "/healthz") as on_loop:
        good, seen, t_flood, t_cut = asyncio.run(asyncio.wait_for(scenario(), 120.0))

    # the flooder: welcomed, told rate_limited (once per episode of drops), cut by a
    # documented limit with 1008, served within the frame limit. The flood rule (drops
    # for flood_grace_s) cuts it where the server reads faster than the limit; on a
    # machine so loaded that the server reads less, drops come and go, and the flooder,
    # starved too, falls behind its snapshots and is cut for that (MAX_QUEUED_FRAMES).
    assert seen["welcome"], seen
    assert seen["errors"] and set(seen["errors"]) == {"rate_limited"}, seen  # type: ignore[arg-type]
    # the Bye gets out: after its close frame the server reads and drops the flood unparsed
    # and half-closes (server/linger.py), so the flooder's blocked send returns, its reader
    # runs, and no reset makes its kernel drop the Bye (a close without reading did)
    reason = str(seen["bye"])
    assert reason.startswith(("rate_limited", "the client does not keep up")), seen
    assert seen["close_code"] == 1008, seen
    assert float(seen["flood_s"]) <= limits.flood_grace_s + HANG_UP_S + 8.0, seen  # type: ignore[arg-type]
    flood_s = float(seen["flood_s"])  # type: ignore[arg-type]
    allowed = limits.frame_burst + limits.frames_per_s * flood_s + 1  # + its Hello
    assert int(seen["pongs"]) <= allowed, (seen, allowed)  # type: ignore[call-overload]
    assert int(seen["sent"]) > 2 * allowed, seen  # type: ignore[call-overload]

    # the good client: never dropped, no error, snapshots through the flood and after
    st = good.stats
    assert st.reconnects == 0 and st.errors == [] and st.nonfinite == 0, st.errors
    times = [t for t in st.snapshot_times if t_flood <= t <= t_cut]
    assert len(times) > 10, "the good client got no snapshots during the flood"
    edges = [t_flood, *times, t_cut]
    gap = max(b - a for a, b in itertools.pairwise(edges))
    assert gap < 3.0, f"a snapshot gap of {gap:.2f} s during the flood"
    assert any(t > t_cut for t in st.snapshot_times)

    # the health responder answered every probe, during the flood too
    during = beside.between(t_flood, t_cut)
    assert during, "no health probe during the flood"
    assert all(status == 200 for _, _, status in beside.answers), beside.answers
    took = sorted(t for _, t, _ in during)
    loop = sorted(t for _, t, _ in on_loop.between(t_flood, t_cut))
    print(
        f"flood {flood_s:.2f} s, {seen['sent']} frames sent, {seen['pongs']} answered; "
        f"health responder p50 {took[len(took) // 2] * 1e3:.1f} ms max {took[-1] * 1e3:.1f} ms; "
        f"/healthz on the loop max {loop[-1] * 1e3 if loop else float('nan'):.1f} ms"
    )


# a bot sends about 51 frames a second; after a stall the socket buffers hold about 25 of
# them (server/session.py receive_buffer_bytes, client/net.py), read at once: above 8
STALL_LIMITS = Limits(frames_per_s=80.0, frame_burst=8.0)


@pytest.fixture(scope="module")
def stalling() -> Iterator[BackgroundServer]:
    """The service with a frame burst below what the socket buffers hold of a bot's frames."""
    cfg = ServerConfig(rooms=((ROOM, "empty"),))
    with BackgroundServer(cfg, limits=STALL_LIMITS) as bg:
        yield bg


def test_the_servers_own_stall_does_not_rate_limit_an_honest_client(
    stalling: BackgroundServer, stream: UpstreamStream
) -> None:
    # The server's event loop blocks for 4 s (a garbage collection, a busy loop: what
    # the soak saw): the bot keeps its schedule, the batches its socket buffers take wait
    # there (then it skips) and are read at once when the loop runs again, above the frame
    # burst. That burst is the server's making: it must not cost the client an Error or
    # its stream.
    loop = stalling.server.hubs[ROOM].task.get_loop()
    stall_s = 4.0

    async def scenario() -> ReplayBot:
        bot = ReplayBot(stalling.ws_url(ROOM), stream, "patient")
        playing = asyncio.create_task(bot.run(3600.0))
        while bot.stats.snapshots < 60 and not playing.done():
            await asyncio.sleep(0.02)  # joined and playing (events the bot counts)
        assert not playing.done(), bot.stats.errors
        batches = bot.stats.batches
        done = threading.Event()
        loop.call_soon_threadsafe(lambda: (time.sleep(stall_s), done.set()))
        while not done.is_set():
            await asyncio.sleep(0.02)
        assert bot.stats.batches - batches > 2 * STALL_LIMITS.frame_burst  # they waited
        assert bot.stats.congested_batches > 0  # and then the bot skipped: its socket was full
        after = bot.stats.snapshots + 120  # the backlog read, and 2 s more of play
        while bot.stats.snapshots < after and not playing.done():
            await asyncio.sleep(0.02)
        bot.stop()
        await playing
        return bot

    bot = asyncio.run(asyncio.wait_for(scenario(), 120.0))
    st = bot.stats
    assert st.errors == [] and st.reconnects == 0, st.errors
    assert stalling.server.hubs[ROOM].room.metrics.rejected == 0  # nothing dropped
