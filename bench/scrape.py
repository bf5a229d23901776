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


@dataclass(frozen=True)
class SocketQueues:
    """The kernel's TCP queues of the connections to one server port at `t` [s] (what
    `ss -tn` shows as Recv-Q and Send-Q), per connection [bytes]: the server's side
    (unread: what the server has not read yet; unsent: what its peer has not taken) and the
    clients' side (unsent: what the server has not taken; unread) of this machine."""

    t: float
    server_unread: tuple[int, ...] = ()
    server_unsent: tuple[int, ...] = ()
    client_unsent: tuple[int, ...] = ()
    client_unread: tuple[int, ...] = ()


PROC_TCP = ("/proc/net/tcp", "/proc/net/tcp6")


def socket_queues(port: int, t: float, tables: tuple[str, ...] = PROC_TCP) -> SocketQueues:
    """The queues of the established TCP connections from or to `port` on this machine,
    from the kernel's tables (Linux; none where they cannot be read): one read of a file
    of a few lines per connection, cheap enough for every scrape."""
    sides: dict[str, list[int]] = {k: [] for k in ("su", "ss", "cs", "cu")}
    for table in tables:
        try:
            with open(table) as f:
                lines = f.read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            p = line.split()
            if len(p) < 5 or p[3] != "01":  # 01: established
                continue
            try:
                local = int(p[1].rsplit(":", 1)[1], 16)
                remote = int(p[2].rsplit(":", 1)[1], 16)
                tx, rx = (int(x, 16) for x in p[4].split(":"))
            except ValueError:
                continue
            if local == port:
                sides["su"].append(rx)
                sides["ss"].append(tx)
            elif remote == port:
                sides["cs"].append(tx)
                sides["cu"].append(rx)
    return SocketQueues(
        t, tuple(sides["su"]), tuple(sides["ss"]), tuple(sides["cs"]), tuple(sides["cu"])
    )
