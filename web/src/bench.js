// The browser benchmark's page (/static/bench.html, driven by `pliant bench browser`):
// window.pliantBench runs the performer page's own parts in the browser and reports times.
//   init()                                    load MuJoCo's WebAssembly
//   rtf(mjcf, kp, kv, steps)                  the tracker's real-time factor (after warm-up)
//   records(mjcf, kp, kv, q0, targets, velocities, n, kStiff)
//                                             n tracker steps: torques and states (flat)
//   frames(mjcf, kp, kv, names, geometry, avatars, count)
//                                             `count` performer frames with `avatars`
//                                             avatars in view: script ms per frame, and
//                                             the Upstream bytes per second

import loadMujoco from "@mujoco/mujoco";

import { ThreePointIK } from "./ik.js";
import { Performer } from "./performer.js";
import { RoomView } from "./scene.js";
import { BrowserTracker, portableMjcf } from "./tracker.js";

/** @type {any} */
let mujoco = null;

const bench = {
  async init() {
    mujoco = await loadMujoco({ locateFile: (/** @type {string} */ f) => `/static/${f}` });
    return mujoco.mj_versionString();
  },

  /**
   * @param {string} mjcf @param {number[]} kp @param {number[]} kv @param {number} steps
   */
  rtf(mjcf, kp, kv, steps) {
    const t = new BrowserTracker(mujoco, portableMjcf(mjcf), kp, kv);
    const rtf = t.measureRtf(steps);
    t.delete();
    return rtf;
  },

  /**
   * @param {string} mjcf @param {number[]} kp @param {number[]} kv
   * @param {number[]} q0 (nv) the start state @param {number[]} targets (n * nv)
   * @param {number[]} velocities (n * nv)
   * @param {number} n @param {number} kStiff
   */
  records(mjcf, kp, kv, q0, targets, velocities, n, kStiff) {
    const t = new BrowserTracker(mujoco, portableMjcf(mjcf), kp, kv);
    const nv = t.nv;
    t.reset(q0);
    const torques = new Float64Array(n * nv);
    const qs = new Float64Array(n * nv);
    const t0 = performance.now();
    for (let i = 0; i < n; i++) {
      const rec = t.step(targets.slice(i * nv, (i + 1) * nv), kStiff, velocities.slice(i * nv, (i + 1) * nv));
      torques.set(rec.torque, i * nv);
      qs.set(rec.q, i * nv);
    }
    const wallMs = performance.now() - t0;
    t.delete();
    return { torques: Array.from(torques), q: Array.from(qs), wallMs };
  },

  /**
   * @param {string} mjcf @param {number[]} kp @param {number[]} kv @param {string[]} names
   * @param {any} geometry one avatar's geometry spec (the room's /geometry "avatars" entry)
   * @param {number} avatars in view @param {number} count frames
   * @returns {Promise<{scriptMs: number[], upstreamBytesPerS: number, seconds: number, mode: string}>}
   */
  async frames(mjcf, kp, kv, names, geometry, avatars, count) {
    const xml = portableMjcf(mjcf);
    const container = /** @type {HTMLElement} */ (document.getElementById("view"));
    const view = new RoomView(container);
    /** @type {Record<string, any>} */
    const specs = {};
    for (let i = 1; i <= avatars; i++) specs[String(i)] = geometry;
    view.setGeometry({ avatars: specs, floor: { size: [12, 12] } });
    const ik = new ThreePointIK(mujoco, xml, names);
    let bytes = 0;
    const performer = new Performer({
      mode: "full",
      tracker: new BrowserTracker(mujoco, xml, kp, kv),
      nq: names.length,
      timestep: 0.002,
      send: (f) => (bytes += f.length),
      now: () => performance.now() / 1000,
      start: ik.q,
    });
    // the poses of `avatars` standing avatars on a grid, as snapshots would give them
    ik.forward(ik.standing);
    const nb = ik.model.nbody - 1;
    const base = Float64Array.from(ik.data.xpos.slice(3));
    const quats = Float64Array.from(ik.data.xquat.slice(4));
    /** @type {Map<number, {positions: Float64Array, quaternions: Float64Array}>} */
    const poses = new Map();
    for (let i = 1; i <= avatars; i++) {
      const p = base.slice();
      const dx = 1.0 * ((i - 1) % 6) - 2.5;
      const dy = 1.0 * Math.floor((i - 1) / 6) + 1.0;
      for (let b = 0; b < nb; b++) {
        p[3 * b] += dx;
        p[3 * b + 1] += dy;
      }
      poses.set(i, { positions: p, quaternions: quats });
    }
    const s = ik.standingSample;
    const scriptMs = [];
    const t0 = performance.now();
    for (let f = 0; f < count; f++) {
      await new Promise((r) => requestAnimationFrame(r));
      const start = performance.now();
      const phase = f / 30;
      const sample = { ...s, rightPos: [s.rightPos[0] + 0.2 + 0.1 * Math.sin(phase), s.rightPos[1], s.rightPos[2] + 0.3] };
      const q = ik.solve(sample);
      performer.setTarget(q, new Float64Array(q.length));
      performer.pump();
      for (const pose of poses.values()) pose.positions[2] = base[2] + 0.001 * Math.sin(phase); // moving
      view.draw(poses, new Map());
      view.render(performance.now() / 1000);
      scriptMs.push(performance.now() - start);
    }
    const seconds = (performance.now() - t0) / 1000;
    return { scriptMs, upstreamBytesPerS: bytes / seconds, seconds, mode: performer.mode };
  },
};

/** @type {any} */ (window).pliantBench = bench;
