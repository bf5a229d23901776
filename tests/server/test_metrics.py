"""/metrics: the Prometheus text format, and series that move as they should."""

from __future__ import annotations

import gc
import re

import numpy as np

from pliant.server.gcwatch import GcPauses
from pliant.server.metrics import Histogram, RoomMetrics, render
from pliant.shared.protocol import Error, Ping, Snapshot, Upstream, encode

FAMILIES = {
    "pliant_tick_duration_seconds": "histogram",
    "pliant_tick_lateness_seconds": "histogram",
    "pliant_realtime_factor": "gauge",
    "pliant_players": "gauge",
    "pliant_bytes_received_total": "counter",
    "pliant_bytes_sent_total": "counter",
    "pliant_rejected_messages_total": "counter",
    "pliant_avatar_resets_total": "counter",
    "pliant_join_lateness_max_steps": "gauge",
    "pliant_physics_realtime": "gauge",
    "pliant_physics_failures_total": "counter",
    "pliant_joins_dropped_total": "counter",
    "pliant_joins_busy_total": "counter",
    "pliant_snapshots_skipped_total": "counter",
    "pliant_upstream_records_late_total": "counter",
    "pliant_avatar_resets_by_reason_total": "counter",
    "pliant_room_failures_total": "counter",
    "pliant_rooms": "gauge",
}
GC_FAMILY = {"pliant_gc_pause_seconds": "histogram", "pliant_gc_pause_longest_seconds": "gauge"}
#: What /metrics adds of the process itself (server/process_metrics.py).
PROCESS_FAMILY = {"process_cpu_seconds_total": "counter", "process_resident_memory_bytes": "gauge"}
LABEL = r'[a-z_]+="(?:[^"\\]|\\.)*"'
SAMPLE = re.compile(rf"^([a-z_]+)(\{{{LABEL}(?:,{LABEL})*\}})? (\S+)$")


def parse(
    text: str, families: dict[str, str] = FAMILIES | GC_FAMILY
) -> dict[str, dict[str, float]]:
    """Check the exposition format line by line -> {family: {labels: value}}."""
    assert text.endswith("\n")
    types: dict[str, str] = {}
    out: dict[str, dict[str, float]] = {}
    for line in text.splitlines():
        if line.startswith("# HELP "):
            assert len(line.split(" ", 3)) == 4
            continue
        if line.startswith("# TYPE "):
            _, _, name, kind = line.split(" ")
            assert name not in types, f"{name} typed twice"
            types[name] = kind
            continue
        m = SAMPLE.match(line)
        assert m, f"not a sample line: {line!r}"
        name, labels, value = m.group(1), m.group(2) or "", m.group(3)
        family = re.sub(r"_(bucket|sum|count)$", "", name) if name not in types else name
        assert family in types, f"{name} has no TYPE line before it"
        out.setdefault(name, {})[labels] = float(value)
    assert types == families
    return out


def test_render_writes_the_text_format() -> None:
    m = RoomMetrics()
    for v in (0.0001, 0.0004, 0.0004, 0.003, 1.0):
        m.tick_seconds.observe(v)
    m.players, m.bytes_in, m.realtime_factor = 2, 1234, 0.998
    times = iter([0.0, 0.004])
    pauses = GcPauses(clock=lambda: next(times))
    pauses.seconds = Histogram((0.001, 0.01))
    pauses("start", {})
    pauses("stop", {})
    s = parse(render([("a", m), ('we"ird\\', RoomMetrics())], pauses))
    buckets = s["pliant_tick_duration_seconds_bucket"]
    assert buckets['{room="a",le="0.00025"}'] == 1
    assert buckets['{room="a",le="0.0005"}'] == 3
    assert buckets['{room="a",le="0.05"}'] == 4
    assert (
        buckets['{room="a",le="+Inf"}']
        == 5
        == s["pliant_tick_duration_seconds_count"]['{room="a"}']
    )
    assert abs(s["pliant_tick_duration_seconds_sum"]['{room="a"}'] - 1.0039) < 1e-12
    assert s["pliant_players"]['{room="a"}'] == 2
    assert s["pliant_bytes_received_total"]['{room="a"}'] == 1234
    assert '{room="we\\"ird\\\\"}' in s["pliant_players"]  # label values escaped
    assert s["pliant_rooms"][""] == 2
    # the process's garbage collections: one series, no room label
    assert s["pliant_gc_pause_seconds_bucket"] == {
        '{le="0.001"}': 0,
        '{le="0.01"}': 1,
        '{le="+Inf"}': 1,
    }
    assert s["pliant_gc_pause_seconds_count"][""] == 1
    assert s["pliant_gc_pause_seconds_sum"][""] == 0.004
    assert s["pliant_gc_pause_longest_seconds"][""] == 0.004


def test_without_a_gc_histogram_there_is_no_gc_family() -> None:
    parse(render([("a", RoomMetrics())]), FAMILIES)


def test_histogram_quantiles() -> None:
    h = Histogram()
    assert h.quantile(0.99) == 0.0
    for _ in range(99):
        h.observe(0.0003)
    h.observe(0.01)
    assert h.quantile(0.5) == 0.0005
    assert h.quantile(0.99) == 0.0005
    assert h.quantile(1.0) == 0.016


def test_a_stall_shows_how_long_it_was_not_only_that_it_passed_50_ms() -> None:
    h = Histogram()
    for late in (0.0003, 0.3, 1.7):
        h.observe(late)
    assert h.quantile(0.6) == 0.5
    assert h.quantile(1.0) == 2.5


def test_the_series_move_with_the_room(server, http, new_room, hello, wire, avatar) -> None:
    room = new_room("metered")
    lab = '{room="metered"}'

    def scrape() -> dict[str, dict[str, float]]:
        r = http.get("/metrics")
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/plain")
        return parse(r.text, FAMILIES | GC_FAMILY | PROCESS_FAMILY)

    def value(s: dict[str, dict[str, float]], name: str) -> float:
        return s[name][lab]

    async def scenario() -> None:
        first = scrape()
        assert value(first, "pliant_players") == 0
        assert value(first, "pliant_bytes_received_total") == 0
        # the real-time factor is measured over a second of running
        await wire.until(
            lambda: abs(value(scrape(), "pliant_realtime_factor") - 1.0) < 0.1,
            timeout=5.0,
            what="a real-time factor near 1",
        )
        peer = await wire.Peer.open(server.ws_url("metered"))
        w = await peer.join(hello("ada"))
        joined = scrape()
        assert value(joined, "pliant_players") == 1
        assert value(joined, "pliant_bytes_received_total") > 1000  # the Hello, the avatar
        assert value(joined, "pliant_bytes_sent_total") > 1000  # the Welcome, its MJCF
        # traffic both ways
        targets = np.zeros((10, avatar.nv))
        for k in range(5):
            await peer.send(Upstream(w.server_step + 10 * k, targets, np.ones(10), targets))
        await peer.next(Snapshot)
        await wire.until(
            lambda: (
                value(scrape(), "pliant_bytes_received_total")
                > value(joined, "pliant_bytes_received_total") + 200
            ),
            what="the Upstream bytes to be counted",
        )
        busy = scrape()
        assert value(busy, "pliant_bytes_sent_total") > value(joined, "pliant_bytes_sent_total")
        assert value(busy, "pliant_rejected_messages_total") == 0
        # a bad frame is counted as rejected
        await peer.send(b"\xc1")
        assert (await peer.next(Error)).code == "malformed"
        await wire.until(
            lambda: value(scrape(), "pliant_rejected_messages_total") == 1,
            what="the rejected frame to be counted",
        )
        # a burst beyond the limits: the dropped frames are rejected messages too (the
        # server reads a flood at twice the frame limit, so a third or more are dropped)
        ping = encode(Ping(0.0))
        for _ in range(400):
            await peer.ws.send(ping)
        assert (await peer.next(Error)).code == "rate_limited"
        await wire.until(
            lambda: value(scrape(), "pliant_rejected_messages_total") > 1 + 30,
            what="dropped frames to be counted",
        )
        # ticks are timed
        ticks = value(scrape(), "pliant_tick_duration_seconds_count")
        await wire.until(
            lambda: value(scrape(), "pliant_tick_duration_seconds_count") > ticks + 50,
            what="more ticks",
        )
        assert room.metrics.tick_seconds.quantile(0.5) <= 0.002  # a tick fits its step
        # garbage collections are timed, whichever thread of the process starts them
        collections = scrape()["pliant_gc_pause_seconds_count"][""]
        gc.collect()
        assert scrape()["pliant_gc_pause_seconds_count"][""] >= collections + 1
        await peer.leave()
        await wire.until(lambda: value(scrape(), "pliant_players") == 0, what="the leave")

    wire.run(scenario())
