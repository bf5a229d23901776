"""`pliant bench tables --out out`: the README's tables, from the benchmarks' JSON files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def _f(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "never"
    if isinstance(v, float):
        return format(v, fmt)
    return str(v)


def tracking(d: dict[str, Any]) -> str:
    rows = [
        "| method | lag [ms] | overshoot [deg] | settle [s] | RMS [deg] |",
        "|---|---|---|---|---|",
    ]
    for m, r in d["methods"].items():
        rows.append(
            f"| {m} | {_f(r['lag_ms'], '.0f')} | {_f(r['overshoot_deg'], '.2f')} "
            f"| {_f(r['settle_s'], '.3f')} | {_f(r['rms_deg'], '.2f')} |"
        )
    return "\n".join(rows)


def contact(d: dict[str, Any]) -> str:
    methods = list(next(iter(d["situations"].values())))
    head = "| situation | " + " | ".join(f"{m} pen / defl [mm], rec [s]" for m in methods) + " |"
    rows = [head, "|---|" + "---|" * len(methods)]
    for name, res in d["situations"].items():
        cells = []
        for m in methods:
            r = res[m]
            cells.append(
                f"{_f(r['max_penetration_mm'], '.1f')} / {_f(r['deflection_mm'], '.0f')}, "
                f"{_f(r['recovery_s'], '.2f')}"
            )
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def room(d: dict[str, Any]) -> str:
    b, lat = d["budgets"], d["latency_ms"]
    lines = [
        ("max penetration [mm]", _f(d["max_penetration_mm"], ".1f"), b["max_penetration_mm"]),
        ("fidelity [rad RMS]", _f(d["fidelity_rad_rms"], ".1e"), b["fidelity_rad_rms"]),
        (
            "latency p50 / p99 [ms]",
            f"{lat['p50']:.0f} / {lat['p99']:.0f}",
            f"p99 {b['latency_p99_ms']}",
        ),
        ("upstream [kB/s per client]", _f(d["up_kBps_per_client"], ".1f"), b["up_kBps_per_client"]),
        (
            "downstream [kB/s per avatar]",
            _f(d["down_kBps_per_avatar"], ".1f"),
            b["down_kBps_per_avatar"],
        ),
    ]
    rows = ["| figure | measured | budget |", "|---|---|---|"]
    rows += [f"| {name} | {value} | {budget} |" for name, value, budget in lines]
    if "server_join_ticks" in d:
        rt = "ran real-time" if d["server_physics_realtime"] else "ran with normal scheduling"
        rows.append(
            f"\nThe server's own figures in the same run (`server_*` in `room.json`): its "
            f"physics thread {rt}; over the {d['server_join_ticks']} ticks that ran during "
            f"the joins, the worst ended {d['server_join_lateness_max_steps']:.2f} steps past "
            f"the next tick's deadline (0: none did); {d['server_gc_pauses']} garbage "
            f"collections, the longest {d['server_gc_pause_longest_ms']:.1f} ms."
        )
    return "\n".join(rows)


def server(d: dict[str, Any]) -> str:
    rows = [
        "| scenario | avatars | us/step | real-time factor | paced lateness p99 [ms] "
        "| snapshot [us] |",
        "|---|---|---|---|---|---|",
    ]
    for r in d["runs"]:
        rows.append(
            f"| {r['scenario']} | {r['avatars']} | {r['us_per_step']:.0f} "
            f"| {r['realtime_factor']:.2f} | {r['lateness_ms']['p99']:.1f} "
            f"| {r.get('snapshot_us', float('nan')):.0f} |"
        )
    j = d["joins"]
    rows.append(
        f"\nDuring {j['joins']} joins and leaves in a room of {j['room_avatars']}, the worst "
        f"tick was {j['max_lateness_steps']:.2f} steps late, and "
        f"{j['ticks_late_over_one_step']} of {j['timed_ticks']} ticks more than one step late. "
        f"The same room alone, as long: worst {j['control_max_lateness_steps']:.2f} steps, "
        f"{j['control_ticks_late_over_one_step']} ticks more than one step late. "
        f"A loop on the same schedule doing nothing at all (the machine's floor): worst "
        f"{j['floor_max_lateness_steps']:.2f} steps, "
        f"{j['floor_ticks_late_over_one_step']} ticks more than one step late."
    )
    if "late_causes" in j:
        rows.append(
            "\nWhat came before each tick more than one step late (the joins; the room "
            f"alone): {_causes(j['late_causes'])}; {_causes(j['control_late_causes'])}. "
            f"The longest tick took {j['longest_tick_ms']:.1f} ms during the joins and "
            f"{j['control_longest_tick_ms']:.1f} ms alone; the median tick "
            f"{j['median_tick_ms']:.1f} ms."
        )
    rec = d.get("records")
    if rec is not None:
        rows.append(
            f"\nEach player's records cost the tick {rec['us_per_player']:.1f} us "
            f"({rec['players']} players in steady playout, the step aside)."
        )
    return "\n".join(rows)


def _causes(c: dict[str, int]) -> str:
    names = {
        "long_tick": "a tick that ran past the deadline",
        "late_wake": "a late wake-up",
        "catching_up": "a tick already late",
    }
    return ", ".join(f"{c[k]} {v}" for k, v in names.items())


TABLES = {"tracking": tracking, "contact": contact, "room": room, "server": server}


def tables(out: Path) -> dict[str, str]:
    result = {}
    for name, fn in TABLES.items():
        f = out / name / f"{name}.json"
        if f.is_file():
            result[name] = fn(json.loads(f.read_text()))
    return result
