"""What a receiver shows of the others now that they come every other snapshot: `python -m
pliant.bench.snapshot_playback --out out/playback` (JSON and a plot).

The lively dancers (`bandwidth.lively_dancers`, 16 of them) are made at 240 Hz, so that
their true motion is known between snapshots; every 4th sample is a 60 Hz snapshot of
the room, sent through the hub's own per-viewer rule (`hub.encode_views`: a player's own
avatar every snapshot at full steps, the others every other one and at least
`snapshot_interest.OTHERS` coarse) and decoded by a real client connection. The
receiver plays the stream as the page and the desktop viewer do (`client.playback`), and
each avatar's bodies are compared with the true motion at every 240 Hz instant:

- `before`: every avatar in every snapshot at full steps (the former stream), played
  as the page did, on straight lines between snapshots (`before_curve`: on the curve);
- `interpolated`: the stream now, each avatar between the two snapshots that carried it
  on the playback's curve, `delay` behind the newest (the page's 100 ms; the curve needs
  two carrying intervals, 67 ms); `linear`: on straight lines (needs one);
- `extrapolated`: the stream now, no delay: each avatar carried on linearly from its last
  two samples (the alternative not taken);
- `held`: the stream now, shown at each snapshot's arrival as the page did before this
  change (an absent avatar keeps its last pose).

Errors: position of every body [mm] and rotation [deg], max and RMS over the bodies and
instants of the other avatars (a spectator: all); `vs_before` the same between
`interpolated` and `before`, the loss against 60 Hz full detail.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.bench.server_snapshots import open_pair
from pliant.client.playback import Playback, Pose, interpolate
from pliant.server.hub import Seen, Viewer, encode_views
from pliant.shared.protocol import AvatarBodies, PlayerId, Snapshot
from pliant.shared.protocol.bandwidth import lively_dancers

Array = npt.NDArray[np.float64]
RATE = 60.0  # [Hz] snapshots
FINE = 4  # true samples per snapshot interval (240 Hz)
DELAY_S = 0.1  # the page's default playback delay
WARMUP = 12  # snapshots before the comparison (histories filled, DELAY_S passed)


def received(pos: Array, quat: Array, player: int | None, before: bool = False) -> list[Snapshot]:
    """The 60 Hz snapshots one viewer decodes of the 240 Hz stream: `player` the avatar
    whose eyes it has (None: a spectator); `before`: every avatar in every snapshot at
    full steps, as the server sent them before snapshot_rate."""
    client, server = open_pair()
    seen = Seen()
    out: list[Snapshot] = []
    for i in range(0, pos.shape[0], FINE):
        n = i // FINE
        bodies = [AvatarBodies(PlayerId(a + 1), pos[i, a], quat[i, a]) for a in range(pos.shape[1])]
        snap = Snapshot(n, n / RATE, bodies)
        if before:
            server.send(dataclasses.replace(snap, full=n == 0))
        else:
            pid = None if player is None else player + 1
            (seen,) = encode_views(snap, [Viewer(server, pid, n == 0, seen)], n)
        for frame in server.data_to_send():
            client.receive_data(frame)
        for msg in client.events_received():
            assert isinstance(msg, Snapshot)
            out.append(msg)
    return out


Show = Callable[[Playback, float], dict[int, Pose]]


def shown(
    snaps: list[Snapshot], times: Array, show: Show, curve: bool = True
) -> dict[int, list[Pose]]:
    """Per player, its pose at each of `times` [s] (ascending), each snapshot pushed once
    its own time has come; `curve`: Playback's curve, else its straight line."""
    play = Playback(curve=curve)
    out: dict[int, list[Pose]] = {}
    k = 0
    for t in times:
        while k < len(snaps) and snaps[k].server_time <= t + 1e-9:
            play.push(snaps[k])
            k += 1
        for pid, pose in show(play, float(t)).items():
            out.setdefault(pid, []).append(pose)
    return out


def interpolated(play: Playback, t: float) -> dict[int, Pose]:
    return play.sample(t - DELAY_S)


def held(play: Playback, t: float) -> dict[int, Pose]:
    return {pid: track.samples[-1][1] for pid, track in play.tracks.items()}


def extrapolated(play: Playback, t: float) -> dict[int, Pose]:
    out: dict[int, Pose] = {}
    for pid, track in play.tracks.items():
        s = track.samples
        if len(s) < 2:
            out[pid] = s[-1][1]
            continue
        (ta, a), (tb, b) = s[-2], s[-1]
        out[pid] = interpolate(a, b, (t - ta) / (tb - ta))
    return out


def errors(
    a: dict[int, list[Pose]], b: dict[int, list[Pose]], skip: int | None
) -> dict[str, float]:
    """Max and RMS position [mm] and angle [deg] errors of a against b over the players
    (but `skip`, the viewer's own) and the instants both have."""
    dp: list[Array] = []
    da: list[Array] = []
    for pid, poses in a.items():
        if pid == skip:
            continue
        for (pa, qa), (pb, qb) in zip(poses, b[pid], strict=True):
            dp.append(np.linalg.norm(pa - pb, axis=1))
            dot = (
                np.abs((qa * qb).sum(axis=1))
                / np.linalg.norm(qa, axis=1)
                / np.linalg.norm(qb, axis=1)
            )
            da.append(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))
    p, q = 1e3 * np.concatenate(dp), np.degrees(np.concatenate(da))
    return {
        "position_mm_max": float(p.max()),
        "position_mm_rms": float(np.sqrt(np.mean(p**2))),
        "angle_deg_max": float(q.max()),
        "angle_deg_rms": float(np.sqrt(np.mean(q**2))),
    }


def measure(avatars: int = 16, seconds: float = 2.0) -> dict[str, Any]:
    pos, quat = lively_dancers(avatars, seconds, rate=RATE * FINE)
    start = WARMUP * FINE
    times = np.arange(start, pos.shape[0]) / (RATE * FINE)
    truth = {
        a + 1: [(pos[i, a], quat[i, a]) for i in range(start, pos.shape[0])] for a in range(avatars)
    }
    lag = round(DELAY_S * RATE * FINE)
    delayed = {  # the truth DELAY_S earlier: what an interpolating receiver means to show
        a + 1: [(pos[i - lag, a], quat[i - lag, a]) for i in range(start, pos.shape[0])]
        for a in range(avatars)
    }
    report: dict[str, Any] = {"avatars": avatars, "seconds": seconds, "delay_s": DELAY_S}
    old_snaps = received(pos, quat, None, before=True)
    old = shown(old_snaps, times, interpolated, curve=False)  # the page before
    old_curve = shown(old_snaps, times, interpolated)
    for name, player in (("spectator", None), ("player", 0)):
        snaps = received(pos, quat, player)
        skip = None if player is None else player + 1
        new = shown(snaps, times, interpolated)
        report[name] = {
            "before": errors(old, delayed, skip),
            "before_curve": errors(old_curve, delayed, skip),
            "interpolated": errors(new, delayed, skip),
            "linear": errors(shown(snaps, times, interpolated, curve=False), delayed, skip),
            "vs_before": errors(new, old, skip),
            "extrapolated": errors(shown(snaps, times, extrapolated), truth, skip),
            "held": errors(shown(snaps, times, held), truth, skip),
        }
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/playback"))
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args(argv)
    report = measure(seconds=args.seconds)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "playback.json").write_text(json.dumps(report, indent=2))
    _plot(args.out / "playback.png", report)
    print(json.dumps(report, indent=2))
    return 0


def _plot(path: Path, report: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ways = ("before", "interpolated", "linear", "extrapolated", "held")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, (unit, label) in zip(
        axes, (("position_mm", "position [mm]"), ("angle_deg", "angle [deg]")), strict=True
    ):
        x = np.arange(len(ways))
        for k, viewer in enumerate(("spectator", "player")):
            r = report[viewer]
            ax.bar(
                x + 0.2 * (2 * k - 1),
                [r[w][f"{unit}_rms"] for w in ways],
                0.4,
                label=f"{viewer} RMS",
            )
            ax.scatter(
                x + 0.2 * (2 * k - 1),
                [r[w][f"{unit}_max"] for w in ways],
                marker="_",
                s=200,
                color="k",
            )
        ax.set_xticks(x, ways)
        ax.set_ylabel(f"error {label} (bars RMS, dashes max)")
        ax.set_yscale("log")
    axes[0].legend()
    fig.suptitle("16 lively dancers: the others as a receiver shows them, against the true motion")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
