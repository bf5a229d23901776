"""bench/snapshot_playback.py: what a receiver shows of avatars that come every other
snapshot, against their true motion."""

from __future__ import annotations

from pliant.bench.snapshot_playback import measure


def test_the_curve_between_carrying_snapshots_beats_the_line_holding_and_extrapolating() -> None:
    r = measure(avatars=4, seconds=0.6)
    for viewer in ("spectator", "player"):
        got = r[viewer]
        curve = got["interpolated"]["position_mm_max"]
        assert curve < got["linear"]["position_mm_max"] / 2
        assert curve < got["extrapolated"]["position_mm_max"] / 10
        assert curve < got["held"]["position_mm_max"] / 20
        assert got["interpolated"]["angle_deg_max"] < got["linear"]["angle_deg_max"] / 2
        # the former stream (every avatar every snapshot, full steps) played the same way
        # is closer, within a few millimetres of the new one
        assert got["before_curve"]["position_mm_max"] < curve < 5.0
