"""`pliant bench tables`: the README's tables, from the benchmarks' JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pliant.bench import tables
from pliant.bench.room import BUDGETS


def _room(**extra: Any) -> dict[str, Any]:
    return {
        "budgets": BUDGETS,
        "latency_ms": {"p50": 22.7, "p99": 30.8},
        "max_penetration_mm": 3.42,
        "fidelity_rad_rms": 5.41e-5,
        "up_kBps_per_client": 16.4,
        "down_kBps_per_avatar": 5.38,
        **extra,
    }


def test_the_room_table_has_a_row_per_figure_and_its_budget() -> None:
    text = tables.room(_room())
    assert "| max penetration [mm] | 3.4 | 10.0 |" in text
    assert "| latency p50 / p99 [ms] | 23 / 31 | p99 100.0 |" in text
    assert "own figures" not in text  # an older report, without the server's figures


def test_the_room_table_says_what_the_server_measured() -> None:
    text = tables.room(
        _room(
            server_join_ticks=18,
            server_join_lateness_max_steps=1.5,
            server_physics_realtime=False,
            server_gc_pauses=5,
            server_gc_pause_longest_ms=2.3,
        )
    )
    assert "ran with normal scheduling" in text
    assert "over the 18 ticks" in text and "1.50 steps" in text
    assert "5 garbage collections, the longest 2.3 ms" in text


def test_tables_are_made_for_the_reports_there_are(tmp_path: Path) -> None:
    (tmp_path / "room").mkdir()
    (tmp_path / "room" / "room.json").write_text(json.dumps(_room()))
    out = tables.tables(tmp_path)
    assert set(out) == {"room"} and out["room"] == tables.room(_room())


def _joins(**extra: Any) -> dict[str, Any]:
    return {
        "joins": 10,
        "room_avatars": 12,
        "max_lateness_steps": 1.46,
        "ticks_late_over_one_step": 7,
        "timed_ticks": 2290,
        "control_max_lateness_steps": 1.57,
        "control_ticks_late_over_one_step": 2,
        "floor_max_lateness_steps": 0.32,
        "floor_ticks_late_over_one_step": 0,
        **extra,
    }


def _server(joins: dict[str, Any]) -> dict[str, Any]:
    run = {
        "scenario": "pairs",
        "avatars": 16,
        "us_per_step": 905.0,
        "realtime_factor": 2.21,
        "lateness_ms": {"p99": 0.51},
        "snapshot_us": 84.0,
    }
    return {"runs": [run], "joins": joins}


def test_the_server_table_says_what_the_joins_came_to_and_why() -> None:
    plain = tables.server(_server(_joins()))
    assert "| pairs | 16 | 905 | 2.21 | 0.5 | 84 |" in plain
    assert "worst tick was 1.46 steps late" in plain and "worst 0.32 steps" in plain
    assert "What came before" not in plain  # an older report, without the causes
    text = tables.server(
        _server(
            _joins(
                late_causes={"catching_up": 3, "long_tick": 2, "late_wake": 1},
                control_late_causes={"catching_up": 0, "long_tick": 1, "late_wake": 1},
                longest_tick_ms=5.8,
                control_longest_tick_ms=2.1,
                median_tick_ms=0.9,
            )
        )
    )
    assert "2 a tick that ran past the deadline, 1 a late wake-up, 3 a tick already late;" in text
    assert "The longest tick took 5.8 ms during the joins and 2.1 ms alone" in text
    assert "the median tick 0.9 ms" in text
