"""`pliant fuzz`: mutated valid frames against a real server while a witness player plays.

A server process is started (or `--server` is used), with a room `fuzz`. A witness
(`pliant.client.replay.ReplayBot`) joins and plays throughout; its fidelity (the mean angle
between the room's relative body rotations and its records, [rad]) is measured before the
attack and during it, and every snapshot it gets is checked for NaN and infinities.
Attackers join as players (one valid Hello each), then send mutations (pliant.bench.mutate)
of valid Upstream, Ping and Hello frames; when the server closes them (too many errors)
they come back with their resume id. Report: messages by mutation, connections, what the
server answered, crashes (the server process gone or /healthz failing), NaN seen by the
witness, its fidelity before and during, the server's RSS before and after.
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

ROOM = "fuzz"
PACE_S = 1.0 / 150.0  # [s] between an attacker's frames: under the frame rate limit
BEFORE_S = 4.0  # [s] of the witness's play before the attack (its fidelity "before")
START_TIMEOUT_S = 180.0  # [s] a server process on a busy machine may take this long to start


@dataclass
class Tally:
    sent: Counter[str] = field(default_factory=Counter)
    answers: Counter[str] = field(default_factory=Counter)
    connections: int = 0
    refused_joins: int = 0

    @property
    def total(self) -> int:
        return sum(self.sent.values())


def _frames(stream: UpstreamStream, name: str) -> list[bytes]:
    """Valid frames an attacker mutates: an Upstream of its avatar, a Ping, a Hello."""
    s = stream
    up = Upstream(
        0, s.targets[:10], np.ones(10), torques=s.torques[:10], target_velocities=s.targets[:10]
    )
    hello = Hello(name, avatar=AvatarDescription().to_dict())
    return [encode(up), encode(up), encode(Ping(1.0)), encode(hello)]


async def _attacker(
    url: str, name: str, stream: UpstreamStream, budget: int, tally: Tally, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    frames = _frames(stream, name)
    avatar_hash = build_avatar().hash
    resume: str | None = None
    while tally.total < budget:
        hello = (
            Hello(name, avatar_hash=avatar_hash, resume_id=resume)
            if resume
            else Hello(name, avatar=AvatarDescription().to_dict())
        )
        tally.connections += 1
        try:
            async with websockets.connect(url, max_size=2**22, open_timeout=60) as ws:
                await ws.send(encode(hello))
                answer = await asyncio.wait_for(ws.recv(), 120.0)
                first = decode(answer) if isinstance(answer, bytes) else None
                if not isinstance(first, Welcome):
                    tally.refused_joins += 1
                    resume = None
                    continue
                resume = first.resume_id

                async def read(ws: Any = ws) -> None:
                    async for frame in ws:
                        kind = "text" if isinstance(frame, str) else "delta-coded frame"
                        with contextlib.suppress(Exception):
                            kind = type(decode(frame)).__name__  # type: ignore[arg-type]
                        tally.answers[kind] += 1

                reader = asyncio.create_task(read())
                try:
                    while tally.total < budget and not reader.done():
                        kind, data = mutate(frames[int(rng.integers(len(frames)))], rng)
                        tally.sent[kind] += 1
                        await ws.send(data)
                        await asyncio.sleep(PACE_S)
                finally:
                    reader.cancel()
                    with contextlib.suppress(BaseException):
                        await reader
        except (OSError, TimeoutError, websockets.WebSocketException) as e:
            tally.answers[f"closed: {type(e).__name__}"] += 1
            await asyncio.sleep(0.05)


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
    attackers: int = 2,
    before_s: float = BEFORE_S,
    seconds: float | None = None,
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
            asyncio.create_task(_attacker(ws, f"attacker{i}", stream, messages, tally, seed + i))
            for i in range(attackers)
        ]
        _, late = await asyncio.wait(attacks, timeout=seconds)
        for task in late:  # the time budget is spent: stop where they are
            task.cancel()
        for task in attacks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        attack_s = time.monotonic() - t0
        attack_end = witness.clock()
        witness.stop()
        await play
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
        "connections": tally.connections,
        "refused_joins": tally.refused_joins,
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
            "unaligned_windows": st.unaligned,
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
