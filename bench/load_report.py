"""The report of a `pliant load` run: figures, the soak's targets, time series, and a plot."""

from __future__ import annotations

import itertools
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from pliant.bench.load import FLOOR_STEP_S, LoadRun
from pliant.bench.scrape import (
    Scrape,
    SocketQueues,
    bucket_bounds,
    bucket_delta,
    bucket_quantile,
)
from pliant.client.replay import ReplayStats

SOAK_SETTLE_S = 300.0  # [s] RSS growth is measured after the first 5 minutes
TARGETS = {
    "rss_growth_pct": 5.0,  # after the first 5 minutes, at most
    "lateness_p999_over_floor_steps": 1.0,
    "reconnects": 0,
    "resets": 0,
    "errors": 0,
}


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _ms(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else 1e3 * v


def _mb(s: Scrape | None) -> float | None:
    return None if s is None or s.rss_bytes is None else s.rss_bytes / 2**20


def _bot(b: ReplayStats, t0: float) -> dict[str, Any]:
    times = b.snapshot_times
    span = times[-1] - times[0] if len(times) > 1 else 0.0
    lat = [x for _, x in b.latencies]
    return {
        "name": b.name,
        "player_id": b.player_id,
        "joined_after_s": None if b.joined_at is None else b.joined_at - t0,
        "join_s": None
        if b.joined_at is None or b.started_at is None
        else b.joined_at - b.started_at,
        "snapshots": b.snapshots,
        "snapshot_rate_hz": (len(times) - 1) / span if span > 0 else 0.0,
        "gaps": b.gaps,
        "skipped_steps": b.skipped_steps,
        "congested_batches": b.congested_batches,
        "longest_gap_ms": 1e3 * b.longest_gap_s,
        "errors": len(b.errors),
        "first_errors": b.errors[:5],
        "error_times_s": [round(t - t0, 3) for t in b.error_times],
        "reconnects": b.reconnects,
        "byes": b.byes[:5],  # why the server closed its connections (a reconnect follows)
        "refused": b.refused,
        "latency_ms": {"p50": _ms(_pct(lat, 50)), "p99": _ms(_pct(lat, 99)), "n": len(lat)},
        "snapshots_without_echo": b.no_echo,
        "fidelity_rad": float(np.mean([e for _, e in b.fidelity])) if b.fidelity else None,
    }


def _series(scrapes: list[Scrape], t0: float) -> dict[str, list[float | None]]:
    out: dict[str, list[float | None]] = {
        k: []
        for k in (
            "t", "players", "realtime_factor", "lateness_p99_ms", "bytes_in_kBps",
            "bytes_out_kBps", "cpu_pct", "rss_mb", "resets",
        )
    }  # fmt: skip

    def fin(v: float | None) -> float | None:
        return None if v is None or not math.isfinite(v) else float(v)

    for a, b in itertools.pairwise(scrapes):
        dt = b.t - a.t
        if dt <= 0:
            continue
        out["t"].append(b.t - t0)
        out["players"].append(fin(b.players))
        out["realtime_factor"].append(fin(b.realtime_factor))
        d = bucket_delta(a.lateness_buckets, b.lateness_buckets)
        out["lateness_p99_ms"].append(_ms(bucket_quantile(d, 0.99)))
        out["bytes_in_kBps"].append(fin((b.bytes_in - a.bytes_in) / dt / 1e3))
        out["bytes_out_kBps"].append(fin((b.bytes_out - a.bytes_out) / dt / 1e3))
        cpu = None if a.cpu_s is None or b.cpu_s is None else 100.0 * (b.cpu_s - a.cpu_s) / dt
        out["cpu_pct"].append(cpu)
        out["rss_mb"].append(None if b.rss_bytes is None else b.rss_bytes / 2**20)
        out["resets"].append(fin(b.resets - scrapes[0].resets))  # since the run's start
    return out


def _latency_bins(bots: list[ReplayStats], t0: float, width: float) -> dict[str, list[float]]:
    pts = sorted((a - t0, x) for b in bots for a, x in b.latencies)
    out: dict[str, list[float]] = {"t": [], "p50_ms": [], "p99_ms": []}
    if not pts:
        return out
    edges = np.arange(0.0, pts[-1][0] + width, width)
    ts = np.array([p[0] for p in pts])
    xs = np.array([p[1] for p in pts])
    for lo in edges:
        sel = xs[(ts >= lo) & (ts < lo + width)]
        if sel.size:
            out["t"].append(float(lo + width / 2))
            out["p50_ms"].append(float(np.percentile(sel, 50) * 1e3))
            out["p99_ms"].append(float(np.percentile(sel, 99) * 1e3))
    return out


def _queues(queues: list[SocketQueues], t0: float) -> dict[str, Any]:
    """The kernel's queues over the run [kB]: in all and on the fullest connection, each
    side (server unread and unsent, bots unsent), and their maxima over the run."""
    sides = ("server_unread", "server_unsent", "client_unsent")
    series: dict[str, list[float]] = {"t": []}
    for side in sides:
        series[f"{side}_total_kB"], series[f"{side}_max_kB"] = [], []
    for q in queues:
        series["t"].append(q.t - t0)
        for side in sides:
            v = getattr(q, side)
            series[f"{side}_total_kB"].append(sum(v) / 1e3)
            series[f"{side}_max_kB"].append(max(v, default=0) / 1e3)
    peak = {k: max(v, default=None) for k, v in series.items() if k != "t"}
    return {
        "what": "kernel TCP queues of the connections to the server's port (/proc/net/tcp)",
        "samples": len(queues),
        "max_kB": peak,
        "series": series,
    }


def _rss_growth(scrapes: list[Scrape], t0: float) -> tuple[float | None, str]:
    rss = [(s.t - t0, s.rss_bytes) for s in scrapes if s.rss_bytes is not None]
    if not rss:
        return None, "the server reports no RSS"
    after = [(t, r) for t, r in rss if t >= SOAK_SETTLE_S]
    if len(after) < 2:
        return None, f"the run is shorter than {SOAK_SETTLE_S:.0f} s: no growth after it"
    base, end = after[0][1], after[-1][1]
    return 100.0 * (end - base) / base, f"from {base / 2**20:.1f} MB to {end / 2**20:.1f} MB"


def _lateness_met(lo: float, hi: float, target: float) -> bool | None:
    """Whether p99.9 [steps over the floor], known to lie in (lo, hi] (a histogram bucket),
    is within `target`: True if all the bucket is, False if none of it is, None where the
    bucket straddles the target or nothing was observed (the buckets cannot say)."""
    if math.isnan(hi) or math.isnan(lo):
        return None
    if hi <= target:
        return True
    if lo >= target:
        return False
    return None


def report(run: LoadRun) -> dict[str, Any]:
    cfg, t0 = run.config, run.t0
    bots = [_bot(b, t0) for b in run.bots]
    lat = [x for b in run.bots for _, x in b.latencies]
    sc = run.scrapes
    first, last = (sc[0], sc[-1]) if sc else (None, None)
    lateness = bucket_delta(first.lateness_buckets, last.lateness_buckets) if first and last else {}
    floor = np.array(run.floor) if run.floor else np.array([math.nan])
    h = float(run.room_info.get("timestep", FLOOR_STEP_S))
    late_lo, late_p999 = bucket_bounds(lateness, 0.999)
    floor_p999 = float(np.percentile(floor, 99.9))
    over = (late_p999 - floor_p999) / h if math.isfinite(late_p999) else math.inf
    over_lo = (late_lo - floor_p999) / h
    growth, growth_note = _rss_growth(sc, t0)
    resets = (last.resets - first.resets) if first and last else None
    errors = sum(len(b.errors) for b in run.bots)
    reconnects = sum(b.reconnects for b in run.bots)
    rtf = [s.realtime_factor for s in sc if math.isfinite(s.realtime_factor) and s.players > 0]
    cpu = [
        100.0 * (b.cpu_s - a.cpu_s) / (b.t - a.t)
        for a, b in itertools.pairwise(sc)
        if a.cpu_s is not None and b.cpu_s is not None and b.t > a.t
    ]
    played = sum(
        b.snapshot_times[-1] - b.joined_at for b in run.bots if b.joined_at and b.snapshot_times
    )
    checks = {
        "rss_growth_pct": None if growth is None else growth < TARGETS["rss_growth_pct"],
        "lateness_p999_over_floor_steps": _lateness_met(
            over_lo, over, TARGETS["lateness_p999_over_floor_steps"]
        ),
        "reconnects": reconnects == 0,
        "resets": None if resets is None or not math.isfinite(resets) else resets == 0,
        "errors": errors == 0,
    }
    verdicts = list(checks.values())
    checks["all"] = False if False in verdicts else None if None in verdicts else True
    return {
        "config": {k: v for k, v in cfg.__dict__.items() if k != "admin_key"},
        "machine": {"cpus": os.cpu_count(), "load_average_end": list(os.getloadavg())},
        "bots": bots,
        "players_max": max((s.players for s in sc if math.isfinite(s.players)), default=None),
        "latency_ms": {q: _ms(_pct(lat, float(q[1:]))) for q in ("p50", "p90", "p99", "p99.9")},
        "latency_samples": len(lat),
        "snapshot_rate_hz": {
            "mean": float(np.mean([b["snapshot_rate_hz"] for b in bots])) if bots else None,
            "min": min((b["snapshot_rate_hz"] for b in bots), default=None),
        },
        "gaps": sum(b.gaps for b in run.bots),
        "skipped_steps": sum(b.skipped_steps for b in run.bots),
        "congested_batches": sum(b.congested_batches for b in run.bots),
        "errors": errors,
        "reconnects": reconnects,
        "refused": [b.name for b in run.bots if b.refused],
        "server": {
            "resets": resets,
            "rejected": (last.rejected - first.rejected) if first and last else None,
            "realtime_factor_min": min(rtf, default=None),
            "realtime_factor_median": float(np.median(rtf)) if rtf else None,
            "tick_lateness_p99_ms": _ms(bucket_quantile(lateness, 0.99)),
            "tick_lateness_p999_ms": _ms(late_p999),
            # the histogram's bucket that holds p99.9: above its lower bound, at most its upper
            "tick_lateness_p999_bucket_ms": [_ms(late_lo), _ms(late_p999)],
            # past the histogram's last bucket (50 ms): the figure is only a lower bound
            "tick_lateness_p999_beyond_buckets": late_p999 == math.inf,
            "cpu_pct_mean": float(np.mean(cpu)) if cpu else None,
            "rss_mb_start": _mb(first),
            "rss_mb_end": _mb(last),
        },
        "load_process": {
            "what": "this load process (the bots) while they played: what one bot costs",
            "cpu_s": run.load_cpu_s,
            "cpu_pct_mean": 100.0 * run.load_cpu_s / run.load_wall_s if run.load_wall_s else None,
            "bot_seconds": played,
            "cpu_pct_per_bot": 100.0 * run.load_cpu_s / played if played > 0 else None,
        },
        "floor": {
            "what": "a loop on the 2 ms schedule doing nothing, in a process of its own",
            "lateness_p99_ms": _ms(float(np.percentile(floor, 99))),
            "lateness_p999_ms": _ms(floor_p999),
            "ticks": len(run.floor),
        },
        "soak": {
            "rss_growth_after_5min_pct": growth,
            "rss_growth_note": growth_note,
            "lateness_p999_over_floor_steps": over if math.isfinite(over) else None,
            "note": "lateness is a histogram's bucket bound (the server's /metrics buckets)",
        },
        "targets": TARGETS,
        "within_target": checks,
        "series": _series(sc, t0),
        "latency_series": _latency_bins(run.bots, t0, max(1.0, cfg.duration / 60.0)),
        "queues": _queues(run.queues, t0),
    }


def plot(rep: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, ls = rep["series"], rep["latency_series"]

    def arr(v: list[float | None]) -> np.ndarray:
        return np.array([np.nan if x is None else x for x in v], dtype=float)

    t = arr(s["t"])
    fig, ax = plt.subplots(4, 2, figsize=(12, 12), sharex=True)
    ax[0, 0].plot(t, arr(s["players"]))
    ax[0, 0].set_ylabel("players")
    resets = ax[0, 0].twinx()
    resets.step(t, arr(s["resets"]), color="C3", where="post")
    resets.set_ylabel("avatar resets so far", color="C3")
    ax[0, 1].plot(t, arr(s["lateness_p99_ms"]), label="tick lateness p99 (per scrape)")
    floor = rep["floor"]["lateness_p999_ms"]
    if floor is not None:
        ax[0, 1].axhline(floor, color="k", ls="--", lw=1, label="floor p99.9")
    ax[0, 1].set_ylabel("[ms]")
    ax[0, 1].legend(fontsize=8)
    ax[1, 0].plot(t, arr(s["realtime_factor"]))
    ax[1, 0].axhline(1.0, color="k", ls="--", lw=1)
    ax[1, 0].set_ylabel("real-time factor")
    ax[1, 1].plot(arr(ls["t"]), arr(ls["p50_ms"]), label="p50")  # type: ignore[arg-type]
    ax[1, 1].plot(arr(ls["t"]), arr(ls["p99_ms"]), label="p99")  # type: ignore[arg-type]
    ax[1, 1].set_ylabel("latency input -> snapshot [ms]")
    ax[1, 1].legend(fontsize=8)
    ax[2, 0].plot(t, arr(s["bytes_in_kBps"]), label="in")
    ax[2, 0].plot(t, arr(s["bytes_out_kBps"]), label="out")
    ax[2, 0].set_ylabel("server bytes [kB/s]")
    ax[2, 0].legend(fontsize=8)
    ax[2, 1].plot(t, arr(s["cpu_pct"]), label="CPU [%]")
    ax2 = ax[2, 1].twinx()
    ax2.plot(t, arr(s["rss_mb"]), color="C1", label="RSS [MB]")
    ax[2, 1].set_ylabel("server CPU [%]")
    ax2.set_ylabel("server RSS [MB]")
    qs = rep.get("queues", {}).get("series", {})
    if qs:
        qt = arr(qs["t"])
        for k, label in (
            ("server_unread", "server: not read yet"),
            ("client_unsent", "bots: not taken by the server"),
            ("server_unsent", "server: not taken by the bots"),
        ):
            ax[3, 0].plot(qt, arr(qs[f"{k}_total_kB"]), label=label)
            ax[3, 1].plot(qt, arr(qs[f"{k}_max_kB"]), label=label)
    ax[3, 0].set_ylabel("kernel TCP queues, all [kB]")
    ax[3, 1].set_ylabel("... the fullest connection [kB]")
    ax[3, 0].legend(fontsize=8)
    for a in ax[3]:
        a.set_xlabel("time [s]")
    cfg = rep["config"]
    fig.suptitle(
        f"pliant load: {cfg['bots']} bots, ramp {cfg['ramp']} s, {cfg['duration']} s; "
        f"latency p99 {rep['latency_ms']['p99'] or float('nan'):.0f} ms, "
        f"errors {rep['errors']}, reconnects {rep['reconnects']}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
