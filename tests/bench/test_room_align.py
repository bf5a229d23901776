"""`pliant bench room`'s alignment of a bot's snapshots with the steps it made, on a
synthetic run whose bot falls behind real time halfway through (a loaded machine)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from pliant.bench import room

H = 0.002  # [s] the step
STALL_S = 0.4  # [s] the bot stops making steps this long, halfway


def _run(lag_before: int, lag_after: int) -> tuple[Any, list[Any]]:
    """A bot that makes step s at s H (after a stall at step 1500, STALL_S later), and a
    room that shows step tick - lag (lag_before, then lag_after once it has re-synced on
    the late records); a snapshot every 8 ticks arrives 5 ms after its tick."""
    steps = np.arange(3000)
    wall = {int(s): s * H + (STALL_S if s >= 1500 else 0.0) for s in steps}
    phase = np.linspace(0.0, 1.0, 5)
    track = {int(s): np.r_[0.0, 0.0, 0.0, np.sin(0.013 * s + phase)] for s in steps}
    bot = SimpleNamespace(stats=SimpleNamespace(tracking_q=track, step_wall=wall))
    snaps = []
    for tick in range(400, 3000 + lag_after, 8):
        arrival = tick * H + 0.005
        lag = lag_before if tick * H < 1500 * H + STALL_S else lag_after
        step = tick - lag
        if step in track and wall[step] <= arrival:
            snaps.append((arrival, SimpleNamespace(tick=tick), track[step]))
    return bot, snaps


def test_each_window_finds_the_lag_the_room_played_at_before_and_after_a_stall() -> None:
    lag_before, lag_after = 50, 50 + round(STALL_S / H)  # the room waited out the stall
    bot, snaps = _run(lag_before, lag_after)
    offsets = room._offsets(bot, snaps, H)  # type: ignore[arg-type]
    assert len(offsets) == len(snaps)
    for (arrival, snap, _), off in zip(snaps, offsets, strict=True):
        assert off is not None
        made = bot.stats.step_wall[snap.tick + off]
        assert 0.0 <= arrival - made <= room.MAX_LATENCY_S  # a step made before it showed
    # the windows before the stall and after it (the one across it pairs causally but
    # matches neither lag)
    firsts = {offsets[i] for i in range(0, room.ALIGN_WINDOW * 2)}
    lasts = {offsets[i] for i in range(len(offsets) - room.ALIGN_WINDOW, len(offsets))}
    assert firsts == {-lag_before} and lasts == {-lag_after}


def test_no_offset_is_taken_that_would_show_a_step_before_it_was_made() -> None:
    bot, snaps = _run(50, 50 + round(STALL_S / H))
    for i, (arrival, snap, q) in enumerate(snaps):  # the room seems to show the future
        snaps[i] = (arrival - 0.5, snap, q)
    offsets = room._offsets(bot, snaps, H)  # type: ignore[arg-type]
    for (arrival, snap, _), off in zip(snaps, offsets, strict=True):
        if off is not None:
            assert bot.stats.step_wall[snap.tick + off] <= arrival


def test_a_window_whose_pose_is_held_gives_no_latency() -> None:
    """Through a held pose (a hug's embrace) every offset matches alike: the alignment
    still gives one (the fidelity may use it) but says it does not stand out, so that no
    latency is taken from it (else any causal step within MAX_LATENCY_S could be picked)."""

    def region(bot: object, snaps: list[object]) -> list[bool]:
        aligned = room._aligned(bot, snaps, H)  # type: ignore[arg-type]
        return [
            distinct
            for (_, snap, _), (off, distinct) in zip(snaps, aligned, strict=True)  # type: ignore[misc]
            if 900 <= snap.tick - 50 < 1300 and off is not None
        ]

    moving = region(*_run(50, 50))
    assert moving and all(moving)  # the control: a moving pose stands out
    bot, snaps = _run(50, 50)
    held = np.r_[0.0, 0.0, 0.0, np.full(5, 0.3)]
    for s in range(0, 1500):  # longer than a window and the search (1.5 s) together
        bot.stats.tracking_q[s] = held
    snaps = [(a, snap, held if snap.tick - 50 < 1500 else q) for a, snap, q in snaps]
    inside = region(bot, snaps)
    assert inside and not any(inside)


def test_a_run_without_latency_samples_reports_none_that_reads_back_equal() -> None:
    """A NaN made room.json differ from the report it was written from (NaN != NaN)."""
    import json

    empty = {"latency_ms": room.latency_summary(np.array([]))}
    assert empty == {"latency_ms": {"p50": None, "p99": None}}
    assert json.loads(json.dumps(empty)) == empty
    full = room.latency_summary(np.arange(1.0, 101.0))
    assert full["p50"] == 50.5 and full["p99"] is not None and full["p99"] > 99.0
