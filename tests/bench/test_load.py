"""`pliant load` end to end on a tiny budget: a real server process, replaying bots over
real websockets, /metrics scraped, load.json and load.png written."""

from __future__ import annotations

import json
import math
import socket
import sys
import time
from pathlib import Path

import pytest

from pliant.bench.load import LoadConfig, LoadRun
from pliant.bench.load_report import plot, report
from pliant.bench.scrape import Scrape, SocketQueues, bucket_quantile, parse_metrics, socket_queues
from pliant.bench.serverproc import ServerProcess
from pliant.cli.main import main
from pliant.client.replay import ReplayStats
from pliant.server.metrics import TICK_BUCKETS_S, Histogram, RoomMetrics, render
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
    # latency (input -> own avatar in a snapshot, by the snapshot's echo) is a positive
    # time for every bot that played, and the report's latency series has it over time
    assert rep["latency_samples"] > 0
    assert 0.0 < rep["latency_ms"]["p50"] <= rep["latency_ms"]["p99"]
    for b in playing:
        assert b["latency_ms"]["n"] > 0 and b["latency_ms"]["p50"] > 0.0, b
    assert rep["latency_series"]["t"] and all(x > 0 for x in rep["latency_series"]["p50_ms"])
    # the server was scraped through the run: players, bytes, CPU and RSS over time
    s = rep["series"]
    assert len(s["t"]) >= 3 and max(p or 0 for p in s["players"]) >= 1
    assert all(r is not None and r > 10 for r in s["rss_mb"])
    assert any((b or 0) > 0 for b in s["bytes_out_kBps"])
    srv = rep["server"]
    assert srv["tick_lateness_p999_ms"] is not None or srv["tick_lateness_p999_beyond_buckets"]
    assert rep["floor"]["ticks"] > 0
    assert rep["queues"]["samples"] >= 3 and len(rep["queues"]["series"]["t"]) >= 3
    assert rep["soak"]["rss_growth_after_5min_pct"] is None  # a 12 s run has no soak figure
    assert "shorter" in rep["soak"]["rss_growth_note"]


def _scrape(t: float, resets: float, late: dict[float, float]) -> Scrape:
    return Scrape(t, 16.0, 1.0, 1e3 * t, 1e4 * t, resets, 0.0, 0.1 * t, 2e8, late)


def _run(late: dict[float, float], resets: float = 0.0, duration: float = 1800.0) -> LoadRun:
    cfg = LoadConfig("http://127.0.0.1:1", "load", 2, 1.0, duration)
    bots = []
    for i in range(2):
        b = ReplayStats(f"load{i}", player_id=i + 1, started_at=0.0, joined_at=0.5)
        b.snapshot_times = [0.5 + k / 60 for k in range(int(60 * duration))]
        b.snapshots = len(b.snapshot_times)
        b.latencies = [
            (1.0 + k * 0.1, 0.05 + 0.01 * (k % 7)) for k in range(int(10 * duration) - 20)
        ]
        bots.append(b)
    empty = dict.fromkeys(late, 0.0)
    scrapes = [
        _scrape(float(t), 0.0 if t < duration else resets, empty) for t in range(int(duration))
    ]
    scrapes.append(_scrape(duration, resets, late))
    return LoadRun(cfg, bots, scrapes, [0.0001] * 1000, 0.0, {"timestep": 0.002})


def _late(up_to: float) -> dict[float, float]:
    """Cumulative lateness buckets with every one of 10 000 ticks at most `up_to` [s]."""
    return {b: (10_000.0 if b >= up_to else 0.0) for b in (*TICK_BUCKETS_S, math.inf)}


def test_the_report_has_latency_over_a_long_run_and_says_which_targets_it_can_judge(
    tmp_path: Path,
) -> None:
    rep = report(_run(_late(0.002)))
    # latency samples through the whole half hour, binned: the plot's panel is not empty
    ls = rep["latency_series"]
    assert len(ls["t"]) >= 50 and max(ls["t"]) > 1700.0
    assert all(50.0 <= p <= 110.0 for p in ls["p99_ms"])
    plot(rep, tmp_path / "load.png")
    assert (tmp_path / "load.png").stat().st_size > 10_000
    # p99.9 in the bucket (1.5, 2] ms, the floor 0.1 ms: at most 0.95 steps over it: met
    met = rep["within_target"]
    assert met["lateness_p999_over_floor_steps"] is True
    assert met["resets"] is True and met["errors"] is True and met["all"] is True
    assert rep["server"]["tick_lateness_p999_bucket_ms"] == [1.5, 2.0]
    # (2, 3] ms straddles floor + 1 step (2.1 ms): the buckets cannot say, and do not
    assert report(_run(_late(0.003)))["within_target"]["lateness_p999_over_floor_steps"] is None
    # beyond the top bucket (50 ms): not met; and resets seen: not met
    beyond = report(_run(_late(math.inf), resets=3.0))
    assert beyond["within_target"]["lateness_p999_over_floor_steps"] is False
    assert beyond["within_target"]["resets"] is False and beyond["within_target"]["all"] is False
    assert beyond["series"]["resets"][-1] == 3.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the kernel's tables: Linux")
def test_socket_queues_reads_what_a_server_has_not_read_from_the_kernel() -> None:
    with socket.create_server(("127.0.0.1", 0)) as listener:
        port = listener.getsockname()[1]
        with socket.create_connection(("127.0.0.1", port)) as client:
            server_side, _ = listener.accept()
            with server_side:
                assert socket_queues(port, 0.0).server_unread == (0,)
                client.sendall(b"x" * 5000)  # never read by the server side
                while sum(socket_queues(port, 0.0).server_unread) < 5000:
                    time.sleep(0.001)  # the kernel moves it over loopback
                q = socket_queues(port, 1.0)
                assert q.server_unread == (5000,) and q.client_unsent == (0,), q
                server_side.sendall(b"y" * 300)
                while socket_queues(port, 0.0).client_unread != (300,):
                    time.sleep(0.001)
    # nothing to or from the port any more, and an unreadable table is no table
    assert socket_queues(port, 2.0, tables=("/nonexistent",)) == SocketQueues(2.0)


def test_the_report_has_the_queued_bytes_over_time(tmp_path: Path) -> None:
    run = _run(_late(0.002), duration=20.0)
    run.queues = [SocketQueues(float(t), (t * 1000, 10), (0, 0), (500, 500)) for t in range(20)]
    q = report(run)["queues"]
    assert q["samples"] == 20 and q["max_kB"]["server_unread_total_kB"] == 19.01
    assert q["max_kB"]["server_unread_max_kB"] == 19.0
    assert q["series"]["client_unsent_total_kB"] == [1.0] * 20
    plot(report(run), tmp_path / "load.png")
    assert (tmp_path / "load.png").stat().st_size > 10_000
