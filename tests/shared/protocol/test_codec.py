"""The codec: round trips both ways, the golden frames, and every validation rule."""

from __future__ import annotations

import contextlib
import importlib.util
import math
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import rice
from pliant.shared.protocol import upstream_encoding as up
from pliant.shared.protocol.codec import MAX_MESSAGE_BYTES, decode, encode
from pliant.shared.protocol.messages import (
    MAX_RECORDS,
    AvatarBodies,
    Bye,
    Hello,
    Message,
    Ping,
    PlayerId,
    Snapshot,
    Upstream,
    Welcome,
)
from pliant.shared.protocol.snapshot_encoding import SnapshotEncoding, SnapshotHistory
from pliant.shared.protocol.upstream_encoding import UpstreamEncoding, UpstreamHistory

GOLDEN = Path(__file__).parents[2] / "golden"
_spec = importlib.util.spec_from_file_location("make_golden", GOLDEN / "make_golden.py")
assert _spec is not None and _spec.loader is not None
make_golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_golden)


def raises(code: str) -> Any:
    return pytest.raises(ProtocolError, match=f"^{code}: ")


def wire_of(msg: Message) -> dict[str, Any]:
    wire: dict[str, Any] = msgpack.unpackb(encode(msg))
    return wire


def pack(wire: dict[str, Any]) -> bytes:
    data: bytes = msgpack.packb(wire, use_bin_type=True)
    return data


def upstream(n: int = 4, nq: int = 5, nv: int = 5, seed: int = 0) -> Upstream:
    rng = np.random.default_rng(seed)
    return Upstream(
        first_step=10,
        targets=rng.uniform(-2, 2, (n, nq)),
        k_stiff=rng.uniform(1, 9, n),
        torques=rng.uniform(-50, 50, (n, nv)),
    )


# --- golden frames ---------------------------------------------------------------------


GOLDEN_NAMES = sorted(p.stem for p in GOLDEN.glob("*.msgpack"))


def test_every_message_type_has_a_golden_frame() -> None:
    types = {type(msg).__name__ for msg, _ in make_golden.frames().values()}
    assert types == {"Hello", "Welcome", "Refuse", "Upstream", "Snapshot", "Ping", "Pong"} | {
        "Error",
        "Bye",
    }
    assert sorted(make_golden.frames()) == GOLDEN_NAMES


def test_golden_files_are_up_to_date() -> None:
    assert make_golden.main(["--check"]) == 0


@pytest.mark.parametrize("name", GOLDEN_NAMES)
def test_golden_frame_decodes_to_the_expected_message_and_back(name: str) -> None:
    frames = make_golden.frames()
    data = (GOLDEN / f"{name}.msgpack").read_bytes()
    snapshots, upstream_history = SnapshotHistory(), UpstreamHistory()
    if name.endswith("_delta"):  # decode the stream's first frame first
        first = (GOLDEN / f"{name.removesuffix('_delta')}.msgpack").read_bytes()
        decode(first, snapshots=snapshots, upstream=upstream_history)
    stream, _, index = name.rpartition("_")
    if stream == "snapshot_coarse":  # and the frames before it in its stream
        for k in range(int(index)):
            decode((GOLDEN / f"{stream}_{k}.msgpack").read_bytes(), snapshots=snapshots)
    msg = decode(data, snapshots=snapshots, upstream=upstream_history)
    expected = frames[name][0]
    assert msg == expected
    if not name.endswith("_delta") and not (stream == "snapshot_coarse" and index != "0"):
        assert encode(msg) == data


def test_golden_masked_frames_carry_masked_blocks() -> None:
    """The golden vectors exercise the masked form (docs/protocol.md 4.1) on both sides."""
    up_wire = msgpack.unpackb((GOLDEN / "upstream_masked.msgpack").read_bytes())
    assert up_wire["targets"][0] == 0xFF
    snap_wire = msgpack.unpackb((GOLDEN / "snapshot_masked.msgpack").read_bytes())
    assert snap_wire["bodies"][0][3][0] == 0xFF
    assert "encoding" not in up_wire and "encoding" not in snap_wire  # the defaults


def test_a_resting_avatar_costs_a_few_bytes_per_snapshot() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(-1, 1, (22, 3))
    quat = rng.normal(size=(22, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    sender, receiver = SnapshotHistory(), SnapshotHistory()
    sizes = []
    for tick in range(4):
        msg = Snapshot(tick, tick / 60, [AvatarBodies(PlayerId(1), pos, quat)], full=tick == 0)
        data = encode(msg, snapshots=sender)
        back = decode(data, snapshots=receiver)
        assert isinstance(back, Snapshot)
        np.testing.assert_allclose(back.bodies[0].positions, pos, atol=2**-11)
        sizes.append(len(msgpack.unpackb(data)["bodies"][0][3]))
    assert sizes[0] > 100  # the key frame
    assert max(sizes[1:]) <= 1 + 6 + 3  # marker, mask of 44 units, three parameters


def test_golden_coarse_stream_takes_every_mode_and_coarseness() -> None:
    """snapshot_coarse_0..3 (docs/protocol.md 4.3): a quadratic extrapolation (mode 3), an
    avatar sent coarse, and a change of coarseness that starts that avatar afresh."""
    entries = [
        msgpack.unpackb((GOLDEN / f"snapshot_coarse_{k}.msgpack").read_bytes())["bodies"]
        for k in range(4)
    ]
    assert [[e[2] for e in frame] for frame in entries] == [[0, 0], [1, 1], [2, 2], [3, 0]]
    assert [[e[4] if len(e) == 5 else 0 for e in frame] for frame in entries] == [[0, 2]] * 3 + [
        [0, 1]
    ]
    history = SnapshotHistory()
    for k in range(4):
        msg = decode((GOLDEN / f"snapshot_coarse_{k}.msgpack").read_bytes(), snapshots=history)
        assert isinstance(msg, Snapshot)
        assert msg == make_golden.COARSE[k]
    # frame 3 refers to frames 0..2 of player 4: without them it is malformed
    with pytest.raises(ProtocolError, match="mode 3 delta"):
        decode((GOLDEN / "snapshot_coarse_3.msgpack").read_bytes(), snapshots=SnapshotHistory())


def test_a_delta_needs_frames_of_its_coarseness() -> None:
    """An avatar's frames at one coarseness are no history for another: a delta that
    names another coarseness than its frames' is malformed, not silently mis-scaled."""
    history = SnapshotHistory()
    decode((GOLDEN / "snapshot_coarse_0.msgpack").read_bytes(), snapshots=history)
    wire = msgpack.unpackb((GOLDEN / "snapshot_coarse_1.msgpack").read_bytes())
    wire["bodies"][1][4] = 1  # player 9's frames are at coarse 2
    with pytest.raises(ProtocolError, match="mode 1 delta without a previous frame"):
        decode(msgpack.packb(wire, use_bin_type=True), snapshots=history)
    wire["bodies"][1][4] = 4
    with pytest.raises(ProtocolError, match=r"coarse=4 outside 0\.\.3"):
        decode(msgpack.packb(wire, use_bin_type=True), snapshots=history)


def test_golden_delta_frames_need_their_history() -> None:
    for name in ("upstream_delta", "snapshot_delta"):
        with raises("malformed"):
            decode((GOLDEN / f"{name}.msgpack").read_bytes())


def test_golden_expected_json_matches_the_messages() -> None:
    assert (GOLDEN / "expected.json").read_text() == make_golden.expected_json()


# --- round trips -----------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(make_golden.frames()))
def test_message_round_trip(name: str) -> None:
    msg = make_golden.frames()[name][0]
    data = encode(msg)
    assert decode(data) == msg
    assert encode(decode(data)) == data


def test_upstream_round_trip_off_the_grid_is_within_half_a_step() -> None:
    msg = upstream()
    back = decode(encode(msg))
    assert isinstance(back, Upstream) and back.torques is not None and msg.torques is not None
    e = msg.encoding
    assert np.abs(back.targets - msg.targets).max() <= 2.0 ** -(e.target_bits + 1)
    assert np.abs(back.torques - msg.torques).max() <= 2.0 ** -(e.torque_bits + 1)
    assert np.abs(back.k_stiff - msg.k_stiff).max() <= 2.0 ** -(e.stiffness_bits + 1)
    assert encode(back) == encode(msg)


def test_upstream_with_velocities_and_every_order() -> None:
    rng = np.random.default_rng(3)
    for order in (0, 1, 2):
        msg = Upstream(
            5,
            rng.normal(size=(7, 3)),
            np.full(7, 1.0),
            None,
            rng.normal(size=(7, 3)),
            UpstreamEncoding(order=order),
        )
        back = decode(encode(msg))
        assert isinstance(back, Upstream) and back.target_velocities is not None
        assert back.torques is None
        assert np.abs(back.target_velocities - msg.target_velocities).max() <= 2.0**-8  # type: ignore[operator]
        assert back.encoding.order == order


def test_upstream_stream_round_trip_continues_batches() -> None:
    sender, receiver = UpstreamHistory(), UpstreamHistory()
    rng = np.random.default_rng(1)
    signal = np.cumsum(rng.normal(0, 0.01, (40, 6)), axis=0)
    for first in range(0, 40, 8):
        msg = Upstream(first, signal[first : first + 8], np.full(8, 2.0))
        data = encode(msg, upstream=sender)
        assert msgpack.unpackb(data)["delta"] is (first > 0)
        back = decode(data, upstream=receiver)
        assert isinstance(back, Upstream)
        assert np.abs(back.targets - msg.targets).max() <= 2.0**-12
    # A batch that does not follow on starts afresh.
    msg = Upstream(100, signal[:8], np.full(8, 2.0))
    assert msgpack.unpackb(encode(msg, upstream=sender))["delta"] is False


@settings(max_examples=60, deadline=None)
@given(
    hnp.arrays(
        np.float64, st.tuples(st.integers(1, 12), st.integers(1, 6)), elements=st.floats(-100, 100)
    ),
    st.integers(0, 2),
    st.integers(0, 14),
)
def test_upstream_targets_property(targets: np.ndarray, order: int, bits: int) -> None:
    msg = Upstream(
        0,
        targets,
        np.full(targets.shape[0], 5.0),
        encoding=UpstreamEncoding(target_bits=bits, order=order),
    )
    data = encode(msg)
    back = decode(data)
    assert isinstance(back, Upstream)
    assert np.abs(back.targets - targets).max() <= 2.0 ** -(bits + 1) + 1e-12
    assert encode(back) == data


def test_snapshot_round_trip_with_history_and_players_coming_and_going() -> None:
    sender, receiver = SnapshotHistory(), SnapshotHistory()
    rng = np.random.default_rng(2)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (5, 1))
    for tick in range(6):
        players = [0, 1] if tick < 3 else [1, 2]
        bodies = [
            AvatarBodies(PlayerId(p), rng.uniform(-1, 1, (5, 3)) + tick * 0.01, quat)
            for p in players
        ]
        msg = Snapshot(
            tick, tick * 0.1, bodies, full=tick == 0, left=[PlayerId(0)] if tick == 3 else []
        )
        data = encode(msg, snapshots=sender)
        modes = [entry[2] for entry in msgpack.unpackb(data)["bodies"]]
        back = decode(data, snapshots=receiver)
        assert isinstance(back, Snapshot)
        for got, sent in zip(back.bodies, msg.bodies, strict=True):
            assert got.player_id == sent.player_id
            assert np.abs(got.positions - sent.positions).max() <= 2.0**-11
        if tick == 4:
            # player 1: two frames of history (random jumps: mode 1 codes them best);
            # player 2 new at 3: one frame
            assert modes == [1, 1]
        assert receiver.players() == sender.players()
    assert sender.players() == [1, 2]


@pytest.mark.parametrize(("path", "mode"), [("still", 1), ("line", 2), ("parabola", 3)])
def test_the_encoder_picks_the_extrapolation_that_fits(path: str, mode: int) -> None:
    """With three frames of history, an avatar at rest is coded against its last frame,
    one moving steadily against the linear and one accelerating against the quadratic
    extrapolation: each then costs only its mask (all residuals zero)."""
    sender, receiver = SnapshotHistory(), SnapshotHistory()
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    base = np.random.default_rng(5).uniform(-1, 1, (4, 3))
    for k in range(5):
        shift = {"still": 0, "line": k, "parabola": k * k}[path] * 2.0**-8
        msg = Snapshot(k, k / 60, [AvatarBodies(PlayerId(1), base + shift, quat)], full=k == 0)
        data = encode(msg, snapshots=sender)
        back = decode(data, snapshots=receiver)
        assert isinstance(back, Snapshot)
        np.testing.assert_allclose(back.bodies[0].positions, base + shift, atol=2**-11)
        entry = msgpack.unpackb(data)["bodies"][0]
    assert entry[2] == mode
    assert len(entry[3]) <= 1 + 1 + 3  # marker, mask of 8 units, three parameters


def test_snapshot_quaternion_sign_follows_the_stream() -> None:
    """q and -q are one rotation: the coder keeps whichever is closer to the prediction."""
    sender, receiver = SnapshotHistory(), SnapshotHistory()
    q = np.array([[0.0, 0.0, 0.0, 1.0]])
    for sign in (1.0, -1.0, 1.0):
        msg = Snapshot(0, 0.0, [AvatarBodies(PlayerId(1), np.zeros((1, 3)), sign * q)])
        back = decode(encode(msg, snapshots=sender), snapshots=receiver)
        assert isinstance(back, Snapshot)
        assert np.array_equal(back.bodies[0].quaternions, q)  # the stream's sign, not -q


def test_changing_the_snapshot_encoding_restarts_the_stream() -> None:
    sender, receiver = SnapshotHistory(), SnapshotHistory()
    body = AvatarBodies(PlayerId(1), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))
    encode(Snapshot(0, 0.0, [body]), snapshots=sender)
    data = encode(Snapshot(1, 0.1, [body], encoding=SnapshotEncoding(9, 10)), snapshots=sender)
    assert msgpack.unpackb(data)["bodies"][0][2] == 0
    decode(data, snapshots=receiver)


# --- validation: one rule per test -----------------------------------------------------


def test_nan_in_an_array_is_refused() -> None:
    targets = np.zeros((2, 3))
    targets[1, 2] = np.nan
    with raises("not_finite"):
        Upstream(0, targets, np.ones(2))


def test_nan_on_the_wire_is_refused() -> None:
    wire = wire_of(Ping(1.5))
    wire["client_time"] = math.nan
    with raises("not_finite"):
        decode(pack(wire))
    snap = wire_of(make_golden.SNAPSHOTS[0])
    snap["props"]["positions"] = np.array([np.inf, 0, 0], "<f4").tobytes()
    with raises("not_finite"):
        decode(pack(snap))


def test_wrong_shape_is_refused() -> None:
    with raises("bad_shape"):
        Upstream(0, np.zeros((2, 3)), np.ones(2), torques=np.zeros((3, 3)))
    with raises("bad_shape"):
        Upstream(0, np.zeros((2, 3)), np.ones(3))
    with raises("bad_shape"):
        AvatarBodies(PlayerId(1), np.zeros((2, 3)), np.zeros((2, 3)))


def test_bodies_from_the_simulation_equal_checked_ones_and_encode_the_same() -> None:
    # AvatarBodies.of_simulation skips the value checks (the server's own poses), not
    # the shapes; what it makes is the same message, byte for byte on the wire
    rng = np.random.default_rng(3)
    pos = rng.normal(size=(22, 3))
    quat = rng.normal(size=(22, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    fast = AvatarBodies.of_simulation(PlayerId(4), pos.copy(), quat.copy())
    checked = AvatarBodies(PlayerId(4), pos, quat)
    assert fast == checked
    assert not fast.positions.flags.writeable and not fast.quaternions.flags.writeable
    frames = [encode(Snapshot(7, 0.014, bodies=[b], full=True)) for b in (fast, checked)]
    assert frames[0] == frames[1]
    with raises("bad_shape"):
        AvatarBodies.of_simulation(PlayerId(1), np.zeros((2, 3)), np.zeros((2, 3)))
    with raises("bad_type"):
        AvatarBodies.of_simulation(PlayerId(1), np.zeros((2, 3), np.float32), np.zeros((2, 4)))


def test_wrong_shape_on_the_wire_is_refused() -> None:
    snap = wire_of(make_golden.SNAPSHOTS[0])
    snap["props"]["quaternions"] = snap["props"]["quaternions"][:-4]
    with raises("bad_shape"):
        decode(pack(snap))
    wire = wire_of(upstream())
    wire["nv"] = 0
    with raises("bad_shape"):
        decode(pack(wire))


def test_counts_that_disagree_with_the_data_are_refused() -> None:
    wire = wire_of(upstream(n=4))
    wire["n"] = 5
    with raises("malformed"):
        decode(pack(wire))


def test_wrong_field_type_is_refused() -> None:
    wire = wire_of(make_golden.SINGLE["hello"])
    wire["player_name"] = 42
    with raises("bad_type"):
        decode(pack(wire))
    wire = wire_of(upstream())
    wire["targets"] = [1.0, 2.0]
    with raises("bad_type"):
        decode(pack(wire))
    wire = wire_of(Ping(1.0))
    wire["client_time"] = True
    with raises("bad_type"):
        decode(pack(wire))


def test_k_stiff_out_of_range_is_refused() -> None:
    with raises("out_of_range"):
        Upstream(0, np.zeros((2, 3)), np.array([1.0, 9.5]))
    with raises("out_of_range"):
        Upstream(0, np.zeros((2, 3)), np.array([0.5, 2.0]))
    wire = wire_of(Upstream(0, np.zeros((2, 3)), np.array([2.0, 2.0])))
    wire["k_stiff"], _ = up.pack(np.array([[2.0], [12.0]]), 8, 2, "k")
    with raises("out_of_range"):
        decode(pack(wire))


@pytest.mark.parametrize("name", ["", "x" * 33, "bad\nname"])
def test_player_name_rules(name: str) -> None:
    with raises("out_of_range"):
        Hello(player_name=name, avatar_hash="0" * 64)


def test_hello_needs_exactly_one_avatar() -> None:
    with raises("malformed"):
        Hello(player_name="ada")
    with raises("malformed"):
        Hello(player_name="ada", avatar={}, avatar_hash="0" * 64)
    with raises("out_of_range"):
        Hello(player_name="ada", avatar_hash="XYZ" + "0" * 61)
    with raises("not_finite"):
        Hello(player_name="ada", avatar={"height": math.inf})


def test_hello_mode_and_method_are_checked() -> None:
    with raises("out_of_range"):
        Hello(player_name="ada", avatar_hash="0" * 64, mode="fat")  # type: ignore[arg-type]
    with raises("out_of_range"):
        Hello(player_name="ada", avatar_hash="0" * 64, method="PD")  # type: ignore[arg-type]


def test_quaternions_must_be_unit() -> None:
    with raises("out_of_range"):
        AvatarBodies(PlayerId(1), np.zeros((1, 3)), np.array([[2.0, 0, 0, 0]]))


def test_snapshot_repeating_a_player_is_refused() -> None:
    body = make_golden.SNAPSHOTS[0].bodies[0]
    with raises("malformed"):
        Snapshot(0, 0.0, [body, body])


def test_oversize_frame_is_refused() -> None:
    with raises("too_large"):
        decode(b"\x80" * (MAX_MESSAGE_BYTES + 1))
    big = Hello(player_name="ada", avatar={"blob": "x" * MAX_MESSAGE_BYTES})
    with raises("too_large"):
        encode(big)


def test_too_many_records_are_refused() -> None:
    with raises("too_large"):
        Upstream(0, np.zeros((MAX_RECORDS + 1, 2)), np.ones(MAX_RECORDS + 1))
    wire = wire_of(upstream())
    wire["n"] = MAX_RECORDS + 1
    with raises("too_large"):
        decode(pack(wire))


def test_quantised_values_beyond_the_fixed_point_range_are_refused() -> None:
    with raises("out_of_range"):
        encode(Upstream(0, np.full((1, 1), 1e5), np.ones(1)))


def test_unknown_type_is_refused() -> None:
    with raises("bad_type"):
        decode(pack({"t": "Teleport", "v": 3}))
    with raises("bad_type"):
        decode(pack({"v": 3}))


def test_version_mismatch_is_refused() -> None:
    wire = wire_of(Bye())
    wire["v"] = 2  # version 3 changed the Upstream batch (per-column steps, docs/protocol.md)
    with raises("version_mismatch"):
        decode(pack(wire))


def test_unknown_and_missing_fields_are_refused() -> None:
    wire = wire_of(Bye("x"))
    wire["extra"] = 1
    with raises("malformed"):
        decode(pack(wire))
    del wire["extra"], wire["reason"]
    with raises("malformed"):
        decode(pack(wire))


def test_not_a_map_is_refused() -> None:
    with raises("malformed"):
        decode(pack([1, 2]))  # type: ignore[arg-type]
    with raises("malformed"):
        decode(b"")


@pytest.mark.parametrize("name", GOLDEN_NAMES)
def test_truncated_frames_are_refused(name: str) -> None:
    data = (GOLDEN / f"{name}.msgpack").read_bytes()
    for cut in range(1, len(data)):
        with pytest.raises(ProtocolError):
            decode(data[:cut])


def test_corrupt_rice_blocks_are_refused() -> None:
    wire = wire_of(upstream())
    block = wire["targets"]
    for bad in (block + b"\x00", block[:1] + b"\xff" * (len(block) - 1), b"\x1f" + block[1:]):
        wire["targets"] = bad
        with pytest.raises(ProtocolError):
            decode(pack(wire))


def test_rice_round_trip_and_parameters() -> None:
    values = np.array([0, 1, 2, 3, 100, 5, 0, 0], dtype=np.int64)
    data = rice.encode(values, [3, 5])
    assert np.array_equal(rice.decode(data, [3, 5], "x"), values)
    assert rice.encode(np.zeros(0, dtype=np.int64), [0]) == b"\x00"
    signed = np.array([-3, -1, 0, 1, 7], dtype=np.int64)
    assert np.array_equal(rice.unzigzag(rice.zigzag(signed)), signed)


def test_welcome_rules() -> None:
    golden = make_golden.SINGLE["welcome"]
    assert isinstance(golden, Welcome)
    wire = wire_of(golden)
    wire["avatar_hash"] = "abc"
    with raises("out_of_range"):
        decode(pack(wire))
    wire = wire_of(golden)
    wire["torque_limits"] = b"\x00" * 7
    with raises("bad_shape"):
        decode(pack(wire))


# --- fuzz ------------------------------------------------------------------------------


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_raise_only_protocol_errors(data: bytes) -> None:
    with contextlib.suppress(ProtocolError):
        decode(data)


_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=16),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(make_golden.frames())), st.data())
def test_mutated_golden_frames_raise_only_protocol_errors(name: str, data: st.DataObject) -> None:
    wire = msgpack.unpackb(make_golden.frames()[name][1])
    key = data.draw(st.sampled_from(sorted(wire)))
    wire[key] = data.draw(_values)
    with contextlib.suppress(ProtocolError):
        decode(pack(wire), snapshots=SnapshotHistory(), upstream=UpstreamHistory())


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(make_golden.frames())), st.integers(0, 10_000), st.integers(0, 7))
def test_bit_flips_raise_only_protocol_errors(name: str, where: int, bit: int) -> None:
    frame = bytearray(make_golden.frames()[name][1])
    frame[where % len(frame)] ^= 1 << bit
    with contextlib.suppress(ProtocolError):
        decode(bytes(frame))
