"""Where the room bench's echo latency goes, part by part (`latency_parts_ms` in room.json).

A record's echo latency (a snapshot's arrival at the bot minus when the bot made the
step it echoes) is, in order:
- `send_late`: the bot's loop late against its own step clock when it made the batch
  (above the run's least; a bot that keeps to its clock leaves steps out instead);
- `batch_position`: how many steps after its batch's first record the echoed one is
  (a batch is made, stamped and sent at once, so later records of a batch wait longer
  in the server's jitter buffer: its lag is set for the first);
- `transit`: a batch's arrival at the server (its jitter buffer's `last_batch`, polled)
  minus when the bot made it: both read the machine's one monotonic clock;
- `buffer_wait`: how long played records waited in the jitter buffer (the server's own
  percentiles over its last 512 played records, polled; the lag minus the transit);
- `tick`: the record is in the state after its tick's step: one step, 2 ms, by
  construction; the echo is the record played at the snapshot's own tick, so the
  snapshot cadence (`snapshot_gap`, 1/60 s) adds nothing to it (an arbitrary input
  waits on average half a period more);
- `down`: the snapshot's arrival at the bot minus its tick's wall time on the server
  (interpolated from the polled ticks, each read between asking and the answer: the
  midpoint, `down_uncertainty_ms` the median half of that interval): the hub, the
  socket, the bot's own read and decode.
Percentiles of parts do not add up to the total's: each is its own distribution."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pliant.client.player import Player


def _summary(values: Sequence[float] | np.ndarray) -> dict[str, float | None]:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"p50": None, "p99": None}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}


def _batches(bot: Player) -> tuple[np.ndarray, np.ndarray]:
    """(first step, when made [s]) of each batch the bot sent: its records share a stamp."""
    wall = bot.stats.step_wall
    steps = np.array(sorted(wall), dtype=np.int64)
    if steps.size == 0:
        return steps, np.zeros(0)
    made = np.array([wall[int(s)] for s in steps])
    first = np.ones(steps.size, dtype=bool)
    first[1:] = (np.diff(steps) != 1) | (np.diff(made) != 0)
    return steps[first], made[first]


def decompose(
    bots: Sequence[Player],
    samples: Sequence[tuple[float, int, dict[str, Any]]],
    ticks: Sequence[tuple[float, float, int]],
) -> dict[str, Any]:
    """The parts [ms] (p50 and p99 each) from the bots' logs and the polled room."""
    parts: dict[str, list[float]] = {
        k: [] for k in ("send_late", "batch_position", "transit", "down", "total")
    }
    by_pid = {int(b.player_id): b for b in bots if b.player_id is not None}
    made_at = {pid: b.stats.step_wall for pid, b in by_pid.items()}
    tick_wall = np.array([(a + b) / 2 for a, b, _ in ticks]) if ticks else np.zeros(0)
    tick_n = np.array([t for _, _, t in ticks], dtype=float) if ticks else np.zeros(0)
    for bot in by_pid.values():
        h = bot.timestep
        firsts, made = _batches(bot)
        if firsts.size:
            late = made - firsts * h
            parts["send_late"] += list(1e3 * (late - late.min()))
        for arrival, snap in bot.stats.snapshot_log:
            if snap.echo is None or firsts.size == 0:
                continue
            m = bot.stats.step_wall.get(snap.echo)
            if m is None:
                continue
            parts["total"].append(1e3 * (arrival - m))
            i = int(np.searchsorted(firsts, snap.echo, side="right")) - 1
            parts["batch_position"].append(1e3 * h * (snap.echo - int(firsts[max(i, 0)])))
            if tick_n.size >= 2 and tick_n[0] <= snap.tick <= tick_n[-1]:
                built = float(np.interp(snap.tick, tick_n, tick_wall))
                parts["down"].append(1e3 * (arrival - built))
    seen: set[tuple[int, int]] = set()
    waits50: list[float] = []
    waits99: list[float] = []
    for _, pid, j in samples:
        last = j.get("last_batch")
        if last is not None and (pid, int(last[0])) not in seen:
            seen.add((pid, int(last[0])))
            m = made_at.get(pid, {}).get(int(last[0]))
            if m is not None:
                parts["transit"].append(1e3 * (float(last[1]) - m))
        w = j.get("wait_ms")
        if w is not None and j.get("counts", {}).get("played", 0) > 0:
            waits50.append(float(w["p50"]))
            waits99.append(float(w["p99"]))
    out: dict[str, Any] = {k: _summary(v) for k, v in parts.items()}
    out["buffer_wait"] = {
        "p50": float(np.median(waits50)) if waits50 else None,
        "p99": float(np.percentile(waits99, 99)) if waits99 else None,
    }
    out["down_uncertainty_ms"] = (
        float(np.median([1e3 * (b - a) / 2 for a, b, _ in ticks])) if ticks else None
    )
    out["tick"] = {"p50": 1e3 * bots[0].timestep, "p99": 1e3 * bots[0].timestep} if bots else {}
    out["skipped_steps"] = sum(getattr(b.stats, "skipped_steps", 0) for b in bots)
    return out
