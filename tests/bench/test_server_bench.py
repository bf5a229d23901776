"""`pliant bench server` on tiny inputs: the report's structure, finite positive figures.

Not a timed test: nothing here depends on how fast the machine is.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pliant.bench import server, server_joins, server_motions, server_steps, server_workload
from pliant.shared.avatar import AvatarModel


def _positive(x: Any) -> bool:
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("server")
    rep = server.run(
        out,
        quick=True,
        avatars=(1, 2),
        steps=120,
        join_events=2,
        join_room=2,
        join_hold_s=0.05,
        room_counts=(1, 2),
        room_avatars=2,
        room_seconds=0.2,
        slot_counts=(2,),
        slot_base=2,
    )
    return rep, out


def test_writes_the_json_it_returns_and_a_plot(report: tuple[dict[str, Any], Path]) -> None:
    rep, out = report
    assert json.loads((out / "server.json").read_text()) == json.loads(json.dumps(rep))
    assert (out / "server.png").stat().st_size > 1000


def test_rooms_side_by_side_on_threads_and_in_processes(
    report: tuple[dict[str, Any], Path],
) -> None:
    """The rooms-per-machine curve: every room ticked, each mode's ratio over its own one room."""
    rep, out = report
    curve = rep["rooms"]
    assert [(r["mode"], r["rooms"]) for r in curve] == [
        ("threads", 1),
        ("threads", 2),
        ("processes", 1),
        ("processes", 2),
    ]
    for r in curve:
        assert len(r["ticks"]) == r["rooms"] and all(t > 0 for t in r["ticks"])
        # each room ticked for at least `seconds` of wall time
        bound = r["avatars_per_room"] * sum(r["ticks"]) / r["seconds"]
        assert 0 < r["avatar_steps_per_s"] <= bound
        assert 0.0 < r["gil_fraction"] < 1.0
        assert 0.0 < r["mj_step_us"] < r["tick_us"]
        assert 0.0 < r["cores_used"] <= r["rooms"] * 1.05
        assert 1.0 <= r["bound"] <= r["rooms"]
    singles = [r for r in curve if r["rooms"] == 1]
    assert [r["throughput_ratio"] for r in singles] == [1.0, 1.0]
    two = {r["mode"]: r for r in curve if r["rooms"] == 2}
    for mode, r in two.items():
        one = next(s for s in singles if s["mode"] == mode)
        assert r["throughput_ratio"] == pytest.approx(
            r["avatar_steps_per_s"] / one["avatar_steps_per_s"]
        )
    assert (out / "server-rooms.png").stat().st_size > 1000


def test_empty_slots_asleep_beside_the_room_are_timed_against_todays(
    report: tuple[dict[str, Any], Path],
) -> None:
    p = report[0]["slots"]
    configs = {s["config"]: s for s in p["step"]}
    assert list(configs) == [
        "islands off, no slots (today)",
        "islands on, no slots",
        "islands on, 2 slots asleep",
    ]
    assert configs["islands off, no slots (today)"]["ratio_to_today"] == 1.0
    asleep = configs["islands on, 2 slots asleep"]
    assert asleep["trees"] == asleep["trees_awake"] + 2  # both empty slots asleep
    for s in p["step"]:
        assert _positive(s["tick_us"])
        lo, hi = s["ratio_range"]
        assert 0 < lo <= s["ratio_to_today"] <= hi


def test_one_run_per_scenario_and_room_size(report: tuple[dict[str, Any], Path]) -> None:
    rep, _ = report
    got = [(r["scenario"], r["avatars"]) for r in rep["runs"]]
    assert got == [("pairs", 1), ("pairs", 2), ("crowd", 1), ("crowd", 2)]


def test_timings_and_lateness_are_finite_and_positive(report: tuple[dict[str, Any], Path]) -> None:
    rep, _ = report
    for r in rep["runs"]:
        assert _positive(r["us_per_step"])
        assert _positive(r["snapshot_us"])
        assert _positive(r["realtime_factor"])
        assert r["realtime_factor"] == pytest.approx(r["timestep"] / (1e-6 * r["us_per_step"]))
        assert set(r["lateness_ms"]) == {"p50", "p99", "max"}
        late = r["lateness_ms"]
        assert all(_positive(late[k]) for k in ("p50", "p99", "max"))
        assert late["p50"] <= late["p99"] <= late["max"]
        assert r["resets"] == 0


def test_mujocos_timers_split_each_step(report: tuple[dict[str, Any], Path]) -> None:
    """step_parts_us: where a step goes (MuJoCo's own timers), within the timed step."""
    rep, _ = report
    for r in rep["runs"]:
        parts = r["step_parts_us"]
        assert parts["step"] > 0
        assert parts["step"] <= r["us_per_step"]  # mj_step is part of MainSimulation.step
        inner = sum(v for k, v in parts.items() if k != "step")
        assert all(v >= 0 for v in parts.values())
        assert inner <= parts["step"] * 1.05  # the parts do not overlap
        assert r["solver_iterations_mean"] >= 0


def test_joins_report_the_worst_lateness_in_steps(report: tuple[dict[str, Any], Path]) -> None:
    rep, _ = report
    j = rep["joins"]
    assert _positive(j["max_lateness_steps"])
    assert j["joins"] == j["leaves"] == 2
    assert j["resets"] == 0
    # the same room alone, as long, is the machine's own lateness to compare with
    assert _positive(j["control_max_lateness_steps"])
    for key in (
        "ticks_late_over_one_step",
        "control_ticks_late_over_one_step",
        "floor_ticks_late_over_one_step",
    ):
        assert 0 <= j[key] <= j["timed_ticks"]
    # each tick over one step late has a cause (the first timed tick has no tick before it)
    for prefix in ("", "control_"):
        causes = j[prefix + "late_causes"]
        assert set(causes) == {"catching_up", "long_tick", "late_wake"}
        late = j[prefix + "ticks_late_over_one_step"]
        assert late - 1 <= sum(causes.values()) <= late
        assert j[prefix + "longest_tick_ms"] > 0.0
    assert 0.0 < j["median_tick_ms"] <= j["longest_tick_ms"]
    # and a loop doing nothing on that schedule, the machine's floor
    floor = j["floor_lateness_ms"]
    assert 0 <= floor["p50"] <= floor["p99"] <= floor["max"]
    assert j["floor_max_lateness_steps"] == pytest.approx(floor["max"] / 1e3 / rep["timestep"])
    assert j["timed_ticks"] > 0


def test_joins_into_slots_compile_no_room_and_are_timed_as_todays(
    report: tuple[dict[str, Any], Path],
) -> None:
    rep, _ = report
    today, slots = rep["joins"], rep["joins_slots"]
    assert today["avatar_slots"] == 0 and today["recompiles"] == 4  # 2 joins, 2 leaves
    assert slots["avatar_slots"] == 3 and slots["recompiles"] == 0  # all written in place
    for j in (today, slots):
        assert j["joins"] == j["leaves"] == 2 and j["resets"] == 0
        assert 0 < j["join_tick_us"]["mean"] <= j["join_tick_us"]["max"]
        assert j["join_tick_us"]["max"] == pytest.approx(1e3 * j["swap_ms"]["max"])
        # the swap tick's step and after_tick hooks, each beside its median away from swaps
        for key in ("swap_step_us", "swap_after_tick_us"):
            part = j[key]
            assert 0 < part["mean"] <= part["max"] and part["median_away_from_swaps"] > 0
        assert 0 <= j["ticks_late_over_one_step_near_swaps"] <= j["ticks_late_over_one_step"]


def test_the_record_path_is_timed_in_steady_playout(
    report: tuple[dict[str, Any], Path],
) -> None:
    rec = report[0]["records"]
    assert rec["playing"] == rec["players"] > 0  # every jitter buffer was playing
    assert _positive(rec["us_per_player"])
    assert rec["us_per_tick"] == pytest.approx(rec["us_per_player"] * rec["players"])


def test_the_paced_runs_and_the_floor_tick_through_the_rooms_ticker() -> None:
    calls: list[int] = []
    ticks = server_steps.paced(lambda: calls.append(1), 20, 0.002)
    assert len(calls) == len(ticks) == 20
    assert [t.index for t in ticks] == list(range(20))
    late = server_joins.floor(20, 0.002)
    assert late.shape == (20,) and np.all(np.isfinite(late))


def test_pairs_touch_within_but_never_across_pairs(avatar: AvatarModel) -> None:
    w = server_workload.prepare(avatar, 50)
    slots = server_workload.pairs_layout(avatar, 8, w.kinds, w.h)
    ids = [s.entry.player_id for s in slots]
    assert ids == list(range(1, 9))
    assert [s.script for s in slots[::2]] == list(server_motions.PAIR_SITUATIONS)
    assert all(s.script == "stance" for s in slots[1::2])
    sim = server_workload.build_room(slots, w.scripts, w.h)
    groups = {i: (i - 1) // 2 for i in ids}
    t = server_steps.run_ticks(sim, slots, w.scripts, 30, groups=groups)
    assert t.cross == 0
    assert np.all(np.isfinite(t.step_s)) and np.all(t.step_s > 0)


def test_scripts_loop_past_their_end() -> None:
    z = np.zeros((10, 1))
    sc = server_motions.Script("x", z, z, z, np.zeros(1), 1.0, 0.0, period=4)
    assert [sc.index(k) for k in (0, 9, 10, 13, 14)] == [0, 9, 6, 9, 6]


def test_a_late_tick_is_put_down_to_the_tick_before_it() -> None:
    h = 0.002
    late = np.array([0.0, 0.0, 0.0025, 0.001, 0.0, 0.003, 0.0045, 0.0])
    work = np.array([0.001, 0.0035, 0.001, 0.001, 0.0005, 0.001, 0.001, 0.001])
    # tick 2: tick 1 ran 3.5 ms, past tick 2's deadline; tick 5: tick 4 ended in time
    # and slept; tick 6: tick 5 was late already
    assert server_joins.late_causes(late, work, h) == {
        "catching_up": 1,
        "long_tick": 1,
        "late_wake": 1,
    }
    # a late first tick has nothing before it
    assert server_joins.late_causes(np.array([0.005]), np.array([0.001]), h) == {
        "catching_up": 0,
        "long_tick": 0,
        "late_wake": 0,
    }


def test_a_bench_client_sends_what_the_simulation_would_be_handed(avatar: AvatarModel) -> None:
    wl = server_workload
    w = wl.prepare(avatar, 50)
    slot = wl.Slot(wl.pairs_layout(avatar, 2, w.kinds, w.h)[0].entry, "hug", delay=3)
    msg = wl.upstream(slot, w.scripts, 0)
    assert msg.first_step == 0 and msg.n == wl.BATCH
    stance, hug = w.scripts["stance"], w.scripts["hug"]
    # steps 0..2 hold the stance; from step 3 on, the hug from its start (as `send`)
    np.testing.assert_array_equal(msg.targets[:3], stance.target[:3])
    np.testing.assert_array_equal(msg.targets[3:], hug.target[: server_workload.BATCH - 3])
    assert msg.torques is not None
    np.testing.assert_array_equal(msg.torques[3], hug.torque[0])
    assert msg.k_stiff.tolist() == [stance.k_stiff] * 3 + [hug.k_stiff] * (
        server_workload.BATCH - 3
    )
