"""Writes the golden frames: one .msgpack file per message type (and the second frame of
an Upstream and a Snapshot stream, coded against the first; and a stream of four
snapshots, snapshot_coarse_0..3, with a mode 3 delta and coarse avatars), plus
expected.json with the same messages as plain JSON for the browser's tests.

    .venv/bin/python tests/golden/make_golden.py           # rewrite the files
    .venv/bin/python tests/golden/make_golden.py --check   # fail if they are out of date

Values are simple and exact: arrays lie on their quantisation grids (multiples of 2^-11
for targets and quaternions, 2^-4 for torques, 2^-10 for positions, 2^-8 for k_stiff) and
float fields are not whole numbers, so a JavaScript encoder writes them as float64 too.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from pliant.shared.protocol.codec import encode
from pliant.shared.protocol.messages import (
    AvatarBodies,
    Bye,
    ContactEvent,
    Error,
    Hello,
    Message,
    Ping,
    PlayerId,
    Pong,
    PropPose,
    Refuse,
    Snapshot,
    Upstream,
    Welcome,
)
from pliant.shared.protocol.snapshot_encoding import SnapshotHistory
from pliant.shared.protocol.upstream_encoding import UpstreamEncoding, UpstreamHistory

HERE = Path(__file__).parent
HASH = "0123456789abcdef" * 4

UPSTREAM = [
    Upstream(
        first_step=100,
        targets=np.array(
            [
                [0.5, -0.25, 0.125, 1.0],
                [0.5078125, -0.25, 0.1171875, 1.0],
                [0.515625, -0.25, 0.109375, 1.0],
            ]
        ),
        k_stiff=np.array([2.0, 2.0, 2.5]),
        torques=np.array([[1.5, -2.25, 0.0625], [1.5625, -2.25, 0.0], [1.625, -2.25, -0.0625]]),
    ),
    Upstream(
        first_step=103,
        targets=np.array(
            [
                [0.5234375, -0.25, 0.1015625, 1.0],
                [0.53125, -0.25, 0.09375, 1.0],
                [0.5390625, -0.25, 0.0859375, 1.0],
            ]
        ),
        k_stiff=np.array([2.5, 2.5, 2.5]),
        torques=np.array([[1.6875, -2.25, -0.125], [1.75, -2.25, -0.1875], [1.8125, -2.25, -0.25]]),
    ),
]

# A stream in the encoding of protocol version 3: a step per column (`column_bits`: the
# array's bits plus each column's offset, down to 2^6 N for a root force) and the torques
# and target velocities predicted with order 1. The key batch says so; the delta batch
# that continues it carries no `encoding` and no `column_bits`.
COLUMNS_ENCODING = UpstreamEncoding(
    target_bits=11,
    torque_bits=4,
    velocity_bits=0,
    order=2,
    torque_order=1,
    velocity_order=1,
    target_offsets=(0, 0, -4, -4),
    torque_offsets=(-10, -6, 0, 2),
    velocity_offsets=(0, 0, 1, 1),
)
UPSTREAM_COLUMNS = [
    Upstream(
        first_step=7,
        targets=np.array(
            [
                [0.25, -0.5, 0.0625, 1.0],
                [0.2509765625, -0.5, 0.0625, 1.0],
                [0.251953125, -0.5, 0.125, 0.9375],
            ]
        ),
        k_stiff=np.array([1.0, 1.0, 1.0]),
        torques=np.array(
            [[640.0, -12.0, 0.5, 0.25], [704.0, -12.0, 0.5625, 0.25], [576.0, -8.0, 0.5, 0.0]]
        ),
        target_velocities=np.array(
            [[1.0, 0.0, 0.5, -1.5], [1.0, 0.0, 0.5, -1.5], [2.0, 0.0, 0.5, -2.0]]
        ),
        encoding=COLUMNS_ENCODING,
    ),
    Upstream(
        first_step=10,
        targets=np.array(
            [
                [0.2529296875, -0.5, 0.125, 0.9375],
                [0.25390625, -0.5, 0.125, 0.9375],
                [0.2548828125, -0.5, 0.1875, 0.9375],
            ]
        ),
        k_stiff=np.array([1.0, 1.0, 1.0]),
        torques=np.array(
            [[576.0, -8.0, 0.5, 0.0], [640.0, -8.0, 0.5, 0.0], [640.0, -8.0, 0.4375, 0.0]]
        ),
        target_velocities=np.array(
            [[2.0, 0.0, 0.5, -2.0], [2.0, 0.0, 0.5, -2.0], [1.0, 0.0, 0.5, -2.0]]
        ),
        encoding=COLUMNS_ENCODING,
    ),
]

SNAPSHOTS = [
    Snapshot(
        tick=600,
        server_time=1.2,
        bodies=[
            AvatarBodies(
                PlayerId(7),
                positions=np.array([[1.0, 2.0, 0.9375], [1.0, 2.0, 1.5], [1.25, 2.0, 1.25]]),
                quaternions=np.array(
                    [[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0]]
                ),
            )
        ],
        props=[PropPose("ball", np.array([1.5, 0.25, 0.125]), np.array([1.0, 0.0, 0.0, 0.0]))],
        contacts=[ContactEvent(PlayerId(7), 2, 12.5, (1.25, 2.0, 1.25))],
        full=True,
        joined=[PlayerId(7)],
    ),
    Snapshot(
        tick=608,
        server_time=1.216,
        echo=70001,  # a player's own connection: its step last played (a uint32 on the wire)
        bodies=[
            AvatarBodies(
                PlayerId(7),
                positions=np.array(
                    [[1.0078125, 2.0, 0.9375], [1.0078125, 2.0, 1.5], [1.2578125, 2.0, 1.25]]
                ),
                quaternions=np.array(
                    [[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0]]
                ),
            )
        ],
    ),
]

# Frames whose arrays are mostly unchanged, so that their blocks take the masked form
# (docs/protocol.md 4.1): a thin batch of 16 targets of which two move, and a full snapshot
# of an avatar of 20 bodies most of which sit at the root's position.
MASKED: dict[str, Message] = {
    "upstream_masked": Upstream(
        first_step=500,
        targets=np.array(
            [[0.5 + 0.0078125 * i, -0.25 - 0.015625 * i * i] + [0.0] * 14 for i in range(4)]
        ),
        k_stiff=np.array([1.0, 1.0, 1.0, 1.0]),
    ),
    "snapshot_masked": Snapshot(
        tick=900,
        server_time=1.8,
        bodies=[
            AvatarBodies(
                PlayerId(3),
                positions=np.array([[0.5, -1.25, 0.875]] * 19 + [[0.75, -1.25, 1.5]]),
                quaternions=np.array([[0.5, 0.5, 0.5, 0.5]] * 10 + [[1.0, 0.0, 0.0, 0.0]] * 10),
            )
        ],
        full=True,
    ),
}


def _coarse_stream() -> list[Snapshot]:
    """Four snapshots of two avatars (docs/protocol.md 4.3, 4.3.1): player 4 moves along a
    parabola (its fourth frame is exactly the quadratic extrapolation: mode 3), player 9
    comes 4 times coarser (coarse 2) and then twice (coarse 1: a key frame again)."""
    out = []
    for k in range(4):
        p4 = np.array([[0.5, -1.0, 0.875], [0.5, -1.0, 1.375], [0.75, -1.0, 1.125]])
        p4[:, 0] += k * k * 2.0**-9
        p9 = np.array([[2.0, 1.0, 0.9375], [2.0, 1.0, 1.5]])
        p9[:, 1] += k * 2.0**-7
        out.append(
            Snapshot(
                tick=1200 + 8 * k,
                server_time=2.5 + 0.016 * k,
                bodies=[
                    AvatarBodies(
                        PlayerId(4),
                        p4,
                        np.array(
                            [[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0]]
                        ),
                    ),
                    AvatarBodies(
                        PlayerId(9), p9, np.array([[0.5, 0.5, 0.5, 0.5], [1.0, 0.0, 0.0, 0.0]])
                    ),
                ],
                full=k == 0,
                coarse=(0, 2 if k < 3 else 1),
            )
        )
    return out


COARSE = _coarse_stream()

SINGLE: dict[str, Message] = {
    "hello": Hello(
        player_name="ada",
        avatar={"height": 1.75, "skeleton": "vrm-humanoid", "scale": [1.5, 0.5]},
        token="t0k3n",
        mode="full",
        method="PLIANT",
    ),
    "welcome": Welcome(
        player_id=PlayerId(7),
        resume_id="r-7",
        avatar_mjcf="<mujoco/>",
        avatar_hash=HASH,
        timestep=0.002,
        gains={"kp": np.array([100.5, 200.5]), "kv": np.array([10.5, 20.5])},
        joint_names=["hip", "knee"],
        server_step=1234,
        server_time=2.468,
        snapshot_rate=62.5,
        torque_limits=np.array([150.5, 80.5]),
    ),
    "refuse": Refuse("room_full", "the room has 8 players"),
    "ping": Ping(client_time=12.25),
    "pong": Pong(client_time=12.25, server_time=3.5),
    "error": Error("rate_limited", "slow down"),
    "bye": Bye("leaving"),
}


def frames() -> dict[str, tuple[Message, bytes]]:
    """file stem -> (message, its frame). The *_delta frames follow the first frame of
    their stream and decode only with that stream's history."""
    out = {name: (msg, encode(msg)) for name, msg in {**SINGLE, **MASKED}.items()}
    up = UpstreamHistory()
    out["upstream"] = (UPSTREAM[0], encode(UPSTREAM[0], upstream=up))
    out["upstream_delta"] = (UPSTREAM[1], encode(UPSTREAM[1], upstream=up))
    cols = UpstreamHistory()
    out["upstream_columns"] = (UPSTREAM_COLUMNS[0], encode(UPSTREAM_COLUMNS[0], upstream=cols))
    out["upstream_columns_delta"] = (
        UPSTREAM_COLUMNS[1],
        encode(UPSTREAM_COLUMNS[1], upstream=cols),
    )
    snaps = SnapshotHistory()
    out["snapshot"] = (SNAPSHOTS[0], encode(SNAPSHOTS[0], snapshots=snaps))
    out["snapshot_delta"] = (SNAPSHOTS[1], encode(SNAPSHOTS[1], snapshots=snaps))
    coarse = SnapshotHistory()
    for k, msg in enumerate(COARSE):
        out[f"snapshot_coarse_{k}"] = (msg, encode(msg, snapshots=coarse))
    return dict(sorted(out.items()))


def as_json(value: Any) -> Any:
    """A message as plain JSON: {"t": type, field: value, ...}, arrays as nested lists."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if hasattr(value, "__dataclass_fields__"):
        fields = {name: as_json(getattr(value, name)) for name in value.__dataclass_fields__}
        return {"t": type(value).__name__, **fields}
    if isinstance(value, dict):
        return {k: as_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [as_json(v) for v in value]
    return value


def expected_json() -> str:
    return json.dumps({name: as_json(msg) for name, (msg, _) in frames().items()}, indent=1) + "\n"


def main(argv: list[str]) -> int:
    check = "--check" in argv
    stale = []
    files = {f"{name}.msgpack": data for name, (_, data) in frames().items()}
    files["expected.json"] = expected_json().encode()
    for name, data in files.items():
        path = HERE / name
        if check:
            if not path.exists() or path.read_bytes() != data:
                stale.append(name)
        else:
            path.write_bytes(data)
    if stale:
        print("out of date:", ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
