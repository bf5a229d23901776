"""The client's network shell against a scripted server over real loopback websockets:
the join's three outcomes, messages both ways, and no socket left open on any path."""

from __future__ import annotations

import asyncio
import gc
import itertools
import socket
from types import SimpleNamespace

import pytest

from pliant.client.net import READ_SLICE_S, ConnectionRefused, Link, ServerGone
from pliant.shared.avatar import AvatarModel
from pliant.shared.protocol import Hello, Ping, Refuse, Upstream
from pliant.shared.protocol.messages import PlayerId

HELLO = Hello("tester", avatar_hash="0" * 64)


def test_a_join_returns_the_welcome_and_messages_flow_both_ways(
    avatar: AvatarModel, fake_server: SimpleNamespace
) -> None:
    welcome = fake_server.welcome(avatar)

    async def main() -> None:
        async with fake_server.serve(lambda hello: welcome) as srv:
            link = Link(srv.url)
            got = await link.connect(HELLO)
            assert got == welcome
            await link.send(Ping(1.5))
            await link.close()
            await srv.closed.wait()
            assert srv.connections == [[HELLO, Ping(1.5)]]
            assert link.bytes_out > 0 and link.bytes_in > 0

    asyncio.run(main())


def test_a_refusal_raises_with_the_servers_code_and_closes_the_socket(
    fake_server: SimpleNamespace,
) -> None:
    async def main() -> None:
        async with fake_server.serve(lambda hello: Refuse("room_full", "12 of 12")) as srv:
            link = Link(srv.url)
            with pytest.raises(ConnectionRefused, match="room_full: 12 of 12") as err:
                await link.connect(HELLO)
            assert err.value.code == "room_full"
            assert link.closed.is_set()

    asyncio.run(main())
    gc.collect()  # an unclosed socket would warn here (warnings are errors)


def test_a_server_that_never_answers_is_gone_after_the_timeout(
    fake_server: SimpleNamespace,
) -> None:
    async def main() -> None:
        async with fake_server.serve(lambda hello: None) as srv:
            link = Link(srv.url)
            with pytest.raises(ServerGone, match="no answer to the join"):
                await link.connect(HELLO, timeout=0.2)
            assert link.closed.is_set()
            await srv.closed.wait()  # the client closed its end

    asyncio.run(main())
    gc.collect()


def test_nobody_listening_is_server_gone() -> None:
    with socket.socket() as s:  # a port that was free a moment ago, and is closed now
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]

    async def main() -> None:
        with pytest.raises(ServerGone, match="cannot reach"):
            await Link(f"ws://127.0.0.1:{port}/ws/x").connect(HELLO, timeout=5.0)

    asyncio.run(main())


def test_sending_on_a_closed_link_is_server_gone(
    avatar: AvatarModel, fake_server: SimpleNamespace
) -> None:
    async def main() -> None:
        async with fake_server.serve(lambda hello: fake_server.welcome(avatar)) as srv:
            link = Link(srv.url)
            await link.connect(HELLO)
            await link.close()
            await link.close()  # twice is fine
            with pytest.raises(ServerGone, match="closed"):
                await link.send(Upstream(0, [[0.0]], [1.0]))

    asyncio.run(main())


def test_a_backlog_of_frames_lets_the_rest_of_the_loop_run_between_them(
    avatar: AvatarModel,
) -> None:
    """A busy client finds many frames waiting at once; decoding them all in one go held
    its loop (a bot's Bye on SIGTERM came after the process had been ended). Another task
    of the loop runs after every READ_SLICE_S of reading: here each frame is made to
    cost a quarter of it (the link's slice clock), so at least every 4 frames."""
    from websockets.asyncio.server import serve

    from pliant.shared.protocol import Pong, ServerConnection, Welcome

    welcome = Welcome(
        player_id=PlayerId(1), resume_id="r", avatar_mjcf=avatar.mjcf,
        avatar_hash=avatar.hash, timestep=0.002, gains={"kp": avatar.kp, "kv": avatar.kv},
        joint_names=avatar.joint_names, server_step=0, server_time=0.0, snapshot_rate=60.0,
        torque_limits=avatar.torque_limit,
    )  # fmt: skip
    burst = 64

    async def handle(ws) -> None:  # type: ignore[no-untyped-def]
        conn = ServerConnection()
        conn.receive_data(await ws.recv())
        conn.events_received()
        conn.send(welcome)
        for i in range(burst):
            conn.send(Pong(float(i), 0.0))
        for out in conn.data_to_send():
            await ws.send(out)
        await ws.wait_closed()

    async def main() -> list[int]:
        async with serve(handle, "127.0.0.1", 0) as server:
            port = next(iter(server.sockets)).getsockname()[1]
            ticks = itertools.count()
            link = Link(
                f"ws://127.0.0.1:{port}/ws/test",
                slice_clock=lambda: next(ticks) * READ_SLICE_S / 4,  # a frame: a quarter
            )
            await link.connect(HELLO)
            seen: list[int] = []  # the inbox's size at each turn of the other task
            while link.inbox.qsize() < burst:
                seen.append(link.inbox.qsize())
                await asyncio.sleep(0)
            await link.close()
            return seen

    seen = asyncio.run(main())
    steps = [b - a for a, b in itertools.pairwise(seen)] + [burst - seen[-1]]
    assert max(steps) <= 4 + 1, f"frames handed over {max(steps)} at a time: {seen}"
