"""The sans-I/O connections: bytes in, events out; no sockets, a fake clock."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from pliant.shared.errors import ConfigError, ProtocolError
from pliant.shared.protocol.codec import decode, encode
from pliant.shared.protocol.connection import (
    CLOSE_ABNORMAL,
    CLOSE_POLICY,
    ClientConnection,
    ServerConnection,
    State,
    broadcast,
)
from pliant.shared.protocol.limits import Limits
from pliant.shared.protocol.messages import (
    AvatarBodies,
    Bye,
    Error,
    Hello,
    Message,
    Ping,
    PlayerId,
    Pong,
    Refuse,
    Snapshot,
    Upstream,
    Welcome,
)

HASH = "ab" * 32


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def hello(mode: str = "full") -> Hello:
    return Hello(player_name="ada", avatar_hash=HASH, mode=mode)  # type: ignore[arg-type]


def welcome() -> Welcome:
    return Welcome(
        player_id=PlayerId(3),
        resume_id="r3",
        avatar_mjcf="<mujoco/>",
        avatar_hash=HASH,
        timestep=0.002,
        gains={"kp": np.ones(4), "kv": np.ones(4)},
        joint_names=["a", "b", "c", "d"],
        server_step=0,
        server_time=0.0,
        snapshot_rate=60.0,
        torque_limits=np.full(4, 50.0),
    )


def batch(first: int = 0, torques: bool = True) -> Upstream:
    return Upstream(first, np.zeros((10, 4)), np.ones(10), np.zeros((10, 4)) if torques else None)


def snapshot(tick: int, players: tuple[int, ...] = (3,)) -> Snapshot:
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    bodies = [AvatarBodies(PlayerId(p), np.full((4, 3), 0.01 * tick + p), quat) for p in players]
    return Snapshot(tick, tick * 0.016, bodies)


def pump(
    a: ServerConnection | ClientConnection, b: ServerConnection | ClientConnection
) -> list[Message]:
    """Move a's output into b; -> b's events."""
    for frame in a.data_to_send():
        b.receive_data(frame)
    return b.events_received()


def sent(conn: ServerConnection) -> list[Message]:
    return [decode(frame) for frame in conn.data_to_send()]


def handshake(
    mode: str = "full", clock: Clock | None = None
) -> tuple[ClientConnection, ServerConnection]:
    clock = clock or Clock()
    client = ClientConnection(clock=clock)
    server = ServerConnection(clock=clock)
    client.send(hello(mode))
    assert pump(client, server) == [hello(mode)]
    server.send(welcome())
    assert pump(server, client) == [welcome()]
    return client, server


def test_handshake_then_traffic_then_bye() -> None:
    client, server = handshake()
    assert client.state is State.OPEN and server.state is State.OPEN
    assert server.hello == hello() and client.welcome == welcome()
    client.send(batch(0))
    client.send(batch(10))
    client.send(Ping(1.25))
    events = pump(client, server)
    assert [type(e) for e in events] == [Upstream, Upstream, Ping]
    assert events[1] == batch(10)  # the second batch was delta-coded and decoded alike
    for tick in range(4):
        server.send(snapshot(tick))
    server.send(Pong(1.25, 0.5))
    events = pump(server, client)
    assert [type(e) for e in events] == [Snapshot] * 4 + [Pong]
    assert np.allclose(events[3].bodies[0].positions, 3.03, atol=1e-3)  # type: ignore[union-attr]
    client.send(Bye("done"))
    assert client.state is State.CLOSED
    assert pump(client, server) == [Bye("done")]
    assert server.state is State.CLOSED and server.close_reason == "done"


def test_refuse_closes_both_ends() -> None:
    client = ClientConnection()
    server = ServerConnection()
    client.send(hello())
    pump(client, server)
    server.send(Refuse("room_full", "8 players"))
    assert server.state is State.CLOSED
    assert pump(server, client) == [Refuse("room_full", "8 players")]
    assert client.state is State.CLOSED and client.close_reason == "room_full: 8 players"


def test_version_mismatch_is_refused_and_closed() -> None:
    server = ServerConnection()
    server.receive_data(encode(Hello(player_name="ada", avatar_hash=HASH, protocol_version=2)))
    assert sent(server) == [Refuse("version_mismatch", "client speaks 2, server 3")]
    assert server.state is State.CLOSED
    wire = msgpack.unpackb(encode(hello()))
    wire["v"] = 9
    server = ServerConnection()
    server.receive_data(msgpack.packb(wire))
    [refuse] = sent(server)
    assert isinstance(refuse, Refuse) and refuse.code == "version_mismatch"
    assert server.state is State.CLOSED


def test_hello_must_come_first() -> None:
    server = ServerConnection()
    server.receive_data(encode(batch()))
    [refuse] = sent(server)
    assert isinstance(refuse, Refuse) and refuse.code == "unexpected"
    assert server.state is State.CLOSED
    assert server.events_received() == []


def test_garbage_before_hello_is_refused() -> None:
    server = ServerConnection()
    server.receive_data(b"\xc1 not msgpack")
    [refuse] = sent(server)
    assert isinstance(refuse, Refuse) and refuse.code == "malformed"
    assert server.state is State.CLOSED


def test_upstream_before_welcome_is_an_error_not_an_event() -> None:
    server = ServerConnection()
    server.receive_data(encode(hello()))
    server.receive_data(encode(batch()))
    assert server.events_received() == [hello()]
    [error] = sent(server)
    assert error == Error("unexpected", "Upstream before Welcome")
    assert server.state is State.CONNECTING
    server.send(welcome())
    assert server.state is State.OPEN


def test_order_violations_when_open() -> None:
    _client, server = handshake()
    server.data_to_send()
    server.receive_data(encode(hello()))  # a second Hello
    server.receive_data(encode(snapshot(0)))  # a server's message
    assert server.events_received() == []
    codes = [m.code for m in sent(server) if isinstance(m, Error)]
    assert codes == ["unexpected", "unexpected"]
    assert server.state is State.OPEN and server.error_count == 2


def test_mode_decides_whether_torques_come() -> None:
    _, server = handshake("thin")
    server.receive_data(encode(batch(torques=True)))
    assert server.events_received() == []
    [error] = sent(server)
    assert isinstance(error, Error) and error.code == "bad_shape"
    server.receive_data(encode(batch(torques=False)))
    assert len(server.events_received()) == 1
    client, _ = handshake("full")
    with pytest.raises(ProtocolError):
        client.send(batch(torques=False))


def test_invalid_frames_never_raise_and_are_answered() -> None:
    _, server = handshake()
    for frame in (b"", b"\xff\xff", b"\x81\xa1t\xa4Nope", encode(Bye())[:-2]):
        server.receive_data(frame)
    errors = sent(server)
    assert len(errors) == 4 and all(isinstance(e, Error) for e in errors)
    assert server.state is State.OPEN
    assert server.last_error is not None


def test_local_misuse_raises() -> None:
    client = ClientConnection()
    with pytest.raises(ProtocolError):
        client.send(Ping(0.0))  # Hello first
    client.send(hello())
    with pytest.raises(ProtocolError):
        client.send(batch())  # before Welcome
    with pytest.raises(ProtocolError):
        client.send(hello())  # twice
    with pytest.raises(ProtocolError):
        client.send(welcome())  # the server's
    server = ServerConnection()
    with pytest.raises(ProtocolError):
        server.send(welcome())  # before Hello
    client.send(Bye())
    with pytest.raises(ProtocolError):
        client.send(Ping(0.0))  # closed


def test_flood_is_rate_limited_then_closed() -> None:
    clock = Clock()
    limits = Limits(frames_per_s=100, frame_burst=20, flood_grace_s=1.0)
    client = ClientConnection(clock=clock)
    server = ServerConnection(clock=clock, limits=limits)
    client.send(hello())
    pump(client, server)
    server.send(welcome())
    server.data_to_send()
    frame = encode(Ping(0.0))
    for _ in range(30):  # a burst of 30 at once: 19 pass (Hello took a token), one Error
        server.receive_data(frame)
    assert len(server.events_received()) == 19
    assert sent(server) == [Error("rate_limited", "frames dropped")]
    assert server.state is State.OPEN
    for _ in range(150):  # 300 frames/s for half a second: about one in three passes
        clock.now += 1 / 300
        server.receive_data(frame)
    assert server.state is State.OPEN
    assert sent(server) == []  # one Error per episode
    for _ in range(200):
        clock.now += 1 / 300
        server.receive_data(frame)
    assert server.state is State.CLOSED and server.close_code == CLOSE_POLICY
    assert server.close_reason is not None and server.close_reason.startswith("rate_limited")
    [bye] = sent(server)
    assert isinstance(bye, Bye) and bye.reason.startswith("rate_limited")


def test_rate_within_the_limits_is_never_dropped() -> None:
    clock = Clock()
    _, server = handshake(clock=clock)
    server.data_to_send()
    for first in range(0, 10_000, 10):  # 100 batches a second for 10 s
        clock.now += 0.01
        server.receive_data(encode(batch(first)))
    assert server.dropped_frames == 0 and server.state is State.OPEN
    assert sent(server) == []


def test_too_many_errors_in_a_window_close() -> None:
    clock = Clock()
    limits = Limits(max_errors=5, error_window_s=10.0)
    server = ServerConnection(clock=clock, limits=limits)
    server.receive_data(encode(hello()))
    server.send(welcome())
    server.data_to_send()
    for _ in range(4):
        clock.now += 1.0
        server.receive_data(b"junk")
    assert server.state is State.OPEN
    clock.now += 1.0
    server.receive_data(b"junk")
    assert server.state is State.CLOSED and server.close_code == CLOSE_POLICY
    frames = sent(server)
    assert [type(m) for m in frames] == [Error] * 5 + [Bye]
    assert frames[-1].reason.startswith("too_many_errors")  # type: ignore[union-attr]
    server.receive_data(b"junk")  # closed: ignored
    assert server.data_to_send() == []


def test_errors_spread_out_do_not_close() -> None:
    clock = Clock()
    server = ServerConnection(clock=clock, limits=Limits(max_errors=3, error_window_s=5.0))
    server.receive_data(encode(hello()))
    for _ in range(20):
        clock.now += 3.0
        server.receive_data(b"junk")
    assert server.state is State.CONNECTING and server.error_count == 20


def test_client_counts_bad_frames_from_the_server_and_closes() -> None:
    client = ClientConnection(limits=Limits(max_errors=3))
    client.send(hello())
    client.data_to_send()
    client.receive_data(encode(snapshot(0)))  # before Welcome
    client.receive_data(b"junk")
    assert client.state is State.CONNECTING and client.error_count == 2
    client.receive_data(encode(Ping(0.0)))  # the client's own kind of message
    assert client.state is State.CLOSED
    [bye] = [decode(f) for f in client.data_to_send()]
    assert isinstance(bye, Bye)


def test_eof_closes() -> None:
    client, server = handshake()
    server.receive_eof()
    assert server.state is State.CLOSED and server.close_code == CLOSE_ABNORMAL
    server.close("again")  # nothing happens
    assert server.data_to_send() == []
    client.close("going")
    assert [decode(f) for f in client.data_to_send()] == [Bye("going")]


def test_broadcast_encodes_once_per_history_and_late_joiners_catch_up() -> None:
    pairs = [handshake() for _ in range(3)]
    servers = [s for _, s in pairs]
    for s in servers:
        s.data_to_send()
    assert broadcast(snapshot(0, (3, 4)), servers[:2]) == 1
    _late_client, _late_server = pairs[2]
    encodings = []
    for tick in range(1, 5):
        encodings.append(broadcast(snapshot(tick, (3, 4)), servers))
    assert encodings[0] == 2 and encodings[-1] == 1  # the late joiner's history caught up
    for client, server in pairs:
        events = pump(server, client)
        assert isinstance(events[-1], Snapshot)
        assert np.allclose(events[-1].bodies[1].positions, 4.04, atol=1e-3)


def test_limits_are_validated() -> None:
    with pytest.raises(ConfigError):
        Limits(frames_per_s=0)
    with pytest.raises(ConfigError):
        Limits(max_errors=0)


def test_application_rejections_and_text_frames_count_like_bad_frames() -> None:
    from pliant.shared.protocol import (
        Error,
        Hello,
        ServerConnection,
        State,
        Welcome,
        decode,
        encode,
    )

    conn = ServerConnection(clock=lambda: 0.0)
    conn.receive_data(encode(Hello("p", avatar_hash="a" * 64)))
    conn.events_received()
    conn.send(Welcome(1, "r", "", "b" * 64, 0.002, {}, (), 0, 0.0, 60.0, np.zeros(0)))
    conn.data_to_send()
    conn.reject("bad_shape", "your avatar has 53 DoFs")
    conn.receive_text(10)
    sent = [decode(f) for f in conn.data_to_send()]
    assert [type(m) for m in sent] == [Error, Error]
    assert [m.code for m in sent] == ["bad_shape", "malformed"]  # type: ignore[union-attr]
    assert conn.error_count == 2 and conn.state is State.OPEN


def joined(
    limits: Limits, stalled: Clock | None = None, step_s: float | None = None
) -> tuple[Clock, ClientConnection, ServerConnection]:
    """A client and a server with `limits` (and the server's `stalled` clock and `step_s`),
    on one clock, past Hello and Welcome."""
    clock = Clock()
    client = ClientConnection(clock=clock)
    server = ServerConnection(clock=clock, limits=limits, stalled=stalled, step_s=step_s)
    client.send(hello())
    pump(client, server)
    server.send(welcome())
    pump(server, client)
    return clock, client, server


def test_a_delta_stream_broken_by_dropped_frames_is_told_once_and_resumes_on_a_key_batch() -> None:
    # A client whose frames bunched up (a stalled loop) loses some to the limits; its next
    # deltas cannot continue what the server holds. That is not the client's fault: it is
    # told once, not counted towards too_many_errors, and its next key batch goes on.
    clock, client, server = joined(Limits(frames_per_s=100, frame_burst=5, flood_grace_s=1.0))
    for first in range(0, 100, 10):  # ten delta-coded batches at once: five are dropped
        client.send(batch(first))
    assert len(pump(client, server)) == 4  # Hello took the fifth token
    assert server.dropped_frames == 6
    for first in range(100, 300, 10):  # in time again, but the stream has a hole
        clock.now += 0.02
        client.send(batch(first))
        pump(client, server)
    codes = [m.code for m in sent(server) if isinstance(m, Error)]
    assert codes == ["rate_limited", "malformed"]  # the drop, and the hole said once
    assert server.state is State.OPEN and server.error_count == 0
    # the client heard rate_limited: its next batch is key-coded and goes through
    reply = server.data_to_send()
    assert reply == []
    server.send(Error("rate_limited", "frames dropped"))
    pump(server, client)
    clock.now += 0.02
    client.send(batch(300))
    assert pump(client, server) == [batch(300)]
    clock.now += 0.02
    client.send(batch(310))  # and a delta after it continues
    assert pump(client, server) == [batch(310)]


def test_a_second_hole_in_one_episode_of_drops_is_mended_by_the_gap_notice_alone() -> None:
    # A starved client bunches up twice within flood_grace_s: the second drop is part of
    # the same episode, so no second rate_limited is said. The gap notice must then be
    # enough for the client to send a key batch, or every delta after it is refused.
    clock, client, server = joined(Limits(frames_per_s=100, frame_burst=5, flood_grace_s=1.0))
    step = 0
    for burst in range(2):
        for _ in range(10):  # a bunch at once: some are dropped
            client.send(batch(step))
            step += 10
        pump(client, server)
        clock.now += 0.02
        client.send(batch(step))  # in time, but a delta over the hole
        step += 10
        pump(client, server)
        codes = [m.code for m in pump(server, client) if isinstance(m, Error)]
        assert codes == (["rate_limited", "malformed"] if burst == 0 else ["malformed"])
        clock.now += 0.02
        client.send(batch(step))  # the client heard it: a key batch, and it goes through
        assert pump(client, server) == [batch(step)]
        step += 10
        clock.now += 0.3  # the second burst comes within the grace of the first
    clock.now += 0.02
    client.send(batch(step))
    assert pump(client, server) == [batch(step)]
    assert server.state is State.OPEN and server.error_count == 0


def test_an_honest_burst_after_a_one_second_stall_is_not_limited() -> None:
    # 100 batches a second (the fastest client the limits are made for) and a Ping a
    # second; its process stalls for 1 s, then sends what it owes at once.
    clock = Clock()
    client, server = handshake(clock=clock)
    step = 0
    for _ in range(3):
        for _ in range(100):  # a second in time
            clock.now += 0.01
            client.send(batch(step))
            step += 10
            pump(client, server)
        client.send(Ping(clock.now))
        pump(client, server)
        clock.now += 1.0  # stalled: nothing left the client
        for _ in range(100):
            client.send(batch(step))
            step += 10
        client.send(Ping(clock.now))
        events = pump(client, server)  # all at once
        assert len(events) == 101
    assert server.dropped_frames == 0 and sent(server) == []


def test_a_delta_that_continues_nothing_is_still_an_error_without_drops() -> None:
    clock = Clock()
    client, server = handshake(clock=clock)
    server.data_to_send()
    client.send(batch(0))
    pump(client, server)
    client.send(batch(10))
    frame = client.data_to_send()[0]  # a delta batch, sent twice: the second is a hole
    server.receive_data(frame)
    server.receive_data(frame)
    [err] = sent(server)
    assert isinstance(err, Error) and err.code == "malformed" and server.error_count == 1


def _flood_after_stall(stalled: Clock | None) -> tuple[ServerConnection, int]:
    """An honest client at 50 batches a second; the server's loop stalls for 6 s (it reads
    nothing), then reads the 300 batches that waited in the socket at once. -> the
    server's connection and how many of those batches it let through."""
    clock, client, server = joined(Limits(frames_per_s=100, frame_burst=100), stalled)
    step = 0
    for _ in range(50):  # a second of reading as the batches come
        clock.now += 0.02
        client.send(batch(step))
        step += 10
        pump(client, server)
    backlog = []
    for _ in range(300):  # the client keeps its schedule; the server reads none of it
        client.send(batch(step))
        step += 10
        backlog += client.data_to_send()
    clock.now += 6.0
    if stalled is not None:
        stalled.now += 6.0  # the loop's heartbeat was 6 s late
    passed = 0
    for frame in backlog:  # read back to back, as the loop does after its stall
        server.receive_data(frame)
        passed += len(server.events_received())
    return server, passed


def test_a_backlog_that_waited_out_the_servers_own_stall_is_not_rate_limited() -> None:
    stalled = Clock()
    stalled.now = 0.0
    server, passed = _flood_after_stall(stalled)
    assert passed == 300 and server.dropped_frames == 0
    assert sent(server) == []
    # without the stall's count the same backlog is cut down to the frame burst: the
    # server's own scheduling made the burst, and held it against the client
    unforgiving, passed = _flood_after_stall(None)
    assert passed == 100 and unforgiving.dropped_frames == 200
    assert sent(unforgiving)[0] == Error("rate_limited", "frames dropped")


def test_a_stall_forgives_no_more_than_the_limit_allows_over_it() -> None:
    # a flooder gets through after a stall what the rate limit allows over the stall's
    # time, not more; and the allowance is not saved up for later
    stalled = Clock()
    stalled.now = 0.0
    limits = Limits(frames_per_s=100, frame_burst=20, flood_grace_s=1.0)
    clock, _, server = joined(limits, stalled)
    frame = encode(Ping(0.0))
    clock.now += 2.0
    stalled.now += 2.0
    passed = 0
    for _ in range(1000):  # 1000 frames waited out a 2 s stall: 20 + 2 s x 100 pass
        server.receive_data(frame)
        passed += len(server.events_received())
    assert passed == 219  # (Hello took a token)
    assert sent(server) == [Error("rate_limited", "frames dropped")]
    clock.now += 5.0  # long after: idle, the bucket is back to its burst, no more
    for _ in range(100):
        server.receive_data(frame)
        passed += len(server.events_received())
    assert passed == 239


def test_batches_are_counted_when_their_steps_say_they_were_sent() -> None:
    # no stall the server noticed: it read the client ever later (a loop slow, then fast
    # again), 20 s of 50 batches a second, and reads the 8 s of them it owes at once.
    # Counted when read, that burst of its own making would be cut down to the burst.
    def run(step_s: float | None) -> ServerConnection:
        clock, client, server = joined(Limits(frames_per_s=100, frame_burst=100), step_s=step_s)
        frames = []
        for k in range(1000):  # the client's schedule: a batch of 10 steps every 20 ms
            client.send(batch(10 * k))
            if k % 50 == 0:
                client.send(Ping(0.0))
            frames += client.data_to_send()
        read = 0.0
        for i, frame in enumerate(frames[:600]):  # read at 30 a second (the loop slow)
            read = 100.0 + i / 30.0
            clock.now = read
            server.receive_data(frame)
        clock.now = 100.0 + 20.0  # then the rest at once
        for frame in frames[600:]:
            server.receive_data(frame)
        return server

    assert run(0.002).dropped_frames == 0
    assert run(None).dropped_frames > 200  # counted at reading


def test_steps_that_run_ahead_earn_a_flooder_nothing() -> None:
    # batches whose steps leap ahead of the wall clock (or back) are counted no later
    # than when they were read: the flood rule cuts them as any other
    limits = Limits(frames_per_s=100, frame_burst=20, flood_grace_s=1.0)
    clock, client, server = joined(limits, step_s=0.002)
    for k in range(2000):  # 1000 a second, each claiming 10 s more of steps (or 10 s less)
        clock.now += 0.001
        client.upstream.reset()
        client.send(batch(5000 * (k if k % 3 else 4000 - k)))
        pump(client, server)
        if server.state is State.CLOSED:
            break
    assert server.state is State.CLOSED and server.close_code == CLOSE_POLICY
    assert server.close_reason is not None and server.close_reason.startswith("rate_limited")
