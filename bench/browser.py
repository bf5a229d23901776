"""`pliant bench browser`: the performer page's physics and frame budget in headless Chromium.

A real `pliant server` process serves the built page (`/static/bench.html`, web/src/bench.js),
which runs the page's own modules in Debian's Chromium:

- wasm_tracker_rtf: simulated over wall time of the page's tracking simulation (tracking
  step and inverse dynamics) for one avatar at 2 ms, after a warm-up, in the page's
  tracking worker (web/src/performer_worker.js), where the page runs it (target >= 3);
  `wasm_tracker_rtf_main_thread` the same on the page's main thread;
- torque_max_abs_diff [N m]: the page's torques against the Python PliantTracker's on the
  same targets, over the first `torque_steps` steps (<= 1e-6);
- fidelity_rad_rms: the room's main simulation (server/simulation.py), driven by the
  page's records, against the page's tracking simulation, over `seconds` with a bot standing
  1.5 m beside it, out of reach (hinge DoFs, <= 2e-3);
- frame_script_ms_p95: the page's own main-thread script per performer frame with 32
  avatars drawn (<= 6, a 90 Hz headset frame's JS share): the device sample sent to the
  worker, the snapshots' interpolation and the scene's update for the 32 avatars; the IK,
  tracker steps and Upstream encoding run in the worker, as the page has them. It leaves
  out one call, three.js's `renderer.render`, which is named apart:
  `frame_render_ms_p95`, the render call (three.js's own culling and state setting, and
  WebGL through swiftshader, software GL in headless Chromium here, whose draw calls run
  on the CPU inside that call: on a headset its GPU does that part), and
  `frame_total_ms_p95`, the whole frame, both; `render_share` the
  render call's share of the frames' total. `frame_script_ms_p95_main_thread` and
  `frame_total_ms_p95_main_thread`: the same with the IK and tracker on the main thread
  (the page before the worker), interleaved with the worker runs;
- upstream_kB_s: what the performer's Upstream frames cost, per second of wall time.

The motion is the Python client's `threepoint:wave` (head and hands through IK).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.bench.serverproc import ServerProcess
from pliant.client.sources import make_source
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import AvatarModel, build_avatar
from pliant.shared.config import UNIT_K_STIFF, Method
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.room.geometry import room_geometry
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]
TIMESTEP = 0.002
BOT_Y = 1.5  # [m] the bot stands beside the performer, out of reach of its wave
TARGETS = {
    "wasm_tracker_rtf": (">=", 3.0),
    "torque_max_abs_diff": ("<=", 1e-6),
    "fidelity_rad_rms": ("<=", 2e-3),
    "frame_script_ms_p95": ("<=", 6.0),
}
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def motion(avatar: AvatarModel, n: int) -> tuple[Array, Array]:
    """Targets and target velocities (n, nv) of `threepoint:wave` at 2 ms."""
    source = make_source("threepoint:wave", avatar)
    q = np.array([source.qpos_at(k * TIMESTEP) for k in range(n + 1)])  # type: ignore[attr-defined]
    return q[:-1], np.diff(q, axis=0) / TIMESTEP


def main_follows(
    avatar: AvatarModel, records: dict[str, Array], targets: Array, velocities: Array
) -> float:
    """RMS [rad] of the main simulation's hinges against the page's tracking states."""
    sim = MainSimulation(Scene(), TIMESTEP)
    sim.add_avatar(AvatarEntry(1, avatar, Method.PLIANT, Placement(0.0, 0.0, 0.0)))
    sim.add_avatar(AvatarEntry(2, avatar, Method.PLIANT, Placement(0.0, BOT_Y, 0.0)))
    idx = sim.index(1)
    sim.data.qpos[idx.qpos] = targets[0]  # as a client starts: its tracker at the first target
    mujoco.mj_forward(sim.model, sim.data)
    bot = PliantTracker(avatar, use_target_velocity=True)
    rest = avatar.rest_qpos()
    bot.reset(rest)
    q_track, torques = records["q"], records["torques"]
    hinges = np.array([d.kind != "slide" for d in avatar.dofs])
    err = np.empty((len(targets), int(hinges.sum())))
    for k in range(len(targets)):
        err[k] = (sim.qpos(1) - q_track[k])[hinges]
        sim.set_command(
            1, Command.check(avatar, targets[k], torques[k], UNIT_K_STIFF, velocities[k])
        )
        bot_torque = bot.step(rest, UNIT_K_STIFF, np.zeros_like(rest)).torque
        sim.set_command(2, Command.check(avatar, rest, bot_torque))
        sim.step()
    return float(np.sqrt(np.mean(err**2)))


def run(
    out_dir: Path,
    seconds: float = 20.0,
    avatars: int = 32,
    frames: int = 300,
    torque_steps: int = 2000,
) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    out_dir.mkdir(parents=True, exist_ok=True)
    avatar = build_avatar()
    n = round(seconds / TIMESTEP)
    targets, velocities = motion(avatar, n)
    kp, kv = avatar.kp.tolist(), avatar.kv.tolist()
    geo_sim = MainSimulation(Scene(), TIMESTEP)
    geo_sim.add_avatar(AvatarEntry(1, avatar))
    geometry = room_geometry(geo_sim.room, {1: "performer"})["avatars"]["1"]
    report: dict[str, Any] = {"seconds": seconds, "avatars_in_view": avatars, "frames": frames}
    with ServerProcess(timeout=600.0) as srv, sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=CHROMIUM,
            args=["--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"],
        )
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        page.goto(f"{srv.url}/static/bench.html")
        page.wait_for_function("() => window.pliantBench", timeout=120_000)
        report["mujoco_wasm"] = page.evaluate("() => window.pliantBench.init()")
        rtfs: dict[str, list[float]] = {"main": [], "worker": []}
        for _ in range(2):  # interleaved: the machine's load changes under the run
            rtfs["main"].append(
                page.evaluate(
                    "([m, kp, kv]) => window.pliantBench.rtf(m, kp, kv, 2000)",
                    [avatar.mjcf, kp, kv],
                )
            )
            rtfs["worker"].append(
                page.evaluate(
                    "([m, kp, kv]) => window.pliantBench.workerRtf(m, kp, kv, 2000)",
                    [avatar.mjcf, kp, kv],
                )
            )
        report["wasm_tracker_rtf"] = float(np.median(rtfs["worker"]))
        report["wasm_tracker_rtf_main_thread"] = float(np.median(rtfs["main"]))
        report["wasm_tracker_rtf_runs"] = rtfs
        t0 = time.perf_counter()
        got = page.evaluate(
            "([m, kp, kv, q0, t, v, n]) => window.pliantBench.records(m, kp, kv, q0, t, v, n, 1)",
            [
                avatar.mjcf,
                kp,
                kv,
                targets[0].tolist(),
                targets.ravel().tolist(),
                velocities.ravel().tolist(),
                n,
            ],
        )
        report["records_wall_s"] = time.perf_counter() - t0
        records = {k: np.array(got[k]).reshape(n, avatar.nv) for k in ("q", "torques")}
        shot = out_dir / "frames.png"
        timing: dict[str, dict[str, list[float]]] = {
            w: {"scriptMs": [], "renderMs": []} for w in ("main", "worker")
        }
        upstream = []
        spec = [avatar.mjcf, kp, kv, list(avatar.joint_names), geometry, avatars]
        for _ in range(2):  # interleaved, half the frames each time
            for where in ("main", "worker"):
                got_frames = page.evaluate(
                    "([m, kp, kv, names, g, a, f, w]) =>"
                    " window.pliantBench.frames(m, kp, kv, names, g, a, f, w)",
                    [*spec, frames // 2, where],
                )
                for k in ("scriptMs", "renderMs"):
                    timing[where][k] += got_frames[k][10:]  # the first frames build meshes
                if where == "worker":
                    upstream.append(float(got_frames["upstreamBytesPerS"]))
        page.screenshot(path=str(shot))
        browser.close()
    py = PliantTracker(avatar, use_target_velocity=True)
    py.reset(targets[0])
    m = min(torque_steps, n)
    want = np.array([py.step(targets[k], UNIT_K_STIFF, velocities[k]).torque for k in range(m)])
    report["torque_max_abs_diff"] = float(np.abs(records["torques"][:m] - want).max())
    report["torque_steps"] = m
    report["fidelity_rad_rms"] = main_follows(avatar, records, targets, velocities)
    for where, suffix in (("worker", ""), ("main", "_main_thread")):
        total = np.array(timing[where]["scriptMs"])
        own = total - np.array(timing[where]["renderMs"])
        report[f"frame_script_ms_p50{suffix}"] = float(np.percentile(own, 50))
        report[f"frame_script_ms_p95{suffix}"] = float(np.percentile(own, 95))
        report[f"frame_total_ms_p95{suffix}"] = float(np.percentile(total, 95))
    render = np.array(timing["worker"]["renderMs"])
    report["frame_render_ms_p50"] = float(np.percentile(render, 50))
    report["frame_render_ms_p95"] = float(np.percentile(render, 95))
    report["render_share"] = float(render.sum() / np.array(timing["worker"]["scriptMs"]).sum())
    report["upstream_kB_s"] = float(np.median(upstream)) / 1000.0
    report["targets"] = {k: {"op": op, "value": v} for k, (op, v) in TARGETS.items()}
    report["met"] = {
        k: (report[k] >= v if op == ">=" else report[k] <= v) for k, (op, v) in TARGETS.items()
    }
    (out_dir / "browser.json").write_text(json.dumps(report, indent=2))
    _plot(report, out_dir / "browser.png")
    return report


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(TARGETS)
    ratio = []
    for k in names:
        op, v = TARGETS[k]
        ratio.append(report[k] / v if op == "<=" else v / max(report[k], 1e-12))
    fig, ax = plt.subplots(figsize=(8, 3.5))
    colors = ["tab:green" if r <= 1 else "tab:red" for r in ratio]
    ax.barh(names, ratio, color=colors)
    ax.axvline(1.0, color="k", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("measured / budget (<= 1 meets the target)")
    for i, k in enumerate(names):
        ax.text(ratio[i], i, f"  {report[k]:.3g}", va="center")
    ax.set_title(f"pliant bench browser (upstream {report['upstream_kB_s']:.1f} kB/s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
