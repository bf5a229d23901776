"""The room bench's latency parts from known logs: each part is the time it should be."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from pliant.bench.room_latency import decompose

H = 0.002


def test_the_parts_of_a_known_echo_latency() -> None:
    # one bot: batches of 10 made 4 ms late every other batch (its loop against its clock),
    # each at the server 3 ms after it was made; the snapshot of tick T leaves at the
    # server's wall time T * h + 1 (a constant offset) and arrives 5 ms later, echoing
    # the record of step T - 20 (the 3rd of its batch when T = 22 mod 10)
    step_wall: dict[int, float] = {}
    for first in range(0, 1000, 10):
        made = 1.0 + (first + 10) * H + (0.004 if first % 20 else 0.0)
        step_wall.update({first + i: made for i in range(10)})
    snaps = [
        (1.0 + t * H + 0.005, SimpleNamespace(tick=t, echo=t - 20)) for t in range(22, 1000, 10)
    ]
    bot: Any = SimpleNamespace(
        player_id=1,
        timestep=H,
        stats=SimpleNamespace(step_wall=step_wall, snapshot_log=snaps, skipped_steps=0),
    )
    samples = [
        (
            0.0,
            1,
            {
                "last_batch": (f, step_wall[f] + 0.003),
                "wait_ms": {"p50": 7.0, "p99": 9.0},
                "counts": {"played": 5},
            },
        )
        for f in range(0, 1000, 10)
    ]
    ticks = [(1.0 + t * H - 0.001, 1.0 + t * H + 0.001, t) for t in range(0, 1001, 50)]
    parts = decompose([bot], samples, ticks)
    assert parts["send_late"]["p50"] == pytest.approx(2.0, abs=2.0)  # 0 or 4
    assert parts["send_late"]["p99"] == pytest.approx(4.0)
    assert parts["batch_position"]["p50"] == pytest.approx(2 * 1e3 * H)  # the 3rd record
    assert parts["transit"]["p50"] == pytest.approx(3.0)
    assert parts["buffer_wait"] == {"p50": 7.0, "p99": 9.0}
    assert parts["down"]["p50"] == pytest.approx(5.0)
    assert parts["down_uncertainty_ms"] == pytest.approx(1.0)
    assert parts["tick"]["p50"] == 1e3 * H
    # the total: from the made time of the echoed step to the snapshot's arrival
    assert parts["total"]["p99"] > parts["down"]["p99"]
