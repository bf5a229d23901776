"""`pliant bench room` end to end: a real server process, real bots, the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pliant.bench import room

# real time on a loaded machine runs slower than the wall clock: the timeout guards
# against a hang, it does not guess the run's length
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]


@pytest.mark.xfail(
    reason="not yet seen passing: a run with no latency samples failed at once, since its "
    "NaN latency made room.json differ from the report (NaN != NaN; now None). What is left "
    "(2026-12-18, load 8 to 15 on 2 cores): the two live bots fall behind real time, their "
    "snapshots find no aligned step (latency_samples 0) and fidelity comes out None. Latency "
    "and fidelity now pair snapshots with steps by Snapshot.echo (no alignment); not yet run "
    "here since (2026-12-25, load 15 to 22)",
    strict=False,
)
def test_the_room_benchmark_reports_what_crossed_the_wire_and_the_server(
    tmp_path: Path,
) -> None:
    report = room.run(tmp_path, bots_n=2, scenario_name="hug", seconds=3.0)
    assert json.loads((tmp_path / "room.json").read_text()) == report
    assert (tmp_path / "room.png").stat().st_size > 0
    assert report["bots"] == 2 and set(report["within_budget"]) == set(room.BUDGETS)
    # each bot's snapshots echo the step the room last played into its avatar: a latency
    # is a positive time (the step was made before the snapshot showing it arrived), and
    # the poses paired by the echo give a fidelity figure
    assert report["latency_samples"] > 0
    p50, p99 = report["latency_ms"]["p50"], report["latency_ms"]["p99"]
    assert 0.0 < p50 <= p99
    assert report["fidelity_rad_rms"] is not None and report["fidelity_rad_rms"] < 0.1
    # the echo latency part by part (bench/room_latency.py): a batch reaches the server
    # after it was made, and the way down takes time too
    parts = report["latency_parts_ms"]
    assert parts["total"]["p50"] == pytest.approx(p50)
    assert parts["transit"]["p50"] is not None and parts["transit"]["p50"] > 0.0
    assert parts["send_late"]["p50"] >= 0.0 and parts["buffer_wait"]["p50"] is not None
    # the server's own figures: two joins happened and the room ticked through them
    assert report["server_join_ticks"] > 0
    assert 0.0 <= report["server_join_lateness_max_steps"] < 1e3
    assert isinstance(report["server_physics_realtime"], bool)
    assert report["server_gc_pauses"] >= 1  # its start-up collection, at least
    assert 0.0 < report["server_gc_pause_mean_ms"] <= report["server_gc_pause_longest_ms"]
