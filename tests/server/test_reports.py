"""Who was reset and why, and failures: logged sparingly, counted in the metrics."""

from __future__ import annotations

import logging
from types import SimpleNamespace

from pliant.server.metrics import RoomMetrics
from pliant.server.reports import FailureLog, ResetReport


def fake_room() -> SimpleNamespace:
    return SimpleNamespace(
        name="r",
        sim=SimpleNamespace(reset_reasons={}),
        players={1: SimpleNamespace(name="mallory"), 2: SimpleNamespace(name="ada")},
        metrics=RoomMetrics(),
    )


def test_resets_are_logged_once_then_summarised_and_counted(caplog) -> None:
    room, report = fake_room(), ResetReport(every_s=60.0)
    with caplog.at_level(logging.WARNING, logger="pliant.server"):
        room.sim.reset_reasons[(1, "out_of_bounds")] = 1
        report.report(room, 0.0)
        for t in range(1, 60):  # a reset a tick for a minute: no line per reset
            room.sim.reset_reasons[(1, "out_of_bounds")] += 500
            report.report(room, float(t))
        room.sim.reset_reasons[(2, "solver")] = 1
        report.report(room, 60.0)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        "room 'r': the avatar of player 1 ('mallory') was reset: out_of_bounds",
        "room 'r': the avatar of player 2 ('ada') was reset: solver",
    ]
    with caplog.at_level(logging.WARNING, logger="pliant.server"):
        report.report(room, 61.0)
        room.sim.reset_reasons[(1, "out_of_bounds")] += 1
        report.report(room, 62.0)
    assert "reset 29501 more times in 62 s: out_of_bounds" in caplog.records[-1].getMessage()
    assert room.metrics.reset_reasons == {"out_of_bounds": 29502, "solver": 1}
    del room.players[1]  # it left: forgotten, its counts stay in the totals
    report.report(room, 63.0)
    assert (1, "out_of_bounds") not in room.sim.reset_reasons
    assert room.metrics.reset_reasons["out_of_bounds"] == 29502


def test_a_failure_is_logged_with_its_traceback_once_and_counted(caplog) -> None:
    room, failures = fake_room(), FailureLog(every_s=60.0)
    with caplog.at_level(logging.ERROR, logger="pliant.server"):
        for t in range(100):
            try:
                raise ValueError("out_of_range")
            except ValueError:
                failures.failed(room, "encoding a snapshot", t * 0.01)
    assert room.metrics.failures == 100
    assert len(caplog.records) == 1 and caplog.records[0].exc_info is not None
    with caplog.at_level(logging.ERROR, logger="pliant.server"):
        try:
            raise ValueError("again")
        except ValueError:
            failures.failed(room, "encoding a snapshot", 61.0)
    assert "failed 100 more times in 61 s" in caplog.records[-1].getMessage()


def test_with_no_pause_every_report_is_logged(caplog) -> None:
    room, report = fake_room(), ResetReport(every_s=0.0)
    with caplog.at_level(logging.WARNING, logger="pliant.server"):
        for t in range(3):
            room.sim.reset_reasons[(1, "too_fast")] = t + 1
            report.report(room, float(t))
    assert len(caplog.records) == 3
