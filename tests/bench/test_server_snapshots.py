"""bench/server_snapshots.py: the per-viewer encode it times is the hub's, and its bytes
are what the viewers get."""

from __future__ import annotations

from pliant.bench.server_snapshots import SKIP, encode_cost
from pliant.shared.protocol.bandwidth import lively_dancers, measure_snapshots


def test_spectators_get_one_streams_bytes_and_players_no_more() -> None:
    pos, quat = lively_dancers(4, seconds=0.25)
    spectators = encode_cost(pos, quat, viewers=3, players=False)
    players = encode_cost(pos, quat, viewers=4, players=True)
    # a spectator's stream is the one connection of measure_snapshots, less the first SKIP
    alone = measure_snapshots(pos, quat, rate=60.0)
    head = measure_snapshots(pos[:SKIP], quat[:SKIP], rate=60.0)
    seconds = (pos.shape[0] - SKIP) / 60.0
    expected = (alone.nbytes - head.nbytes) / 4 / seconds / 1e3
    assert abs(spectators["kBps_per_avatar"] - expected) < 1e-9
    # the dancers stand metres apart: players get the far ones coarse, never more bytes
    assert players["kBps_per_avatar"] < spectators["kBps_per_avatar"]
    assert spectators["encode_us"] > 0 and players["encode_us"] > 0
