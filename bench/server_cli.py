"""`pliant bench server`: the main simulation's step cost with N PLIANT avatars."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pliant.shared.errors import ConfigError


def register(bench_subparsers: Any) -> None:
    """Add the `server` benchmark to `pliant bench`."""
    p = bench_subparsers.add_parser(
        "server", help="main-simulation step cost and real-time lateness with N avatars"
    )
    p.add_argument("--out", type=Path, default=Path("out/server"))
    p.add_argument("--quick", action="store_true", help="N = 1, 4, 8 and fewer steps (a smoke run)")
    p.add_argument("--avatars", type=int, nargs="*", default=None, help="room sizes, e.g. 1 16 32")
    p.add_argument("--steps", type=int, default=None, help="timed ticks per run")
    p.add_argument(
        "--scenarios", nargs="*", default=None, choices=("pairs", "crowd"), help="subset"
    )
    p.add_argument("--timestep", type=float, default=None, help="physics step [s] (default 2 ms)")
    p.add_argument("--joins", type=int, default=None, help="join/leave cycles (0: skip)")
    p.add_argument(
        "--rooms",
        type=int,
        nargs="*",
        default=None,
        help="rooms side by side for the rooms-per-machine curve, e.g. 1 2 3 4 (none: skip)",
    )
    p.add_argument("--room-seconds", type=float, default=None, help="[s] per rooms measurement")
    p.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    from pliant.bench.server import JOIN_EVENTS, SCENARIOS, run
    from pliant.shared.avatar import TIMESTEP

    if args.avatars is not None and any(n < 1 or n > 64 for n in args.avatars):
        raise ConfigError("--avatars must be between 1 and 64")
    if args.steps is not None and args.steps < 10:
        raise ConfigError("--steps must be at least 10")
    if args.rooms is not None and any(k < 1 or k > 16 for k in args.rooms):
        raise ConfigError("--rooms must be between 1 and 16")
    if args.room_seconds is not None and not 0.1 <= args.room_seconds <= 60:
        raise ConfigError("--room-seconds must be between 0.1 and 60")
    report = run(
        args.out,
        quick=args.quick,
        avatars=args.avatars,
        steps=args.steps,
        scenarios=args.scenarios or SCENARIOS,
        timestep=args.timestep or TIMESTEP,
        join_events=JOIN_EVENTS if args.joins is None else args.joins,
        room_counts=args.rooms,
        room_seconds=args.room_seconds,
        log=print,
    )
    print()
    print(
        f"{'scenario':<9}{'avatars':>8}{'us/step':>10}{'RTF':>7}{'tick us':>9}"
        f"{'late p50':>10}{'p99':>8}{'max [ms]':>10}{'contacts':>10}{'resets':>8}"
    )
    for r in report["runs"]:
        late = r["lateness_ms"]
        print(
            f"{r['scenario']:<9}{r['avatars']:>8}{r['us_per_step']:>10.0f}"
            f"{r['realtime_factor']:>7.2f}{r['tick_us_per_step']:>9.0f}"
            f"{late['p50']:>10.2f}{late['p99']:>8.2f}{late['max']:>10.2f}"
            f"{r['contacts_mean']:>10.1f}{r['resets']:>8}"
        )
    for key, what in (("joins", "recompiled"), ("joins_slots", "into slots")):
        j = report[key]
        if j is None:
            continue
        print(
            f"\njoins ({what}): {j['joins']} joins and leaves in a room of "
            f"{j['room_avatars']}: worst tick "
            f"{j['max_lateness_steps']:.2f} steps late ({j['lateness_ms']['max']:.2f} ms); "
            f"a join {j['join_ms']['max']:.0f} ms at most, on the tick thread "
            f"{j['join_tick_us']['mean']:.0f} us mean, {j['join_tick_us']['max']:.0f} us max"
            f"\n       ticks over one step late: {j['ticks_late_over_one_step']} of "
            f"{j['timed_ticks']}; the room alone, as long: "
            f"{j['control_ticks_late_over_one_step']}, worst "
            f"{j['control_max_lateness_steps']:.2f} steps"
            f"\n       why (the tick before): {_causes(j['late_causes'])}; the room alone: "
            f"{_causes(j['control_late_causes'])}; longest tick {j['longest_tick_ms']:.1f} ms "
            f"(alone {j['control_longest_tick_ms']:.1f} ms)"
            f"\n       a loop doing nothing on the same schedule: "
            f"{j['floor_ticks_late_over_one_step']}, worst "
            f"{j['floor_max_lateness_steps']:.2f} steps"
        )
    for r in report["rooms"] or []:
        print(
            f"rooms: {r['rooms']} on {r['mode']:<9} {r['throughput_ratio']:.2f}x one room's "
            f"avatar-steps/s, {r['cores_used']:.2f} cores used, GIL share of a tick "
            f"{r['gil_fraction']:.2f} (bound {r['bound']:.2f}x)"
        )
    rec = report["records"]
    print(
        f"\nrecords: {rec['us_per_player']:.1f} us per player per tick "
        f"({rec['players']} players, {rec['us_per_tick']:.0f} us a tick)"
    )
    print(f"\nwrote {args.out / 'server.json'} and {args.out / 'server.png'}")
    return 0


def _causes(c: dict[str, int]) -> str:
    return ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in c.items())
