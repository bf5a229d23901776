"""Reading a Pliant server's /metrics (the Prometheus text format) into numbers."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

_LINE = re.compile(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{[^}]*\})?\s+(\S+)$")
_LABEL = re.compile(r'(\w+)="((?:[^"\\]|\\.)*)"')


def parse_metrics(text: str) -> dict[tuple[str, frozenset[tuple[str, str]]], float]:
    """Every sample: (name, labels) -> value. Comments and malformed lines are skipped."""
    out: dict[tuple[str, frozenset[tuple[str, str]]], float] = {}
    for line in text.splitlines():
        m = _LINE.match(line.strip())
        if m is None:
            continue
        labels = frozenset(_LABEL.findall(m.group(2) or ""))
        try:
            out[(m.group(1), labels)] = float(m.group(3))
        except ValueError:
            continue
    return out


@dataclass(frozen=True)
class Scrape:
    """One scrape of one room and the process, at `t` [s] on the scraper's clock.

    lateness_buckets: cumulative counts of `pliant_tick_lateness_seconds` by upper bound [s].
    """

    t: float
    players: float
    realtime_factor: float
    bytes_in: float
    bytes_out: float
    resets: float
    rejected: float
    cpu_s: float | None
    rss_bytes: float | None
    lateness_buckets: dict[float, float] = field(default_factory=dict)

    @classmethod
    def of(cls, t: float, text: str, room: str) -> Scrape:
        s = parse_metrics(text)
        lab = frozenset({("room", room)})

        def get(name: str, labels: frozenset[tuple[str, str]] = lab) -> float:
            return s.get((name, labels), math.nan)

        buckets = {
            math.inf if v == "+Inf" else float(v): c
            for (name, labels), c in s.items()
            if name == "pliant_tick_lateness_seconds_bucket" and ("room", room) in labels
            for k, v in labels
            if k == "le"
        }
        cpu = s.get(("process_cpu_seconds_total", frozenset()))
        rss = s.get(("process_resident_memory_bytes", frozenset()))
        return cls(
            t,
            get("pliant_players"),
            get("pliant_realtime_factor"),
            get("pliant_bytes_received_total"),
            get("pliant_bytes_sent_total"),
            get("pliant_avatar_resets_total"),
            get("pliant_rejected_messages_total"),
            cpu,
            rss,
            dict(sorted(buckets.items())),
        )


def bucket_quantile(counts: dict[float, float], q: float) -> float:
    """The upper bound of the bucket holding quantile q of cumulative `counts` (bound ->
    count); nan without observations."""
    if not counts:
        return math.nan
    total = max(counts.values())
    if total <= 0:
        return math.nan
    for bound, c in sorted(counts.items()):
        if c >= q * total:
            return bound
    return math.inf


def bucket_bounds(counts: dict[float, float], q: float) -> tuple[float, float]:
    """(lower, upper): quantile q of cumulative `counts` lies above the bucket before the
    one that holds it and at most at that one's bound (`bucket_quantile`): the histogram
    says no more. (nan, nan) without observations; the top bucket's upper bound is inf."""
    hi = bucket_quantile(counts, q)
    if math.isnan(hi):
        return math.nan, math.nan
    below = [b for b in counts if b < hi]
    return (max(below) if below else 0.0), hi


def bucket_delta(a: dict[float, float], b: dict[float, float]) -> dict[float, float]:
    """Cumulative counts observed between two scrapes (b after a)."""
    return {k: v - a.get(k, 0.0) for k, v in b.items()}
