"""Server metrics in the Prometheus text exposition format (version 0.0.4).

Written by hand rather than with prometheus_client: four metric kinds in a
few dozen lines, and the dependency list stays the design card's.
"""

from __future__ import annotations

import bisect
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pliant.server.gcwatch import GcPauses

#: Up to a step (2 ms) finely, then coarsely up to 2.5 s: a room that stalls shows how
#: long, not only that a tick was later than 50 ms.
TICK_BUCKETS_S = (
    0.00025,
    0.0005,
    0.001,
    0.0015,
    0.002,
    0.003,
    0.004,
    0.006,
    0.008,
    0.016,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
)


@dataclass
class Histogram:
    buckets: tuple[float, ...] = TICK_BUCKETS_S
    counts: list[int] = field(default_factory=list)
    total: float = 0.0
    n: int = 0

    def __post_init__(self) -> None:
        self.counts = [0] * (len(self.buckets) + 1)

    def observe(self, value: float) -> None:
        self.counts[bisect.bisect_left(self.buckets, value)] += 1
        self.total += value
        self.n += 1

    def quantile(self, q: float) -> float:
        """Upper bucket bound below which a fraction q of the observations lie."""
        if self.n == 0:
            return 0.0
        need, acc = q * self.n, 0
        for bound, c in zip((*self.buckets, float("inf")), self.counts, strict=True):
            acc += c
            if acc >= need:
                return bound
        return float("inf")


@dataclass
class RoomMetrics:
    """Counters one room's threads update; read by the /metrics endpoint."""

    tick_seconds: Histogram = field(default_factory=Histogram)
    lateness_seconds: Histogram = field(default_factory=Histogram)
    realtime_factor: float = 0.0
    players: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    rejected: int = 0
    resets: int = 0
    join_lateness_steps: float = 0.0  # the worst next-tick lateness while a join/leave ran
    join_ticks: int = 0  # the ticks that ran while a join/leave ran (join_lateness_steps's)
    physics_realtime: int = 0  # 1 while the physics thread holds a real-time priority
    physics_failures: int = 0  # times the physics thread raised (the room is then closed)
    joins_dropped: int = 0  # joins dropped because their connection had gone
    joins_busy: int = 0  # joins refused with room_busy (the join queue was full)
    snapshots_skipped: int = 0  # snapshots not sent to a connection still writing older ones
    records_late: int = 0  # Upstream records that came after their tick: dropped (jitter.py)
    reset_reasons: dict[str, int] = field(default_factory=dict)  # resets by reason
    failures: int = 0  # failures of the room's broadcast loop (each logged, see reports.py)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)


def _escape(v: str) -> str:
    return v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _histogram(out: list[str], name: str, h: Histogram, lab: str) -> None:
    """The bucket, sum and count lines of one histogram series (`lab`: its labels)."""
    acc = 0
    sep = "," if lab else ""
    for bound, c in zip((*h.buckets, float("inf")), h.counts, strict=True):
        acc += c
        le = "+Inf" if bound == float("inf") else repr(bound)
        out.append(f'{name}_bucket{{{lab}{sep}le="{le}"}} {acc}')
    labels = f"{{{lab}}}" if lab else ""
    out.append(f"{name}_sum{labels} {h.total!r}")
    out.append(f"{name}_count{labels} {h.n}")


def render(rooms: Iterable[tuple[str, RoomMetrics]], gc: GcPauses | None = None) -> str:
    """The text format for all rooms, one label `room` per series; `gc`: the
    process's garbage collections, timed (pliant.server.gcwatch)."""
    rooms = list(rooms)
    out: list[str] = []

    def family(name: str, kind: str, help_: str) -> None:
        out.append(f"# HELP {name} {help_}")
        out.append(f"# TYPE {name} {kind}")

    family("pliant_tick_duration_seconds", "histogram", "Wall time of one physics step.")
    for name, m in rooms:
        with m.lock:
            lab = f'room="{_escape(name)}"'
            _histogram(out, "pliant_tick_duration_seconds", m.tick_seconds, lab)
    family("pliant_tick_lateness_seconds", "histogram", "How far each tick ended past the next.")
    for name, m in rooms:
        with m.lock:
            lab = f'room="{_escape(name)}"'
            _histogram(out, "pliant_tick_lateness_seconds", m.lateness_seconds, lab)
    simple = (
        (
            "pliant_realtime_factor",
            "gauge",
            "Simulated seconds per wall second, last second.",
            "realtime_factor",
        ),
        ("pliant_players", "gauge", "Players in the room.", "players"),
        ("pliant_bytes_received_total", "counter", "WebSocket payload bytes received.", "bytes_in"),
        ("pliant_bytes_sent_total", "counter", "WebSocket payload bytes sent.", "bytes_out"),
        (
            "pliant_rejected_messages_total",
            "counter",
            "Messages refused as invalid or over limits.",
            "rejected",
        ),
        (
            "pliant_avatar_resets_total",
            "counter",
            "Avatars reset (diverged, or outside the room): all reasons.",
            "resets",
        ),
        (
            "pliant_join_lateness_max_steps",
            "gauge",
            "Worst tick lateness while a join or leave was under way, in steps.",
            "join_lateness_steps",
        ),
        (
            "pliant_physics_realtime",
            "gauge",
            "1 while the room's physics thread holds a real-time priority (SCHED_FIFO).",
            "physics_realtime",
        ),
        (
            "pliant_physics_failures_total",
            "counter",
            "Times the room's physics thread raised; the room is then closed.",
            "physics_failures",
        ),
        (
            "pliant_joins_dropped_total",
            "counter",
            "Joins dropped before their compile or swap: the connection had gone.",
            "joins_dropped",
        ),
        ("pliant_joins_busy_total", "counter", "Joins refused with room_busy.", "joins_busy"),
        (
            "pliant_snapshots_skipped_total",
            "counter",
            "Snapshots not sent to a connection that had not yet taken the ones before.",
            "snapshots_skipped",
        ),
        (
            "pliant_upstream_records_late_total",
            "counter",
            "Upstream records that arrived after their tick (beyond the jitter buffer's lag "
            "and its cap): dropped, never applied.",
            "records_late",
        ),
    )
    for metric, kind, help_, attr in simple:
        family(metric, kind, help_)
        for name, m in rooms:
            out.append(f'{metric}{{room="{_escape(name)}"}} {getattr(m, attr)!r}')
    family(
        "pliant_avatar_resets_by_reason_total",
        "counter",
        "Avatar resets by reason (not_finite, too_fast, solver, out_of_bounds); "
        "the log names the player.",
    )
    for name, m in rooms:
        with m.lock:
            reasons = sorted(m.reset_reasons.items())
        for reason, n in reasons:
            lab = f'room="{_escape(name)}",reason="{_escape(reason)}"'
            out.append(f"pliant_avatar_resets_by_reason_total{{{lab}}} {n}")
    family(
        "pliant_room_failures_total",
        "counter",
        "Failures of a room's snapshot broadcast or expiry (each kind logged once).",
    )
    for name, m in rooms:
        out.append(f'pliant_room_failures_total{{room="{_escape(name)}"}} {m.failures}')
    family("pliant_rooms", "gauge", "Rooms running.")
    out.append(f"pliant_rooms {len(rooms)}")
    if gc is not None:
        family(
            "pliant_gc_pause_seconds",
            "histogram",
            "Garbage collections of the server process (every physics thread waits for one).",
        )
        _histogram(out, "pliant_gc_pause_seconds", gc.seconds, "")
        family("pliant_gc_pause_longest_seconds", "gauge", "The longest garbage collection.")
        out.append(f"pliant_gc_pause_longest_seconds {gc.longest_s!r}")
    return "\n".join(out) + "\n"
