// The browser benchmark's page (/static/bench.html, driven by `pliant bench browser`):
// window.pliantBench runs the performer page's own parts in the browser and reports times.
//   init()                                    load MuJoCo's WebAssembly
//   rtf(mjcf, kp, kv, steps)                  the tracker's real-time factor (after warm-up)
//   records(mjcf, kp, kv, q0, targets, velocities, n, kStiff)
//                                             n tracker steps: torques and states (flat)
//   workerRtf(mjcf, kp, kv, steps)            the same, in the page's worker (performer_worker.js)
//   frames(mjcf, kp, kv, names, geometry, avatars, count, where)
//                                             `count` performer frames with `avatars`
//                                             avatars in view: script ms per frame (and
//                                             of it, ms in three.js's render call), and
//                                             the Upstream bytes per second; `where` the
//                                             IK and tracker run: "main" (this thread,
//                                             the page before the worker) or "worker"
//                                             (performer_worker.js, as the page does now)

import loadMujoco from "@mujoco/mujoco";

import { ThreePointIK } from "./ik.js";
import { Performer } from "./performer.js";
import { RoomView } from "./scene.js";
import { BrowserTracker, portableMjcf } from "./tracker.js";

/** @type {any} */
let mujoco = null;
/** @type {Worker | null} */
let worker = null;
/** @type {Promise<unknown> | null} */
let workerLoaded = null;

/** The page's tracking worker, MuJoCo loaded in it; -> a function awaiting a reply type. */
async function tracking() {
  if (!worker) {
    worker = new Worker("/static/performer_worker.js", { type: "module" });
  }
  const w = worker;
  const next = (/** @type {string} */ type) =>
    new Promise((resolve) => {
      const on = (/** @type {MessageEvent} */ e) => {
        if (e.data.t !== type) return;
        w.removeEventListener("message", on);
        resolve(e.data);
      };
      w.addEventListener("message", on);
    });
  if (!workerLoaded) {
    workerLoaded = next("loaded");
    w.postMessage({ t: "load", wasm: true });
  }
  await workerLoaded;
  return next;
}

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
   * @param {string} mjcf @param {number[]} kp @param {number[]} kv @param {number} steps
   */
  async workerRtf(mjcf, kp, kv, steps) {
    const next = await tracking();
    const got = next("rtf");
    /** @type {Worker} */ (worker).postMessage({ t: "rtf", mjcf, kp, kv, steps });
    return (/** @type {any} */ (await got)).rtf;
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
   * @param {"main" | "worker"} where the IK and tracker run
   * @returns {Promise<{scriptMs: number[], renderMs: number[], upstreamBytesPerS: number, seconds: number, mode: string}>}
   */
  async frames(mjcf, kp, kv, names, geometry, avatars, count, where = "main") {
    const xml = portableMjcf(mjcf);
    const container = /** @type {HTMLElement} */ (document.getElementById("view"));
    container.replaceChildren();
    const view = new RoomView(container);
    /** @type {Record<string, any>} */
    const specs = {};
    for (let i = 1; i <= avatars; i++) specs[String(i)] = geometry;
    view.setGeometry({ avatars: specs, floor: { size: [12, 12] } });
    const ik = new ThreePointIK(mujoco, xml, names);
    let bytes = 0;
    /** @type {Performer | null} */
    let performer = null;
    /** @type {string} */
    let mode = "full";
    if (where === "main") {
      performer = new Performer({
        mode: "full",
        tracker: new BrowserTracker(mujoco, xml, kp, kv),
        nq: names.length,
        timestep: 0.002,
        send: (f) => (bytes += f.length),
        now: () => performance.now() / 1000,
        start: ik.q,
      });
    } else {
      const next = await tracking();
      const w = /** @type {Worker} */ (worker);
      w.onmessage = (e) => {
        if (e.data.t === "frame") bytes += e.data.bytes;
      };
      const started = next("started");
      const welcome = { avatar_mjcf: mjcf, joint_names: names, gains: { kp, kv }, timestep: 0.002 };
      w.postMessage({ t: "start", welcome, full: true });
      mode = (/** @type {any} */ (await started)).mode;
    }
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
    const renderMs = [];
    const t0 = performance.now();
    for (let f = 0; f < count; f++) {
      await new Promise((r) => requestAnimationFrame(r));
      const start = performance.now();
      const phase = f / 30;
      const sample = { ...s, rightPos: [s.rightPos[0] + 0.2 + 0.1 * Math.sin(phase), s.rightPos[1], s.rightPos[2] + 0.3] };
      if (performer) {
        const q = ik.solve(sample);
        performer.setTarget(q, new Float64Array(q.length));
        performer.pump();
      } else {
        /** @type {Worker} */ (worker).postMessage({ t: "sample", sample, kStiff: 1 });
      }
      for (const pose of poses.values()) pose.positions[2] = base[2] + 0.001 * Math.sin(phase); // moving
      view.draw(poses, new Map());
      const r0 = performance.now();
      view.render(performance.now() / 1000);
      const end = performance.now();
      renderMs.push(end - r0);
      scriptMs.push(end - start);
    }
    const seconds = (performance.now() - t0) / 1000;
    if (!performer) /** @type {Worker} */ (worker).postMessage({ t: "leave" });
    view.renderer.setAnimationLoop(null);
    view.renderer.dispose();
    return { scriptMs, renderMs, upstreamBytesPerS: bytes / seconds, seconds, mode };
  },
};

/** @type {any} */ (window).pliantBench = bench;
