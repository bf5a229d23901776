"""`pliant bench room --bots N` for N > 2: bots that replay one recorded Upstream stream
(`pliant.client.replay`, as `pliant load` uses them), each from its own phase, on a grid
where nobody touches. They run no tracking simulation of their own, so that 16 fit beside
the server on a 2-core machine; their latency and fidelity are taken at the step each
snapshot echoes (`Snapshot.echo`, `ReplayBot._observe`)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np

from pliant.bench.room import BUDGETS, WARMUP_S, JitterPoll, at_rate, latency_summary
from pliant.bench.serverproc import ServerProcess
from pliant.client.replay import ReplayBot, ReplayStats, record_stream
from pliant.shared.room.model import Placement

REPLAY_MOTION = "clip:punch"  # what the replaying bots play (recorded once, here)
REPLAY_SPACING = 2.0  # [m] between the replaying bots' spawns


def _replay_grid(n: int) -> list[Placement]:
    cols = max(1, int(np.ceil(np.sqrt(n))))
    return [Placement(REPLAY_SPACING * (i % cols), REPLAY_SPACING * (i // cols)) for i in range(n)]


def analyse_replay(stats: list[ReplayStats], links: list[Any], seconds: float) -> dict[str, Any]:
    """The replaying bots' own figures: latency from when a step was sent to the arrival of
    the snapshot that shows it, fidelity as the mean angle [rad] between the snapshot's
    relative body rotations and the recorded tracking simulation's (after WARMUP_S), bytes
    per second of their run."""
    lat = [lt for st in stats for _, lt in st.latencies]
    errs = [
        e
        for st in stats
        if st.joined_at is not None
        for a, e in st.fidelity
        if a >= st.joined_at + WARMUP_S
    ]
    n = max(len(stats), 1)
    lat_ms = np.array(lat) * 1e3
    return {
        "max_penetration_mm": None,  # a grid of REPLAY_SPACING: nobody touches
        "fidelity_rad_rms": float(np.sqrt(np.mean(np.square(errs)))) if errs else None,
        "latency_ms": latency_summary(lat_ms),
        "latency_samples": len(lat),
        "snapshots_without_echo": sum(st.no_echo for st in stats),
        "up_kBps_per_client": float(np.mean([lk.bytes_out for lk in links])) / seconds / 1e3,
        "down_kBps_per_avatar": float(np.mean([lk.bytes_in for lk in links])) / seconds / 1e3 / n,
        "down_kBps_per_avatar_at_rate": at_rate(
            [lk.bytes_in for lk in links], [st.snapshots for st in stats], n
        ),
        "snapshots_per_s": float(np.mean([st.snapshots for st in stats])) / seconds,
        "gaps": sum(st.gaps for st in stats),
        "errors": sorted({e for st in stats for e in st.errors})[:10],
    }


async def _play_all(bots: list[ReplayBot], seconds: float) -> list[ReplayStats]:
    """Every bot joins in turn (each once the one before is welcomed) and plays `seconds`."""
    tasks: list[asyncio.Task[ReplayStats]] = []
    for bot in bots:
        tasks.append(asyncio.create_task(bot.run(seconds)))
        async with asyncio.timeout(60):
            while bot.stats.joined_at is None and not tasks[-1].done():
                await asyncio.sleep(0.05)
    return list(await asyncio.gather(*tasks))


def run_replaying(out_dir: Path, bots_n: int, seconds: float) -> dict[str, Any]:
    """`bots_n` bots that replay one recorded Upstream stream (REPLAY_MOTION, each from
    its own phase) on a grid: no tracking simulation of their own, so that many fit
    beside the server on a small machine."""
    stream = record_stream(REPLAY_MOTION)
    spawns = _replay_grid(bots_n)
    phase = max(stream.length // bots_n, 1)
    with ServerProcess() as srv:
        srv.create_room("bench", "empty", [(p.x, p.y, p.yaw) for p in spawns])
        bots = [
            ReplayBot(f"{srv.ws}/ws/bench", stream, f"replay{i}", phase=(i * phase) % stream.length)
            for i in range(bots_n)
        ]
        links: list[Any] = []

        async def go() -> list[ReplayStats]:
            stats = await _play_all(bots, seconds)
            links.extend(b.link for b in bots if b.link is not None)
            return stats

        with JitterPoll(lambda: srv.room("bench")) as jitter:
            stats = asyncio.run(go())
        info = srv.room("bench")
    report = analyse_replay(stats, links, seconds)
    report.update(
        {
            "scenario": f"replay {REPLAY_MOTION}",
            "bots": bots_n,
            "seconds": seconds,
            "server_realtime_factor": info.get("realtime_factor"),
            "server_physics_realtime": info["physics_realtime"],
            "server_jitter": jitter.summary(stream.timestep),
            "budgets": BUDGETS,
        }
    )
    report["within_budget"] = {
        k: (report[k] if k != "latency_p99_ms" else report["latency_ms"]["p99"]) <= v
        for k, v in BUDGETS.items()
        if (report.get(k) if k != "latency_p99_ms" else report["latency_ms"]["p99"]) is not None
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "room.json").write_text(json.dumps(report, indent=2))
    return report
