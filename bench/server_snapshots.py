"""What a room's snapshots cost the server, per snapshot: building one on the tick thread
(`build_snapshot`) and encoding it for every viewer (`hub.encode_views`, as
`send_snapshot` does), and the bytes each viewer gets.

`encode_cost` plays a stream of A avatars (T, A, nb, 3) / (T, A, nb, 4) at 60 Hz to
`viewers` open connections, each the eyes of one avatar (its own coarse view, as a
player's) or all spectators (full steps, one shared encoding), and times
`encode_views` per snapshot. `python -m pliant.bench.server_snapshots` prints both for
the lively dancers and the crowd (`room_streams`), and the encode for 1, 4, 16 and 32
players (`players_sweep`, plotted in snapshots.png).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.server.hub import Seen, Viewer, encode_views
from pliant.shared.protocol import (
    AvatarBodies,
    ClientConnection,
    Hello,
    PlayerId,
    ServerConnection,
    Snapshot,
    Welcome,
)

Array = npt.NDArray[np.float64]
RATE = 60.0  # [Hz]
SKIP = 4  # snapshots before the timing (the first is full, the next three fill histories)


def open_connection() -> ServerConnection:
    """A server connection in state OPEN, as after a spectator's handshake."""
    return open_pair()[1]


def open_pair() -> tuple[ClientConnection, ServerConnection]:
    """Both ends of a spectator's connection after its handshake (the client has its
    Welcome): feed the server's frames to the client to decode its snapshots."""
    client, server = ClientConnection(), ServerConnection()
    client.send(Hello(player_name="bench", mode="spectator"))
    for frame in client.data_to_send():
        server.receive_data(frame)
    server.send(
        Welcome(
            player_id=PlayerId(0),
            resume_id="bench",
            avatar_mjcf="",
            avatar_hash="0" * 64,
            timestep=0.002,
            gains={},
            joint_names=[],
            server_step=0,
            server_time=0.0,
            snapshot_rate=RATE,
            torque_limits=np.zeros(0),
        )
    )
    for frame in server.data_to_send():
        client.receive_data(frame)
    client.events_received()
    return client, server


def encode_cost(
    pos: Array, quat: Array, viewers: int, players: bool, echo: bool = True
) -> dict[str, Any]:
    """Per snapshot after the first SKIP: the median time of `encode_views` for
    `viewers` connections [us] and the bytes a viewer gets per avatar and second
    [kB/s] (the frame's own fields shared). players: viewer v sees from avatar v % A
    (its coarse view) and, with `echo`, gets its own Snapshot.echo as the server sends
    it (a step of its own each snapshot); else all are spectators."""
    steps, avatars = pos.shape[:2]
    conns = [open_connection() for _ in range(viewers)]
    last: list[Seen] = [Seen() for _ in range(viewers)]
    times: list[float] = []
    nbytes = 0
    for i in range(steps):
        snap = Snapshot(
            i,
            i / RATE,
            [AvatarBodies(PlayerId(a + 1), pos[i, a], quat[i, a]) for a in range(avatars)],
        )
        vs = [
            Viewer(
                c,
                (v % avatars) + 1 if players else None,
                i == 0,
                last[v],
                1000 * v + i if players and echo else None,
            )
            for v, c in enumerate(conns)
        ]
        t0 = time.perf_counter()
        last = encode_views(snap, vs, i)
        t1 = time.perf_counter()
        for c in conns:
            frames = c.data_to_send()
            if i >= SKIP:
                nbytes += sum(len(f) for f in frames)
        if i >= SKIP:
            times.append(t1 - t0)
    seconds = (steps - SKIP) / RATE
    return {
        "viewers": viewers,
        "players": players,
        "encode_us": 1e6 * float(np.median(times)),
        "encode_us_per_viewer": 1e6 * float(np.median(times)) / viewers,
        "kBps_per_avatar": nbytes / viewers / avatars / seconds / 1e3,
    }


PLAYERS = (1, 4, 16, 32)


def players_sweep(counts: tuple[int, ...] = PLAYERS) -> list[dict[str, Any]]:
    """`encode_cost` of a room of n lively dancers, each a player with its echo, for each
    n of `counts`: what a snapshot costs the server's asyncio thread as the room fills."""
    from pliant.shared.protocol.bandwidth import lively_dancers

    out = []
    for n in counts:
        pos, quat = lively_dancers(n)
        out.append({"players": n, **encode_cost(pos, quat, n, True)})
    return out


def plot(sweep: list[dict[str, Any]], path: Path) -> None:
    """The sweep's encode cost per snapshot against the players (snapshots.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["players"] for r in sweep]
    ms = [r["encode_us"] / 1e3 for r in sweep]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(n, ms, "o-")
    ax.axhline(1e3 / RATE, color="grey", ls=":", label="1/60 s")
    ax.set(xlabel="players (lively dancers, each its own view)", ylabel="encode_views [ms]")
    ax.set_title("One snapshot for every viewer", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build_cost(scenario: str, n: int, snapshots: int = 60) -> dict[str, Any]:
    """The median time [us] of `build_snapshot` in a room of the server benchmark
    (`server_workload`), once every 1/60 s of its motion, and the contacts it reported."""
    from pliant.bench.server_workload import WARMUP, build_room, layout, prepare, send
    from pliant.server.snapshot import build_snapshot
    from pliant.shared.avatar import TIMESTEP, build_avatar

    every = round(1.0 / RATE / TIMESTEP)
    w = prepare(build_avatar(), snapshots * every)
    slots = layout(w, scenario, n)
    start = WARMUP + max(s.delay for s in slots)
    sim = build_room(slots, w.scripts, w.h)
    times, events = [], []
    for k in range(start + snapshots * every):
        send(sim, slots, w.scripts, k)
        sim.step()
        if k >= start and k % every == 0:
            t0 = time.perf_counter()
            snap = build_snapshot(sim, [], [])
            times.append(time.perf_counter() - t0)
            events.append(len(snap.contacts))
    return {
        "scenario": scenario,
        "avatars": n,
        "build_us": 1e6 * float(np.median(times)),
        "contact_events_mean": float(np.mean(events)),
    }


def main(argv: list[str] | None = None) -> int:
    from pliant.bench.room_streams import crowd
    from pliant.shared.protocol.bandwidth import lively_dancers

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/server"))
    ap.add_argument("--load", type=Path, help="the streams of `room_streams --save`")
    ap.add_argument("--viewers", type=int, default=16)
    ap.add_argument("--encode-only", action="store_true", help="skip the build's rooms")
    args = ap.parse_args(argv)
    if args.load:
        data = np.load(args.load)
        streams = {k: (data[f"{k}_pos"], data[f"{k}_quat"]) for k in ("lively", "crowd")}
    else:
        streams = {"lively": lively_dancers(16), "crowd": crowd()}
    rooms = (("pairs", 16), ("crowd", 16), ("crowd", 32))
    report: dict[str, Any] = {}
    if not args.encode_only:
        report["build"] = [build_cost(s, n) for s, n in rooms]
    for name, (pos, quat) in streams.items():
        report[name] = [encode_cost(pos, quat, args.viewers, p) for p in (False, True)]
    report["players"] = players_sweep()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "snapshots.json").write_text(json.dumps(report, indent=2))
    plot(report["players"], args.out / "snapshots.png")
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
