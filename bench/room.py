"""`pliant bench room`: a real server and real bot clients over loopback websockets.

The server runs in a child process; the bots run here, each with its own
tracking simulation. Everything is measured from what crosses the wire:
- max_penetration_mm: the avatars are rebuilt from each snapshot that carries
  them all (joint angles from the body poses; the first bot's stream has the
  others every other snapshot) in a local copy of the room and MuJoCo's
  collision detection measures how deep they interpenetrate;
- fidelity_rad_rms: in the no-contact phases, each bot's own tracking
  simulation against its avatar as the room's snapshots show it (the cost
  of the network, its quantisation and the feedforward's transport), paired
  by the snapshot's echo (the step the room last played); `fidelity_aligned_rad_rms`
  pairs them by the pose alignment instead, as before;
- latency_ms: from the moment a bot computed a record to the arrival of the
  snapshot that shows the room in that step, exactly: each snapshot to a player
  carries the client step last played into its own avatar (`Snapshot.echo`), and
  the bot knows when it made that step. `latency_aligned_ms` is the former
  estimate kept as a cross-check: the step whose pose best matches the avatar in a
  window of snapshots (it finds no lag while the avatar does not follow its input,
  as in a hug's embrace, and spurious ones near such phases);
- up_kBps_per_client, down_kBps_per_avatar: payload bytes per second of the motion
  (a bot that falls behind real time reads low); `down_kBps_per_avatar_at_rate`: the
  bytes per snapshot received times the snapshot rate (what a reader that keeps up gets;
  the Welcome included).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.bench.room_latency import decompose
from pliant.bench.serverproc import ServerProcess
from pliant.client.bot import make_bots, run_bots
from pliant.client.player import Player
from pliant.client.reconstruct import qpos_from_bodies
from pliant.client.scenarios import scenario
from pliant.shared.avatar import build_avatar
from pliant.shared.protocol import Snapshot
from pliant.shared.room.model import AvatarEntry, Placement, compile_room
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]

BUDGETS = {
    "max_penetration_mm": 10.0,
    "fidelity_rad_rms": 2e-3,
    "latency_p99_ms": 100.0,
    "up_kBps_per_client": 30.0,
    "down_kBps_per_avatar": 8.0,
}
WARMUP_S = 1.0  # the jitter buffer settles on the link's delay
ALIGN_WINDOW = 60  # snapshots aligned with the bot's steps together
MAX_LATENCY_S = 1.5  # [s] the longest latency the alignment looks for
CONTRAST = 1.6  # a window's latency counts when its best offset matches this much better
# than the median one (as client/replay.py's alignment)
LIVE_BOTS = 2  # up to this many bots track live; more replay recorded streams (room_replay)
BEFORE_CONTACT_S = 0.3  # fidelity leaves out contact phases: from this long before a contact
AFTER_CONTACT_S = 2.0  # to this long after it (the avatar yields, then slowly returns)


@dataclass
class Trace:
    """Per bot: snapshot arrival times and ticks, fidelity error per snapshot, latency samples."""

    times: list[float]
    errors: list[float]
    latencies: list[float]  # [s] echo: arrival - when the echoed step was made
    aligned: list[float]  # [s] pose alignment (the cross-check)


def at_rate(
    bytes_in: list[int], snapshots: list[int], avatars: int, rate: float = 60.0
) -> float | None:
    """[kB/s per avatar] each reader's bytes per snapshot received times `rate`, averaged."""
    per = [b / n * rate / avatars / 1e3 for b, n in zip(bytes_in, snapshots, strict=True) if n]
    return float(np.mean(per)) if per else None


def latency_summary(lat_ms: Array) -> dict[str, float | None]:
    """p50 and p99 [ms]; None without samples (a NaN would make room.json differ from
    itself: NaN != NaN)."""
    if lat_ms.size == 0:
        return {"p50": None, "p99": None}
    return {"p50": float(np.percentile(lat_ms, 50)), "p99": float(np.percentile(lat_ms, 99))}


def _placements(bots: list[Player], spawns: tuple[Placement, ...]) -> dict[int, Placement]:
    ids = sorted(b.player_id for b in bots if b.player_id is not None)
    return {pid: spawns[i] if i < len(spawns) else Placement() for i, pid in enumerate(ids)}


def _window_offset(
    bot: Player, window: list[tuple[float, Snapshot, Array]], h: float
) -> tuple[int | None, bool]:
    """client step = tick + offset for one window of snapshots: the offset that best aligns
    the bot's own motion among those the wire allows (every step the window pairs with
    was made before its snapshot arrived, and at most MAX_LATENCY_S before). None: no
    allowed offset pairs at least half of the window with a step.

    And whether that offset stands out (its error CONTRAST times below the median of the
    allowed ones): a pose held through the window (a hug's embrace) matches many offsets
    alike, and the best of them by a hair is no measure of the latency."""
    track, wall = bot.stats.tracking_q, bot.stats.step_wall
    if not wall:
        return None, False
    a0, first, _ = window[0]
    made_by_then = [s for s, made in wall.items() if made <= a0]
    if not made_by_then:
        return None, False
    newest = max(made_by_then)  # the first snapshot shows this step or an earlier one
    ticks = [snap.tick for _, snap, _ in window]
    best, best_off = np.inf, None
    allowed: list[float] = []
    for step in range(newest, max(newest - round(MAX_LATENCY_S / h), -1), -1):
        off = step - first.tick
        err, n, causal = 0.0, 0, True
        for (arrival, _, q), tick in zip(window, ticks, strict=True):
            made = wall.get(tick + off)
            if made is not None and not arrival - MAX_LATENCY_S <= made <= arrival:
                causal = False
                break
            tq = track.get(tick + off)
            if tq is not None and made is not None:
                err += float(np.sum((q[3:] - tq[3:]) ** 2))
                n += 1
        if causal and n >= len(window) // 2:
            allowed.append(err / n)
            if err / n < best:
                best, best_off = err / n, off
    distinct = best_off is not None and float(np.median(allowed)) >= CONTRAST * best + 1e-6
    return best_off, distinct


def _aligned(
    bot: Player, snaps: list[tuple[float, Snapshot, Array]], h: float
) -> list[tuple[int | None, bool]]:
    """Per snapshot, its window's (offset, distinct) (`_window_offset`). One offset for the
    whole run does not hold: a bot that falls behind real time and catches up (a loaded
    machine) shifts its steps against the room's ticks, and a stale offset pairs snapshots
    with steps not yet made (a negative latency) or with the wrong pose."""
    out: list[tuple[int | None, bool]] = []
    for w in range(0, len(snaps), ALIGN_WINDOW):
        window = snaps[w : w + ALIGN_WINDOW]
        out += [_window_offset(bot, window, h)] * len(window)
    return out


def _offsets(bot: Player, snaps: list[tuple[float, Snapshot, Array]], h: float) -> list[int | None]:
    """Per snapshot, its window's offset (see `_aligned`)."""
    return [off for off, _ in _aligned(bot, snaps, h)]


def _moves(bot: Player, snaps: list[tuple[float, Snapshot, Array]]) -> bool:
    """Whether the bot's own motion varies enough to align it in time (a still stance does not)."""
    qs = np.array(list(bot.stats.tracking_q.values()))
    return bool(qs.size and float(np.ptp(qs[:, 3:], axis=0).max()) > 0.2)


def analyse(
    bots: list[Player], spawns: tuple[Placement, ...], seconds: float
) -> tuple[dict[str, Any], dict[int, Trace]]:
    avatar = bots[0].avatar
    places = _placements(bots, spawns)
    room = compile_room(
        Scene(), [AvatarEntry(pid, avatar, placement=p) for pid, p in places.items()]
    )
    m, d = room.model, mujoco.MjData(room.model)
    pen = 0.0
    near: dict[int, Array | None] = {pid: None for pid in places}
    log = bots[
        0
    ].stats.snapshot_log  # every bot sees the same room; use the first's copy for contact
    for _, snap in log:
        for body in snap.bodies:
            pid = int(body.player_id)
            if pid not in places:
                continue
            q = qpos_from_bodies(avatar, body.positions, body.quaternions, places[pid], near[pid])
            near[pid] = q
            d.qpos[room.avatars[pid].qpos] = q
        if not set(places) <= {int(b.player_id) for b in snap.bodies}:
            continue  # the others come every other snapshot: measured where all are exact
        mujoco.mj_forward(m, d)
        for c in d.contact[: d.ncon]:
            p1, p2 = room.geom_player[c.geom1], room.geom_player[c.geom2]
            if p1 >= 0 and p2 >= 0 and p1 != p2:
                pen = max(pen, -float(c.dist))
    traces: dict[int, Trace] = {}
    errs_all: list[float] = []
    lat_all: list[float] = []
    aligned_all: list[float] = []
    errs_aligned: list[float] = []
    unaligned = 0  # own snapshots in windows no step could be paired with
    for bot in bots:
        bot_id = bot.player_id
        if bot_id is None or bot_id not in places:
            continue
        pid = bot_id
        snaps = []
        q_prev = None
        for arrival, snap in bot.stats.snapshot_log:
            mine = [b for b in snap.bodies if int(b.player_id) == pid]
            if mine:
                q_prev = qpos_from_bodies(
                    avatar, mine[0].positions, mine[0].quaternions, places[pid], q_prev
                )
                snaps.append((arrival, snap, q_prev))
        if len(snaps) < 20:
            continue
        aligned = _aligned(bot, snaps, bot.timestep)
        contact_times = np.array(
            [a for a, s, _ in snaps if any(int(c.player_id) == pid for c in s.contacts)]
        )
        moving = _moves(bot, snaps)
        start = snaps[0][0] + WARMUP_S
        tr = Trace([], [], [], [])
        for arrival, snap in bot.stats.snapshot_log:
            made = None if snap.echo is None else bot.stats.step_wall.get(snap.echo)
            if made is not None:
                tr.latencies.append(arrival - made)
        for (arrival, snap, q), (off, distinct) in zip(snaps, aligned, strict=True):
            if off is None:
                unaligned += 1
            elif moving and distinct and (made := bot.stats.step_wall.get(snap.tick + off)):
                tr.aligned.append(arrival - made)
            if arrival < start:
                continue
            if contact_times.size and np.any(
                (arrival > contact_times - BEFORE_CONTACT_S)
                & (arrival < contact_times + AFTER_CONTACT_S)
            ):
                continue
            # the avatar against the bot's own tracking state at the step the room last
            # played (the echo: exact), and at the aligned step (the former pairing)
            for step, errors in (
                (snap.echo, tr.errors),
                (None if off is None else snap.tick + off, errs_aligned),
            ):
                tq = None if step is None else bot.stats.tracking_q.get(step)
                if tq is not None:
                    errors.append(float(np.sqrt(np.mean((q[3:] - tq[3:]) ** 2))))
                    if errors is tr.errors:
                        tr.times.append(arrival)
        traces[pid] = tr
        errs_all += tr.errors
        lat_all += tr.latencies
        aligned_all += tr.aligned
    n_avatars = max(len(places), 1)
    ups = [b.link.bytes_out / seconds / 1e3 for b in bots if b.link is not None]
    downs = [b.link.bytes_in / seconds / 1e3 / n_avatars for b in bots if b.link is not None]
    lat = np.array(lat_all) * 1e3
    report = {
        "max_penetration_mm": 1e3 * pen,
        "fidelity_rad_rms": float(np.sqrt(np.mean(np.square(errs_all)))) if errs_all else None,
        "fidelity_aligned_rad_rms": (
            float(np.sqrt(np.mean(np.square(errs_aligned)))) if errs_aligned else None
        ),
        "latency_ms": latency_summary(lat),
        "latency_samples": len(lat_all),
        "latency_aligned_ms": latency_summary(np.array(aligned_all) * 1e3),
        "latency_aligned_samples": len(aligned_all),
        "unaligned_snapshots": unaligned,
        "latency_breakdown_ms": breakdown(bots),
        "up_kBps_per_client": float(np.mean(ups)) if ups else None,
        "down_kBps_per_avatar": float(np.mean(downs)) if downs else None,
        "down_kBps_per_avatar_at_rate": at_rate(
            [b.link.bytes_in for b in bots if b.link is not None],
            [len(b.stats.snapshot_log) for b in bots if b.link is not None],
            n_avatars,
        ),
        "snapshots_per_s": len(log) / seconds,
    }
    return report, traces


def breakdown(bots: list[Player]) -> dict[str, Any]:
    """Where the echo latency goes, from what the bots see (p50 and p99 [ms] each):
    - `lag_above_min`: the snapshot's tick - its echo (the jitter buffer's lag, plus the
      constant offset between the bot's step count and the room's ticks) above its least
      value in the run: how far a stall or the buffer's growth held the lag up;
    - `rtt_half`: half a Ping's round trip (one way through both event loops and loopback);
    - `snapshot_gap`: between consecutive snapshots' arrivals (1/60 s nominal)."""
    lags: list[float] = []
    rtts: list[float] = []
    gaps: list[float] = []
    for bot in bots:
        h = bot.timestep
        log = bot.stats.snapshot_log
        lag = np.array([s.tick - s.echo for _, s in log if s.echo is not None], dtype=float)
        lags += list((lag - lag.min()) * h) if lag.size else []
        rtts += [r / 2 for r in bot.stats.rtt]
        gaps += list(np.diff([a for a, _ in log]))
    return {
        name: latency_summary(np.array(v) * 1e3)
        for name, v in (("lag_above_min", lags), ("rtt_half", rtts), ("snapshot_gap", gaps))
    }


class JitterPoll:
    """The room's jitter buffers, sampled every `period` s in a thread while the bots
    play: per sample and player, how long the buffer holds records back beyond their
    transit (`slack`, steps) and its lag."""

    def __init__(self, info: Callable[[], dict[str, Any]], period: float = 0.2) -> None:
        self._info = info
        self._period = period
        self._stop = threading.Event()
        self.samples: list[tuple[float, int, dict[str, Any]]] = []
        # (asked, answered [s, monotonic], the room's tick then): the tick's wall time is
        # between the two
        self.ticks: list[tuple[float, float, int]] = []
        self._thread = threading.Thread(target=self._run, name="jitter-poll", daemon=True)

    def __enter__(self) -> JitterPoll:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            asked = time.monotonic()
            try:
                info = self._info()
                players = info["players"]
            except Exception:  # the server is busy or gone: the next sample
                continue
            now = time.monotonic()
            if "tick" in info:
                self.ticks.append((asked, now, int(info["tick"])))
            for p in players:
                if p.get("jitter") is not None:
                    self.samples.append((now, int(p["id"]), p["jitter"]))

    def summary(self, h: float) -> dict[str, Any]:
        """slack [ms] over the samples (p50, p99, max) and the largest lag [ms]."""
        if not self.samples:
            return {"samples": 0}
        slack = np.array([j["slack"] for _, _, j in self.samples]) * h * 1e3
        return {
            "samples": len(self.samples),
            "slack_ms": {
                "p50": float(np.percentile(slack, 50)),
                "p99": float(np.percentile(slack, 99)),
                "max": float(slack.max()),
            },
            "lag_ms_max": 1e3 * h * max(j["lag"] for _, _, j in self.samples),
            "mean_wait_ms_max": max(j["mean_wait_ms"] for _, _, j in self.samples),
        }


def run(
    out_dir: Path, bots_n: int = 2, scenario_name: str = "hug", seconds: float = 10.0
) -> dict[str, Any]:
    if bots_n > LIVE_BOTS:
        from pliant.bench.room_replay import run_replaying

        return run_replaying(out_dir, bots_n, seconds)
    avatar = build_avatar()
    sc = scenario(scenario_name, avatar)
    spawns = sc.spawns + tuple(
        Placement(3.0 + 2.0 * i, 3.0, 0.0) for i in range(max(0, bots_n - 2))
    )
    with ServerProcess() as srv:
        srv.create_room("bench", "empty", [(p.x, p.y, p.yaw) for p in spawns])
        bots = make_bots(f"{srv.ws}/ws/bench", scenario_name, bots_n, keep_log=True)
        with JitterPoll(lambda: srv.room("bench"), period=0.1) as jitter:
            asyncio.run(run_bots(bots, seconds, stagger_s=0.25))
        info = srv.room("bench")
        gc_count = srv.metric("pliant_gc_pause_seconds_count")
        gc_total = srv.metric("pliant_gc_pause_seconds_sum")
        gc_longest = srv.metric("pliant_gc_pause_longest_seconds")
    report, traces = analyse(bots, spawns, seconds)
    report.update(
        {
            "scenario": scenario_name,
            "bots": bots_n,
            "seconds": seconds,
            "server_realtime_factor": info.get("realtime_factor"),
            # the server's own figures: its worst next-tick lateness over the ticks
            # that ran while the bots joined (0: none ended past the next deadline),
            # whether its physics thread ran real-time, its garbage collections
            "server_join_lateness_max_steps": info["join_lateness_max_steps"],
            "server_join_ticks": info["join_ticks"],
            "server_physics_realtime": info["physics_realtime"],
            "server_gc_pauses": int(gc_count),
            "server_gc_pause_mean_ms": 1e3 * gc_total / max(gc_count, 1.0),
            "server_gc_pause_longest_ms": 1e3 * gc_longest,
            # how long the room's jitter buffers held records beyond their transit
            "server_jitter": jitter.summary(bots[0].timestep),
            # the echo latency part by part (bench/room_latency.py)
            "latency_parts_ms": decompose(bots, jitter.samples, jitter.ticks),
            "budgets": BUDGETS,
        }
    )
    checks = {
        "max_penetration_mm": report["max_penetration_mm"] <= BUDGETS["max_penetration_mm"],
        "fidelity_rad_rms": (report["fidelity_rad_rms"] or np.inf) <= BUDGETS["fidelity_rad_rms"],
        "latency_p99_ms": (report["latency_ms"]["p99"] or np.inf) <= BUDGETS["latency_p99_ms"],
        "up_kBps_per_client": (report["up_kBps_per_client"] or np.inf)
        <= BUDGETS["up_kBps_per_client"],
        "down_kBps_per_avatar": (report["down_kBps_per_avatar"] or np.inf)
        <= BUDGETS["down_kBps_per_avatar"],
    }
    report["within_budget"] = checks
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "room.json").write_text(json.dumps(report, indent=2))
    _plot(out_dir / "room.png", traces, report)
    return report


def _plot(path: Path, traces: dict[int, Trace], report: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    t0 = min((tr.times[0] for tr in traces.values() if tr.times), default=0.0)
    for pid, tr in traces.items():
        a.plot(np.array(tr.times) - t0, np.array(tr.errors) * 1e3, ".", ms=3, label=f"player {pid}")
        if tr.latencies:
            b.hist(np.array(tr.latencies) * 1e3, bins=40, alpha=0.6, label=f"player {pid} (echo)")
    a.axhline(2.0, color="k", ls="--", lw=1, label="budget 2 mrad")
    a.set_xlabel("time [s]")
    a.set_ylabel("room vs own tracking sim, RMS [mrad]")
    a.set_title(
        f"fidelity (no-contact phases): {1e3 * (report['fidelity_rad_rms'] or 0):.2f} mrad RMS"
    )
    a.legend(fontsize=8)
    b.axvline(100.0, color="k", ls="--", lw=1, label="budget p99 100 ms")
    b.set_xlabel("input -> snapshot latency [ms]")
    b.set_title(
        f"latency p50 {report['latency_ms']['p50'] or np.nan:.0f} ms, "
        f"p99 {report['latency_ms']['p99'] or np.nan:.0f} ms"
    )
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
