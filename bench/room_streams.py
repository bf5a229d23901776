"""Downstream bytes of snapshot streams, seen from each viewer: `python -m
pliant.bench.room_streams --out out/wire`.

Two streams of 16 avatars at 60 Hz, every body moving:
- `lively`: the protocol's reference dancers (`bandwidth.lively_dancers`, 6 x 6 m);
- `crowd`: the server benchmark's crowd (`server_workload`: PLIANT dancers sweeping
  their arms on a 0.5 m grid, touching), simulated by the real MainSimulation.

For each, the bytes per avatar and second (frame fields shared) for a spectator (full
steps for all) and averaged over the 16 players as viewers (`snapshot_interest`), with
the errors a viewer gets. `--save`/`--load` keep the streams in an .npz, so that the
code of another commit can be measured on the same streams (`measure` falls back to
full steps where that code has no viewers).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.shared.protocol.bandwidth import lively_dancers, measure_snapshots

Array = npt.NDArray[np.float64]
AVATARS = 16
RATE = 60.0  # [Hz]


def crowd(seconds: float = 2.0) -> tuple[Array, Array]:
    """(T, A, nb, 3) and (T, A, nb, 4) of the crowd of 16, one snapshot every 1/60 s."""
    from pliant.bench.server_workload import build_room, layout, prepare, send
    from pliant.server.snapshot import build_snapshot
    from pliant.shared.avatar import TIMESTEP, build_avatar

    avatar = build_avatar()
    steps = round(seconds / TIMESTEP) + 200
    w = prepare(avatar, steps)
    slots = layout(w, "crowd", AVATARS)
    sim = build_room(slots, w.scripts, w.h)
    pos, quat = [], []
    next_t = 0.0
    for k in range(steps):
        send(sim, slots, w.scripts, k)
        sim.step()
        if k >= 200 and sim.data.time >= next_t:  # after the settling
            snap = build_snapshot(sim, [], [])
            pos.append([b.positions for b in snap.bodies])
            quat.append([b.quaternions for b in snap.bodies])
            next_t = sim.data.time + 1.0 / RATE
    return np.array(pos), np.array(quat)


def measure(pos: Array, quat: Array) -> dict[str, Any]:
    n = pos.shape[1]
    full = measure_snapshots(pos, quat, rate=RATE)
    out: dict[str, Any] = {
        "spectator_kBps_per_avatar": full.bytes_per_s / n / 1e3,
        "spectator_max_position_error_mm": 1e3 * full.max_error["positions"],
        "spectator_max_angle_error_mrad": 1e3 * full.max_error["angle"],
    }
    try:
        seen = [measure_snapshots(pos, quat, rate=RATE, viewer=v) for v in range(n)]
    except TypeError:  # code without viewers
        return out
    out.update(
        {
            "player_kBps_per_avatar": float(np.mean([r.bytes_per_s for r in seen])) / n / 1e3,
            "player_max_position_error_mm": 1e3 * max(r.max_error["positions"] for r in seen),
            "player_max_angle_error_mrad": 1e3 * max(r.max_error["angle"] for r in seen),
            "player_seen_error_mrad_rms": 1e3
            * float(np.sqrt(np.mean([r.rms_error["seen_angle"] ** 2 for r in seen]))),
            "player_seen_error_mrad_max": 1e3 * max(r.max_error["seen_angle"] for r in seen),
        }
    )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/wire"))
    ap.add_argument("--save", type=Path, help="write the streams to this .npz")
    ap.add_argument("--load", type=Path, help="measure the streams of this .npz")
    args = ap.parse_args(argv)
    if args.load:
        data = np.load(args.load)
        streams = {k: (data[f"{k}_pos"], data[f"{k}_quat"]) for k in ("lively", "crowd")}
    else:
        streams = {"lively": lively_dancers(AVATARS), "crowd": crowd()}
    args.out.mkdir(parents=True, exist_ok=True)
    if args.save:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        arrays = {
            f"{k}_{part}": v
            for k, s in streams.items()
            for part, v in zip(("pos", "quat"), s, strict=True)
        }
        np.savez_compressed(args.save, **arrays)
    report = {name: measure(*s) for name, s in streams.items()}
    (args.out / "streams.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
