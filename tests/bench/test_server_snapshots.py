"""bench/server_snapshots.py: the per-viewer encode it times is the hub's, and its bytes
are what the viewers get: at most 3 kB/s per avatar for 16 lively dancers in view."""

from __future__ import annotations

from pliant.bench.server_snapshots import encode_cost
from pliant.shared.protocol.bandwidth import lively_dancers

TARGET_KBPS = 3.0  # issue 13: per avatar at 60 Hz, 16 avatars in view


def test_sixteen_lively_dancers_cost_each_viewer_at_most_3_kBps_per_avatar() -> None:
    """Bytes are deterministic for fixed states. Every avatar at full steps at 60 Hz
    cost 4.05 (a spectator) and 3.91 kB/s (a player); the others at 30 Hz and 2x
    coarser bring both under 3."""
    pos, quat = lively_dancers(16, seconds=1.0)
    spectators = encode_cost(pos, quat, viewers=2, players=False)
    players = encode_cost(pos, quat, viewers=16, players=True)
    assert spectators["kBps_per_avatar"] <= TARGET_KBPS
    assert players["kBps_per_avatar"] <= TARGET_KBPS
    assert spectators["encode_us"] > 0 and players["encode_us"] > 0
