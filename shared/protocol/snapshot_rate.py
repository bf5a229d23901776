"""Which avatars a viewer's snapshot carries (docs/protocol.md 4.3.3).

A player's own avatar is in every snapshot of its stream (its input latency, measured by
`Snapshot.echo`, is about that avatar); every other avatar is in every EVERY-th one, the
avatars of one snapshot taking turns by their place in it, so that each snapshot carries
about 1 / EVERY of them and the snapshot size stays even. An avatar left out of a
snapshot that is not `full` keeps its last pose on the receiver, which interpolates each
avatar between the snapshots that carried it.

A viewer whose snapshots were skipped (a slow reader) or whose avatars changed places
(a join, a leave) gets any avatar it has not been sent for EVERY snapshots of the room
at once, so that no avatar waits longer than EVERY room snapshots while the viewer is
served.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

EVERY = 2
"""Another player's avatar is carried in every EVERY-th snapshot (30 Hz at 60 Hz)."""


def carried(
    sequence: int,
    ids: Sequence[int],
    own: int | None,
    carried_at: Mapping[int, int],
    every: int = EVERY,
) -> tuple[bool, ...]:
    """Per avatar of `ids` (a snapshot's players, in its order), whether the snapshot
    number `sequence` of the room carries it to a viewer whose own avatar is `own` (None:
    a spectator) and who was last sent each player at the sequence `carried_at` gives
    (missing: never). Own avatar: always; another: when its turn comes (`(sequence + i) %
    every == 0` for the i-th avatar) or when it was not carried for `every` snapshots."""
    return tuple(
        pid == own
        or (sequence + i) % every == 0
        or sequence - carried_at.get(pid, sequence - every) >= every
        for i, pid in enumerate(ids)
    )
