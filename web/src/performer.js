// The performer's stream of records, one per simulation step (the Python Player._batch):
// the latest joint targets (from the IK), their velocity, k_stiff and, in `full` mode, the
// feedforward torque of the browser's tracking simulation (tracker.js), sent in batches of
// `batch` records as Upstream frames (codec.js), paced by the injected clock.
//
// Real time is measured, not guessed: before streaming, the page times the tracker
// (BrowserTracker.measureRtf, after a warm-up) and joins thin below RTF_MIN (headroom for
// IK and rendering); while streaming, `rtf` is simulated time over the wall time the
// tracker's steps took over the last RTF_WINDOW steps, and `cannotHoldRealTime()` says
// when that fell below 1 (the page then rejoins thin).

import { UpstreamHistory, encodeUpstream } from "./protocol.js";

export const BATCH = 10;
export const RTF_MIN = 1.5;
const MAX_STEPS_PER_PUMP = 50; // 0.1 s of steps: a slow frame does not stall the page
const RTF_WINDOW = 500; // steps (1 s at 2 ms)
const MAX_BEHIND_S = 0.25; // further behind than this, the stream skips ahead (a key batch)

export class Performer {
  /**
   * @param {object} o
   * @param {"full" | "thin"} o.mode
   * @param {import("./tracker.js").BrowserTracker | null} o.tracker (full mode)
   * @param {number} o.nq joints per record
   * @param {number} o.timestep [s] the Welcome's step
   * @param {(frame: Uint8Array) => void} o.send
   * @param {() => number} o.now [s] the clock
   * @param {Float64Array} o.start (nq) the first target
   * @param {number} [o.firstStep] the step to continue from (a resume)
   */
  constructor(o) {
    this.mode = o.mode;
    this.tracker = o.tracker;
    this.nq = o.nq;
    this.h = o.timestep;
    this.send = o.send;
    this.now = o.now;
    this.history = new UpstreamHistory();
    this.step = o.firstStep ?? 0;
    this.t0 = this.now() - this.step * this.h;
    this.target = Float64Array.from(o.start);
    this.velocity = new Float64Array(this.nq);
    this.kStiff = 1;
    this.batches = 0;
    this.bytes = 0;
    this.skipped = 0;
    /** @type {number[]} wall time [s] per tracker step, the last RTF_WINDOW */
    this.costs = [];
    this.lastUpstream = /** @type {{k_stiff: number, first_step: number} | null} */ (null);
    if (this.tracker) this.tracker.reset(this.target);
  }

  /**
   * The performer's pose now: joint targets (nq) and their velocity (nq) [rad/s | m/s].
   * @param {Float64Array} target
   * @param {Float64Array} velocity
   */
  setTarget(target, velocity) {
    this.target.set(target);
    this.velocity.set(velocity);
  }

  /** @param {number} k in [1, 9] */
  setKStiff(k) {
    this.kStiff = Math.min(9, Math.max(1, k));
  }

  /** Simulated over wall time of the tracker's steps (Infinity in thin mode or unmeasured). */
  get rtf() {
    if (!this.costs.length) return Infinity;
    const wall = this.costs.reduce((a, b) => a + b, 0);
    return (this.costs.length * this.h) / Math.max(wall, 1e-9);
  }

  cannotHoldRealTime() {
    return this.tracker !== null && this.costs.length >= RTF_WINDOW && this.rtf < 1;
  }

  /** Run the steps that are due and send their batches; -> batches sent. */
  pump() {
    const due = Math.floor((this.now() - this.t0) / this.h);
    if ((due - this.step) * this.h > MAX_BEHIND_S) {
      this.skipped += due - BATCH - this.step;
      this.step = due - BATCH; // a gap: the next batch is a key batch
    }
    let sent = 0;
    const last = this.tracker ? Math.min(due, this.step + MAX_STEPS_PER_PUMP) : due;
    while (this.step + BATCH <= last) {
      this.send(this.batch(BATCH));
      sent++;
    }
    return sent;
  }

  /**
   * @param {number} n
   * @returns {Uint8Array}
   */
  batch(n) {
    const { nq } = this;
    const targets = new Float64Array(n * nq);
    const velocities = new Float64Array(n * nq);
    const torques = this.tracker ? new Float64Array(n * nq) : null;
    // quantised once, before the tracking step, as the server will apply them
    const k = Math.floor(this.kStiff * 256 + 0.5) / 256;
    const target = this.target.map((x) => Math.floor(x * 2048 + 0.5) / 2048);
    const velocity = this.velocity.map((x) => Math.floor(x * 128 + 0.5) / 128);
    for (let i = 0; i < n; i++) {
      targets.set(target, i * nq);
      velocities.set(velocity, i * nq);
      if (this.tracker && torques) {
        const t = performance.now();
        const rec = this.tracker.step(target, k, velocity);
        this.costs.push((performance.now() - t) / 1000);
        if (this.costs.length > RTF_WINDOW) this.costs.shift();
        torques.set(rec.torque, i * nq);
      }
    }
    const frame = encodeUpstream(
      {
        first_step: this.step,
        nq,
        nv: torques ? nq : 0,
        targets,
        k_stiff: new Float64Array(n).fill(k),
        torques,
        target_velocities: velocities,
      },
      this.history,
    );
    this.lastUpstream = { k_stiff: k, first_step: this.step };
    this.step += n;
    this.batches++;
    this.bytes += frame.length;
    return frame;
  }
}
