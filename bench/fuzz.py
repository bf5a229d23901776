"""`pliant fuzz`: mutated valid frames against a real server while a witness player plays.

A server process is started (or `--server` is used), with a room `fuzz`. A witness
(`pliant.client.replay.ReplayBot`) joins and plays throughout; its fidelity (the mean angle
between the room's relative body rotations and its records, [rad]) is measured before the
attack and during it, and every snapshot it gets is checked for NaN and infinities.

Attackers (`--attackers`, each one connection at a time) send mutations (pliant.bench.mutate)
of valid Upstream, Ping and Hello frames on a connection they joined with a valid Hello,
under the server's frame rate limit (a token bucket, not a sleep per frame: on a busy
machine each sleep wakes late, and a connection sent about 23 frames a second). The
server closes such a connection after a few protocol errors (`Limits.max_errors`: 10
within 10 s) or a frame over the size limit, so an attacker gets a few dozen mutations
through per connection; it then drops the socket without waiting for a close
handshake and comes back at once with its resume id (a resume is cheap for the server:
no avatar is built, the room is not compiled). `hello_share` of the connections (2 % by
default) open with a mutated Hello instead: the join path (avatar descriptions, tokens,
resume ids) is attacked too, but a bounded part of the time, since a Hello that still
parses may build an avatar and recompile the room (tens of milliseconds to a second),
which would otherwise be all the attack measures. Why the first version sent about one
to twelve messages a second: a sleep per frame, which on a busy machine woke late (about
23 frames a second per connection at load 12, against 150 asked); two attackers, each
idle while the loaded server answered its reconnect (a median of 1 to 3 s, measured
here as `answer_s`); and a wait for a close handshake that the server, which stops
reading a connection it cuts, does not answer (not measured apart).

Report: messages by mutation and by frame kind, connections, what the server answered,
crashes (the server process gone or /healthz failing), NaN seen by the witness, its
fidelity before and during, the server's RSS before and after.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets

from pliant.bench.mutate import mutate
from pliant.bench.scrape import Scrape
from pliant.bench.serverproc import ServerProcess
from pliant.client.replay import ReplayBot, UpstreamStream, record_stream
from pliant.shared.avatar import AvatarDescription, build_avatar
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import Hello, Ping, Upstream, Welcome, decode, encode
from pliant.shared.protocol.limits import TokenBucket

ROOM = "fuzz"
#: An attacker's frames [1/s] and burst: under the server's frame limit (Limits: 200 a
#: second, 50 at once), so that what is sent is parsed, not dropped as a flood.
RATE_PER_S, BURST = 150.0, 30.0
BEFORE_S = 4.0  # [s] of the witness's play before the attack (its fidelity "before")
START_TIMEOUT_S = 180.0  # [s] a server process on a busy machine may take this long to start
ATTACKERS = 6  # connections at once, each a player (its avatar is in the room)
HELLO_SHARE = 0.02  # of the connections open with a mutated Hello
REFUSED_PAUSE_S = 0.05  # [s] an attacker waits after a refused connection (the gate's rate)
ANSWER_BYTES = 2048  # frames up to this size are decoded (Error, Bye, Pong): not snapshots
#: What each frame of `_frames` is, for the report.
FRAME_KINDS = ("Upstream", "Upstream", "Ping", "Hello")


STOP_S = 30.0  # [s] for the attackers and the witness to end once told to


@dataclass
class Tally:
    sent: Counter[str] = field(default_factory=Counter)  # by mutation
    kinds: Counter[str] = field(default_factory=Counter)  # by the frame mutated
    answers: Counter[str] = field(default_factory=Counter)
    connections: int = 0
    refused_joins: int = 0
    answer_s: dict[str, list[float]] = field(default_factory=dict)  # [s] connect -> answer
    held_s: list[float] = field(default_factory=list)  # [s] connections held after it
    per_connection: list[int] = field(default_factory=list)  # mutations sent on each
    stopped: bool = False  # the time budget is spent: attackers end where they are

    @property
    def total(self) -> int:
        return sum(self.sent.values())

    def count(self, mutation: str, kind: str) -> None:
        self.sent[mutation] += 1
        self.kinds[kind] += 1


def _frames(stream: UpstreamStream, name: str) -> list[bytes]:
    """Valid frames an attacker mutates: an Upstream of its avatar, a Ping, a Hello."""
    s = stream
    up = Upstream(
        0, s.targets[:10], np.ones(10), torques=s.torques[:10], target_velocities=s.targets[:10]
    )
    hello = Hello(name, avatar=AvatarDescription().to_dict())
    return [encode(up), encode(up), encode(Ping(1.0)), encode(hello)]


def _drop(ws: Any) -> None:
    """Cut the connection at once: no close handshake (an attacker owes the server none,
    and the server does not answer one on a connection it cut for its errors)."""
    transport = getattr(ws, "transport", None)
    if transport is not None:
        transport.abort()


async def _attacker(
    url: str,
    name: str,
    stream: UpstreamStream,
    budget: int,
    tally: Tally,
    seed: int,
    hello_share: float = HELLO_SHARE,
) -> None:
    rng = np.random.default_rng(seed)
    frames = _frames(stream, name)
    avatar_hash = build_avatar().hash
    resume: str | None = None
    while tally.total < budget and not tally.stopped:
        mutated_hello = bool(rng.random() < hello_share)
        if mutated_hello:
            mutation, opening = mutate(frames[3], rng)
        elif resume:
            opening = encode(Hello(name, avatar_hash=avatar_hash, resume_id=resume))
        else:
            opening = encode(Hello(name, avatar=AvatarDescription().to_dict()))
        tally.connections += 1
        ws: Any = None
        t_open = time.monotonic()
        try:
            async with websockets.connect(
                url, max_size=2**22, open_timeout=60, close_timeout=0.1
            ) as ws:
                tally.answer_s.setdefault("websocket opened", []).append(time.monotonic() - t_open)
                await ws.send(opening)
                if mutated_hello:
                    tally.count(mutation, "Hello (opening)")
                answer = await asyncio.wait_for(ws.recv(), 120.0)
                t_answer = time.monotonic()
                how = "mutated Hello" if mutated_hello else "resume" if resume else "join"
                tally.answer_s.setdefault(how, []).append(t_answer - t_open)
                first = None
                with contextlib.suppress(Exception):
                    first = decode(answer) if isinstance(answer, bytes) else None
                tally.answers["opening: " + type(first).__name__] += 1
                if not isinstance(first, Welcome):
                    if not mutated_hello:
                        tally.refused_joins += 1
                        resume = None
                    continue
                if not mutated_hello:
                    resume = first.resume_id

                async def read(ws: Any = ws) -> None:
                    async for frame in ws:
                        if len(frame) > ANSWER_BYTES:  # a snapshot: decoding it costs the
                            tally.answers["snapshot-sized frame"] += 1  # attack its pace
                            continue
                        kind = "text" if isinstance(frame, str) else "delta-coded frame"
                        with contextlib.suppress(Exception):
                            kind = type(decode(frame)).__name__  # type: ignore[arg-type]
                        tally.answers[kind] += 1
                        if kind == "Bye":
                            return  # cut: the rest of what was sent is not read

                reader = asyncio.create_task(read())
                sent = tally.total
                pace = TokenBucket(RATE_PER_S, BURST, time.monotonic())
                try:
                    while tally.total < budget and not reader.done() and not tally.stopped:
                        if not pace.allow(1.0, time.monotonic()):
                            # a late wake-up (a busy machine) is made up in a burst
                            await asyncio.sleep((1.0 - pace.tokens) / pace.rate)
                            continue
                        which = int(rng.integers(len(frames)))
                        mutation, data = mutate(frames[which], rng)
                        tally.count(mutation, FRAME_KINDS[which])
                        await ws.send(data)
                finally:
                    reader.cancel()
                    with contextlib.suppress(BaseException):
                        await reader
                    _drop(ws)
                    tally.held_s.append(time.monotonic() - t_answer)
                    tally.per_connection.append(tally.total - sent)
        except (OSError, TimeoutError, websockets.WebSocketException) as e:
            tally.answers[f"closed: {type(e).__name__}"] += 1
            if ws is not None:
                _drop(ws)
            await asyncio.sleep(REFUSED_PAUSE_S)


def _quantiles(xs: list[float]) -> dict[str, float] | None:
    """Median, p90 and max of `xs`, or None if there are none."""
    if not xs:
        return None
    p50, p90 = np.quantile(xs, [0.5, 0.9])
    return {"p50": float(p50), "p90": float(p90), "max": float(max(xs)), "n": len(xs)}


async def _rss(client: httpx.AsyncClient) -> float | None:
    try:
        r = await client.get("/metrics")
    except httpx.HTTPError:
        return None
    rss = Scrape.of(0.0, r.text, ROOM).rss_bytes
    return None if rss is None else rss / 2**20


async def fuzz(
    server: str,
    messages: int,
    seed: int = 0,
    attackers: int = ATTACKERS,
    before_s: float = BEFORE_S,
    seconds: float | None = None,
    hello_share: float = HELLO_SHARE,
) -> dict[str, Any]:
    """Attack the server at `server` (http://HOST:PORT, room `fuzz` made if missing) with
    `messages` mutated frames, or for `seconds` [s] of attack if that comes first."""
    ws = "ws" + server.removeprefix("http") + f"/ws/{ROOM}"
    stream = await asyncio.to_thread(record_stream, "clip:punch")
    limits = httpx.Limits(max_keepalive_connections=0)
    async with httpx.AsyncClient(base_url=server, timeout=30.0, limits=limits) as client:
        if (await client.get(f"/rooms/{ROOM}")).status_code != 200:
            r = await client.post("/rooms", json={"name": ROOM, "scene": "empty"})
            if r.status_code != 201:
                raise ConfigError(f"cannot create room {ROOM!r}: {r.status_code} {r.text}")
        witness = ReplayBot(ws, stream, "witness")
        play = asyncio.create_task(witness.run(24 * 3600.0))
        deadline = time.monotonic() + 180.0  # the join, then its "before" window
        while witness.stats.joined_at is None or witness.clock() < (
            witness.stats.joined_at + before_s
        ):
            if play.done() or time.monotonic() > deadline:
                raise ConfigError(f"the witness did not play: {witness.stats.errors}")
            await asyncio.sleep(0.05)
        settle = time.monotonic() + 30.0  # a fidelity sample before, where the room allows
        while not witness.stats.fidelity and time.monotonic() < settle and not play.done():
            await asyncio.sleep(0.05)
        rss_before = await _rss(client)
        attack_start = witness.clock()
        tally = Tally()
        t0 = time.monotonic()
        attacks = [
            asyncio.create_task(
                _attacker(ws, f"attacker{i}", stream, messages, tally, seed + i, hello_share)
            )
            for i in range(attackers)
        ]
        _, late = await asyncio.wait(attacks, timeout=seconds)
        # the time budget is spent: stop where they are. The flag, not only the cancel:
        # a cancel that lands in an attacker's cleanup (awaiting its reader) is
        # swallowed there, and the attacker went on opening connections (a run hung)
        tally.stopped = True
        for task in late:
            task.cancel()
        _, stuck = await asyncio.wait(attacks, timeout=STOP_S)
        for task in stuck:
            task.cancel()
        attack_s = time.monotonic() - t0
        attack_end = witness.clock()
        witness.stop()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(play, STOP_S)
        healthz = None
        with contextlib.suppress(httpx.HTTPError):
            healthz = (await client.get("/healthz")).status_code
        rss_after = await _rss(client)
    st = witness.stats
    before = [e for t, e in st.fidelity if t < attack_start]
    during = [e for t, e in st.fidelity if attack_start <= t <= attack_end]
    return {
        "messages": tally.total,
        "by_mutation": dict(tally.sent),
        "by_frame": dict(tally.kinds),
        "attackers": attackers,
        "hello_share": hello_share,
        "connections": tally.connections,
        "refused_joins": tally.refused_joins,
        "answer_s": {how: _quantiles(xs) for how, xs in tally.answer_s.items()},
        "held_s": _quantiles(tally.held_s),
        "mutations_per_connection": _quantiles([float(n) for n in tally.per_connection]),
        "answers": dict(tally.answers),
        "attack_s": attack_s,
        "messages_per_s": tally.total / attack_s if attack_s > 0 else None,
        "stopped_by": "messages" if tally.total >= messages else "seconds",
        "healthz_after": healthz,
        "witness": {
            "snapshots": st.snapshots,
            "nonfinite_snapshots": st.nonfinite,
            "errors": st.errors,
            "reconnects": st.reconnects,
            "fidelity_before_rad": float(np.mean(before)) if before else None,
            "snapshots_without_echo": st.no_echo,
            "fidelity_during_rad": float(np.mean(during)) if during else None,
            "fidelity_series": [(t - attack_start, e) for t, e in st.fidelity],
        },
        "rss_mb_before": rss_before,
        "rss_mb_after": rss_after,
    }


def run(
    out_dir: Path,
    messages: int,
    server: str | None = None,
    seed: int = 0,
    seconds: float | None = None,
) -> dict[str, Any]:
    """Fuzz a server (one started here unless `server` is given) with `messages` frames
    or for `seconds` of attack, whichever ends first; write fuzz.json and fuzz.png into
    out_dir; -> the report."""
    if messages < 1:
        raise ConfigError(f"--messages {messages}: at least 1")
    if seconds is not None and not seconds > 0:
        raise ConfigError(f"--seconds {seconds}: more than 0, or leave it out")
    if server is not None:
        rep = asyncio.run(fuzz(server, messages, seed, seconds=seconds))
        rep["crashes"] = int(rep["healthz_after"] != 200)
    else:
        with ServerProcess(timeout=START_TIMEOUT_S) as srv:
            rep = asyncio.run(fuzz(srv.url, messages, seed, seconds=seconds))
            assert srv.proc is not None
            alive = srv.proc.poll() is None
            rep["crashes"] = int(not alive or rep["healthz_after"] != 200)
            rep["server_log_tail"] = srv.log()[-2000:]
    rep["seed"] = seed
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "fuzz.json").write_text(json.dumps(rep, indent=2))
    _plot(rep, out_dir / "fuzz.png")
    return rep


def _plot(rep: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    series = rep["witness"]["fidelity_series"]
    if series:
        t, e = zip(*series, strict=True)
        a.plot(t, 1e3 * np.array(e), ".", ms=4)
    a.axvspan(0.0, rep["attack_s"], color="r", alpha=0.1, label="attack")
    a.set_xlabel("time from the attack's start [s]")
    a.set_ylabel("witness fidelity [mrad]")
    a.legend(fontsize=8)
    kinds = rep["by_mutation"]
    b.bar(list(kinds), list(kinds.values()))
    b.set_title(
        f"{rep['messages']} messages, crashes {rep['crashes']}, "
        f"NaN {rep['witness']['nonfinite_snapshots']}"
    )
    b.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
