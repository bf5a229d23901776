"""Fuzzing: the protocol's parser against hypothesis-drawn mutations of valid frames (only
ProtocolError, never another exception), and `pliant fuzz` end to end on a small budget
against a real server with a witness player (no crash, no NaN in a snapshot)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pliant.bench.fuzz import _frames
from pliant.bench.mutate import MUTATIONS, mutate
from pliant.cli.main import main
from pliant.client.replay import UpstreamStream, record_stream
from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import MAX_MESSAGE_BYTES, decode


@pytest.fixture(scope="module")
def frames() -> list[bytes]:
    stream: UpstreamStream = record_stream("clip:punch", seconds=0.1)
    return _frames(stream, "fuzzer")


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), which=st.integers(0, 3))
def test_the_parser_answers_every_mutation_with_a_protocol_error_or_a_message(
    frames: list[bytes], seed: int, which: int
) -> None:
    rng = np.random.default_rng(seed)
    kind, data = mutate(frames[which], rng)
    assert kind in MUTATIONS
    if kind == "oversize":
        assert len(data) > MAX_MESSAGE_BYTES
    try:
        decode(data)
    except ProtocolError as e:
        assert e.code and str(e)  # a typed, explained refusal
    # anything else (RecursionError, KeyError, OverflowError, ...) fails the test


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_mutation_is_a_function_of_its_seed(frames: list[bytes], seed: int) -> None:
    a = mutate(frames[0], np.random.default_rng(seed))
    b = mutate(frames[0], np.random.default_rng(seed))
    assert a == b


@pytest.mark.slow
def test_pliant_fuzz_runs_end_to_end(tmp_path: Path) -> None:
    code = main(["fuzz", "--messages", "40", "--seed", "7", "--out", str(tmp_path)])
    rep = json.loads((tmp_path / "fuzz.json").read_text())
    assert (tmp_path / "fuzz.png").read_bytes()[:4] == b"\x89PNG"
    assert code == 0
    assert rep["messages"] == 40 and sum(rep["by_mutation"].values()) == 40
    assert rep["stopped_by"] == "messages"
    assert rep["crashes"] == 0 and rep["healthz_after"] == 200
    w = rep["witness"]
    assert w["nonfinite_snapshots"] == 0 and w["snapshots"] > 0 and w["errors"] == []
    # fidelity needs snapshots that echo a step of the witness's records; a starved
    # machine may play none, and the report then says how many snapshots echoed none
    assert w["fidelity_before_rad"] is not None or w["snapshots_without_echo"] > 0
    # the server refused what it was sent, with typed errors, and kept running
    assert rep["answers"].get("Error", 0) + rep["answers"].get("Bye", 0) > 0
    assert rep["rss_mb_before"] > 10 and rep["rss_mb_after"] > 10


@pytest.mark.slow
def test_pliant_fuzz_stops_at_its_time_budget_and_reports_the_rate(tmp_path: Path) -> None:
    budget = ["--messages", "1000000000", "--seconds", "3"]
    code = main(["fuzz", *budget, "--seed", "3", "--out", str(tmp_path)])
    rep = json.loads((tmp_path / "fuzz.json").read_text())
    assert code == 0 and rep["crashes"] == 0
    assert rep["stopped_by"] == "seconds" and 0 < rep["messages"] < 1_000_000_000
    assert 3.0 <= rep["attack_s"] < 60.0  # stopped at the budget, not by the messages
    assert rep["messages_per_s"] == pytest.approx(rep["messages"] / rep["attack_s"])
    # every kind of frame is attacked, most on connections held for many mutations
    assert {"Upstream", "Ping", "Hello"} <= set(rep["by_frame"]), rep["by_frame"]
    assert sum(rep["by_frame"].values()) == rep["messages"]
    assert rep["mutations_per_connection"]["max"] > 10, rep["mutations_per_connection"]
