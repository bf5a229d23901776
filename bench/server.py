"""`pliant bench server`: how fast a room's main simulation runs with N PLIANT avatars.

What is timed is the room's tick without the network: `set_command` for
every avatar (what the room's record path does with the latest records) and
`MainSimulation.step` (command application, divergence checks, `mj_step`).
The per-avatar tracking simulations run on the clients in the real system:
here each distinct motion is run once through a PLIANT `MethodDriver`
before timing (`tracking_us_per_step` is that cost, per avatar and step)
and the avatars replay these recordings (`server_motions`).

The parts, each a module:
- `server_motions`, `server_workload`: the recorded motions; the `pairs` and
  `crowd` rooms of N = 1, 4, 8, 16, 32 avatars, and what their clients send;
- `server_steps` (JSON "runs"): `us_per_step` and `realtime_factor` (=
  timestep / step wall time) of MainSimulation.step, mean over `STEPS`
  unpaced ticks after a warm-up; `tick_us_per_step` adds the set_command
  calls; `lateness_ms` {p50, p99, max} of the same ticks run again paced in
  real time by the room's own `Ticker` (lateness = tick start - deadline);
  and "records", the tick's record path alone per player;
- `server_joins` (JSON "joins"): joins and leaves in a running `Room`, the
  room alone as long, and the floor (the Ticker with no work);
- this module: the whole run, the report (server.json) and its plot
  (server.png: realtime factor vs avatars, 1x and 2x lines).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mujoco

from pliant.bench.server_joins import JOIN_EVENTS, JOIN_HOLD_S, JOIN_ROOM, joins
from pliant.bench.server_rooms import MODES, ROOM_AVATARS, ROOM_COUNTS, ROOM_SECONDS, rooms
from pliant.bench.server_slots import SLOT_BASE, SLOT_COUNTS, slots
from pliant.bench.server_steps import measure, record_path
from pliant.bench.server_workload import prepare
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, build_avatar
from pliant.shared.room.scene import Scene

__all__ = [
    "AVATARS",
    "JOIN_EVENTS",
    "QUICK_AVATARS",
    "ROOM_COUNTS",
    "SCENARIOS",
    "plot",
    "plot_rooms",
    "run",
]

AVATARS = (1, 4, 8, 16, 32)
QUICK_AVATARS = (1, 4, 8)
SCENARIOS = ("pairs", "crowd")
STEPS = 2000  # timed ticks per run (4 s of simulated time at 2 ms)
QUICK_STEPS = 300
QUICK_ROOM_COUNTS = (1, 2)
QUICK_ROOM_SECONDS = 0.5


def solver_settings(model: mujoco.MjModel) -> dict[str, Any]:
    """The model options that decide the step's cost (for the report)."""
    o = model.opt
    return {
        "integrator": mujoco.mjtIntegrator(o.integrator).name,
        "solver": mujoco.mjtSolver(o.solver).name,
        "cone": mujoco.mjtCone(o.cone).name,
        "iterations": int(o.iterations),
        "tolerance": float(o.tolerance),
        "ls_iterations": int(o.ls_iterations),
        "noslip_iterations": int(o.noslip_iterations),
        "disableflags": int(o.disableflags),
        "enableflags": int(o.enableflags),
    }


def run(
    out_dir: Path,
    quick: bool = False,
    avatars: Sequence[int] | None = None,
    steps: int | None = None,
    scenarios: Sequence[str] = SCENARIOS,
    timestep: float = TIMESTEP,
    join_events: int = JOIN_EVENTS,
    join_room: int = JOIN_ROOM,
    join_hold_s: float = JOIN_HOLD_S,
    room_counts: Sequence[int] | None = None,
    room_avatars: int = ROOM_AVATARS,
    room_seconds: float | None = None,
    room_modes: Sequence[str] = MODES,
    slot_counts: Sequence[int] = SLOT_COUNTS,
    slot_base: int = SLOT_BASE,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The whole benchmark; writes out_dir/server.json, out_dir/server.png and (with
    rooms) out_dir/server-rooms.png.

    quick: N = 1, 4, 8 and QUICK_STEPS ticks (unless avatars / steps say otherwise).
    join_events: join/leave cycles of the joins test (0 skips it; "joins" is then null).
    room_counts: rooms side by side of the rooms-per-machine curve (`server_rooms`; ()
        skips it: "rooms" is then null), each of `pairs` room_avatars, for room_seconds.
    slot_counts: empty slots beside `slot_base` avatars, for what they cost the step
        (`server_slots`; () skips it: "slots" is then null).
    """
    ns = tuple(avatars) if avatars else (QUICK_AVATARS if quick else AVATARS)
    steps = steps or (QUICK_STEPS if quick else STEPS)
    t0 = time.perf_counter()
    w = prepare(build_avatar(), steps, timestep)
    if log is not None:
        log(f"recorded the clients' commands in {time.perf_counter() - t0:.1f} s")
    runs = []
    for scenario in scenarios:
        for n in ns:
            r = measure(w, scenario, n, steps)
            runs.append(r)
            if log is not None:
                log(
                    f"{scenario:<6} {n:>3} avatars: step {r['us_per_step']:6.0f} us "
                    f"({r['realtime_factor']:5.2f}x), tick {r['tick_us_per_step']:6.0f} us, "
                    f"late p99 {r['lateness_ms']['p99']:.2f} ms"
                )
    join = join_slots = None
    if join_events > 0:
        join = joins(w, base=join_room, events=join_events, hold_s=join_hold_s)
        # the same with the room compiled once with a slot for everyone (written in place)
        join_slots = joins(
            w, base=join_room, events=join_events, hold_s=join_hold_s, avatar_slots=join_room + 1
        )
    counts = (
        tuple(room_counts)
        if room_counts is not None
        else (QUICK_ROOM_COUNTS if quick else ROOM_COUNTS)
    )
    curve = None
    if counts:
        secs = room_seconds or (QUICK_ROOM_SECONDS if quick else ROOM_SECONDS)
        curve = rooms(w, counts, room_avatars, secs, room_modes)
        if log is not None:
            for r in curve:
                log(
                    f"rooms {r['mode']:<9} {r['rooms']}: {r['avatar_steps_per_s']:7.0f} "
                    f"avatar-steps/s ({r['throughput_ratio']:.2f}x one room's), "
                    f"{r['cores_used']:.2f} cores used"
                )
    proto = None
    if slot_counts:
        proto = slots(w, slot_base, slot_counts, *((50, 2) if quick else ()))
        if log is not None:
            for c in proto["step"]:
                log(
                    f"slots: {c['config']:<32} tick {c['tick_us']:6.0f} us "
                    f"({c['ratio_to_today']:.2f}x today's)"
                )
    records = record_path(w.avatar)
    report: dict[str, Any] = {
        "runs": runs,
        "joins": join,
        "joins_slots": join_slots,
        "rooms": curve,
        "slots": proto,
        "records": records,
        "timestep": w.h,
        "tracking_us_per_step": w.tracking_us_per_step(),
        "settings": solver_settings(MainSimulation(Scene("bench"), w.h).model),
        "cpus": _cpus(),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "server.json").write_text(json.dumps(report, indent=2))
    plot(out_dir / "server.png", runs)
    if curve:
        plot_rooms(out_dir / "server-rooms.png", curve)
    return report


def _cpus() -> int:

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def plot(path: Path, runs: Sequence[dict[str, Any]]) -> None:
    """Realtime factor vs avatars per scenario (step solid, whole tick dashed), 1x and 2x lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for i, scenario in enumerate(dict.fromkeys(r["scenario"] for r in runs)):
        rs = sorted((r for r in runs if r["scenario"] == scenario), key=lambda r: r["avatars"])
        ns = [r["avatars"] for r in rs]
        colour = f"C{i}"
        ax.plot(ns, [r["realtime_factor"] for r in rs], "o-", color=colour, label=scenario)
        if all("tick_realtime_factor" in r for r in rs):
            ax.plot(
                ns,
                [r["tick_realtime_factor"] for r in rs],
                "--",
                color=colour,
                lw=1,
                alpha=0.7,
                label=f"{scenario}, with set_command",
            )
    ax.axhline(1.0, color="k", lw=1, label="1x real time")
    ax.axhline(2.0, color="0.4", lw=1, ls=":", label="2x real time")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    sizes = sorted({r["avatars"] for r in runs})
    ax.set_xticks(sizes, [str(n) for n in sizes])
    ax.set_xlabel("avatars in the room")
    ax.set_ylabel("realtime factor (timestep / step time)")
    h = runs[0].get("timestep", TIMESTEP) if runs else TIMESTEP
    ax.set_title(f"Main simulation step, PLIANT, {1e3 * h:g} ms step, {_cpus()} CPUs")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_rooms(path: Path, curve: Sequence[dict[str, Any]]) -> None:
    """The rooms-per-machine curve: throughput over one room's vs rooms, per mode, with
    the cores' line (min(rooms, CPUs))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for i, mode in enumerate(dict.fromkeys(r["mode"] for r in curve)):
        rs = sorted((r for r in curve if r["mode"] == mode), key=lambda r: r["rooms"])
        label = "rooms on threads of one process" if mode == "threads" else f"rooms in {mode}"
        ax.plot(
            [r["rooms"] for r in rs],
            [r["throughput_ratio"] for r in rs],
            "o-",
            color=f"C{i}",
            label=label,
        )
    ks = sorted({r["rooms"] for r in curve})
    ax.plot(ks, [min(k, _cpus()) for k in ks], ":", color="k", lw=1, label="one core per room")
    ax.set_xticks(ks, [str(k) for k in ks])
    ax.set_xlabel(f"rooms of {curve[0]['avatars_per_room']} avatars (pairs) at once")
    ax.set_ylabel("avatar-steps per second / one room's")
    ax.set_title(f"Rooms over cores, {_cpus()} CPUs")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
