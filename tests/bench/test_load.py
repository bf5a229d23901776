"""`pliant load` end to end on a tiny budget: a real server process, replaying bots over
real websockets, /metrics scraped, load.json and load.png written."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from pliant.bench.scrape import Scrape, bucket_quantile, parse_metrics
from pliant.bench.serverproc import ServerProcess
from pliant.cli.main import main
from pliant.server.metrics import Histogram, RoomMetrics, render
from pliant.server.process_metrics import process_metrics


def test_a_scrape_reads_the_servers_own_metrics() -> None:
    m = RoomMetrics()
    m.players, m.realtime_factor, m.bytes_out, m.resets = 3, 0.97, 12345, 2
    for late in (0.0, 0.0, 0.0001, 0.003, 0.02):
        m.lateness_seconds.observe(late)
    text = render([("a", m), ("b", RoomMetrics())]) + process_metrics()
    s = Scrape.of(10.0, text, "a")
    assert (s.players, s.realtime_factor, s.bytes_out, s.resets) == (3, 0.97, 12345, 2)
    assert s.rss_bytes is not None and s.rss_bytes > 1e6 and s.cpu_s is not None
    assert bucket_quantile(s.lateness_buckets, 0.5) == 0.00025
    assert bucket_quantile(s.lateness_buckets, 0.999) == 0.05
    assert math.isnan(bucket_quantile(Scrape.of(0.0, text, "b").lateness_buckets, 0.99))
    assert parse_metrics('# HELP x\nnot a line\nx{a="1"} 2\n') == {
        ("x", frozenset({("a", "1")})): 2.0
    }
    assert Histogram().quantile(0.5) == 0.0


@pytest.mark.slow
def test_pliant_load_runs_end_to_end(tmp_path: Path) -> None:
    with ServerProcess() as srv:
        srv.create_room("tiny", "empty", config={"max_players": 2})
        argv = ["load", "--server", srv.url, "--room", "tiny", "--bots", "3", "--ramp", "1"]
        assert main([*argv, "--duration", "12", "--out", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "load.json").read_text())
    assert (tmp_path / "load.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # the room holds two: one bot is refused, and the report says so. Which one depends on
    # whose Hello reached the room third (a loaded machine may reorder the bots' starts)
    (refused,) = rep["refused"]
    names = [b["name"] for b in rep["bots"]]
    assert sorted(names) == ["load0", "load1", "load2"] and refused in names
    bot = {b["name"]: b for b in rep["bots"]}
    assert bot[refused]["first_errors"] == ["refused: room_full"]
    assert bot[refused]["player_id"] is None and bot[refused]["snapshots"] == 0
    # each bot plays 12 s from its own Welcome: on a slow machine the two need not overlap
    assert 1 <= rep["players_max"] <= 2
    playing = [b for b in rep["bots"] if b["name"] != refused]
    for b in playing:
        assert b["player_id"] is not None and b["snapshots"] > 0, b
        assert b["errors"] == 0 and b["reconnects"] == 0, b
    # latency (input -> own avatar in a snapshot) is a positive time; where the room could
    # not follow the records at all (a starved machine resets avatars), the report says how
    # many windows of snapshots matched no step instead
    if rep["latency_samples"]:
        assert 0.0 < rep["latency_ms"]["p50"] <= rep["latency_ms"]["p99"]
    else:
        assert all(b["unaligned_windows"] > 0 for b in playing), playing
    # the server was scraped through the run: players, bytes, CPU and RSS over time
    s = rep["series"]
    assert len(s["t"]) >= 3 and max(p or 0 for p in s["players"]) >= 1
    assert all(r is not None and r > 10 for r in s["rss_mb"])
    assert any((b or 0) > 0 for b in s["bytes_out_kBps"])
    srv = rep["server"]
    assert srv["tick_lateness_p999_ms"] is not None or srv["tick_lateness_p999_beyond_buckets"]
    assert rep["floor"]["ticks"] > 0
    assert rep["soak"]["rss_growth_after_5min_pct"] is None  # a 12 s run has no soak figure
    assert "shorter" in rep["soak"]["rss_growth_note"]
