// The performer's tracking simulation in the browser (MuJoCo's WebAssembly build, npm
// `@mujoco/mujoco`): a port of pliant.shared.control.tracking, .feedforward and .tracker.
//
// Two copies of the Welcome's avatar MJCF, both contact-free:
// - the tracking model, at the tracking gains (P x scale, D x sqrt(scale)), stepped with
//   the MJCF's own `discrete` integrator toward the performer's targets;
// - the solver model, at the main gains times k_stiff, with `invdiscrete`: the torque of a
//   step is mj_inverse at the tracking state and realised acceleration minus the main PD,
//       tau = ID_main(q, v, (v_next - v) / h) - (kp (target - q) - kv v)
//   which the main simulation, running the same PD plus tau, reproduces in free space.
// The mujoco module is passed in (loaded once per page, `loadMujoco()`), so this file runs
// in Node (the golden tests) and in the page alike.

/** The tracking simulation's P over the main P (pliant.shared.config.GainConfig). */
export const TRACKING_SCALE = 1000;
/** MuJoCo's mjNGAIN and mjNBIAS: the columns of actuator_gainprm and actuator_biasprm. */
const NPRM = 10;

/** MuJoCo 4.x writes `input="pos"` on position servos; 3.x refuses the attribute there. */
const INPUT_DECLARATION = / input="pos"/g;

/**
 * The MJCF as MuJoCo 3.x reads it. The server strips the declaration already (it does not
 * change the simulation); this keeps the page working against an older server too.
 * @param {string} mjcf
 */
export function portableMjcf(mjcf) {
  return mjcf.replace(INPUT_DECLARATION, "");
}

/**
 * force = kp (ctrl - q) - kv qdot on every actuator (pliant.shared.control.servo).
 * @param {any} model an MjModel
 * @param {ArrayLike<number>} kp (nu)
 * @param {ArrayLike<number>} kv (nu)
 */
export function setServoGains(model, kp, kv) {
  const gain = model.actuator_gainprm;
  const bias = model.actuator_biasprm;
  for (let i = 0; i < kp.length; i++) {
    gain[i * NPRM] = kp[i];
    bias[i * NPRM + 1] = -kp[i];
    bias[i * NPRM + 2] = -kv[i];
  }
}

/**
 * @typedef {object} TrackingRecord
 * @property {number} step the tracking step index
 * @property {Float64Array} q (nv) the tracking state before the step [rad | m]
 * @property {Float64Array} torque (nv) the feedforward torque [N m | N]
 */

export class BrowserTracker {
  /**
   * @param {any} mujoco the loaded module (`await loadMujoco()`)
   * @param {string} mjcf the Welcome's avatar_mjcf
   * @param {ArrayLike<number>} kp (nv) the Welcome's main P gains
   * @param {ArrayLike<number>} kv (nv) the Welcome's main D gains
   * @param {object} [options]
   * @param {number} [options.trackingScale]
   * @param {boolean} [options.useTargetVelocity] damp the error velocity (the Python
   *   client's default: it removes the tracking gains' lag)
   */
  constructor(mujoco, mjcf, kp, kv, options = {}) {
    const xml = portableMjcf(mjcf);
    this.mj = mujoco;
    this.scale = options.trackingScale ?? TRACKING_SCALE;
    this.useTargetVelocity = options.useTargetVelocity ?? true;
    this.kp = Float64Array.from(kp);
    this.kv = Float64Array.from(kv);
    const contact = mujoco.mjtDisableBit.mjDSBL_CONTACT.value;
    this.model = mujoco.MjModel.from_xml_string(xml);
    this.model.opt.disableflags |= contact;
    this.kvTrack = this.kv.map((x) => x * Math.sqrt(this.scale));
    setServoGains(
      this.model,
      this.kp.map((x) => x * this.scale),
      this.kvTrack,
    );
    this.data = new mujoco.MjData(this.model);
    this.solverModel = mujoco.MjModel.from_xml_string(xml);
    this.solverModel.opt.disableflags |= contact;
    this.solverModel.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_INVDISCRETE.value;
    this.solverData = new mujoco.MjData(this.solverModel);
    this.nv = this.model.nv;
    if (this.kp.length !== this.nv || this.model.nu !== this.nv) {
      throw new Error(`the avatar has ${this.nv} DoF and ${this.model.nu} servos, gains for ${this.kp.length}`);
    }
    this.h = this.model.opt.timestep;
    this.kStiff = 0;
    this.kpMain = new Float64Array(this.nv);
    this.kvMain = new Float64Array(this.nv);
    this.setKStiff(1);
    this.stepIndex = 0;
    this.velStage = mujoco.mjtStage.mjSTAGE_VEL.value;
    this.v = new Float64Array(this.nv);
    this.qNext = new Float64Array(this.nv);
    this.vNext = new Float64Array(this.nv);
  }

  /** @param {number} k the main gains' multiplier in [1, 9] */
  setKStiff(k) {
    if (!(k >= 1 && k <= 9)) throw new RangeError(`k_stiff=${k} outside [1, 9]`);
    if (k === this.kStiff) return;
    for (let i = 0; i < this.nv; i++) {
      this.kpMain[i] = this.kp[i] * k;
      this.kvMain[i] = this.kv[i] * k;
    }
    setServoGains(this.solverModel, this.kpMain, this.kvMain);
    this.kStiff = k;
  }

  /**
   * Put the tracking simulation at state (q, v) (v defaults to rest).
   * @param {ArrayLike<number>} q (nv)
   * @param {ArrayLike<number>} [v] (nv)
   */
  reset(q, v) {
    const { mj, model, data } = this;
    mj.mj_resetData(model, data);
    data.qpos.set(q);
    if (v) data.qvel.set(v);
    mj.mj_forward(model, data);
  }

  /**
   * The feedforward torque of one tracking step from (q, v) to v_next (the Python
   * FeedforwardSolver.torque), by a full mj_inverse on the solver's own data (`step`
   * gets the same torque for less).
   * @param {ArrayLike<number>} q (nv) [rad | m]
   * @param {ArrayLike<number>} v (nv) [rad/s | m/s]
   * @param {ArrayLike<number>} vNext (nv)
   * @param {ArrayLike<number>} target (nv) the servo target of the step
   * @param {number} kStiff in [1, 9]
   * @returns {Float64Array} (nv) [N m | N]
   */
  torque(q, v, vNext, target, kStiff = 1) {
    this.setKStiff(kStiff);
    const { mj, solverModel: m, solverData: d, nv, h } = this;
    d.qpos.set(q);
    d.qvel.set(v);
    const qacc = d.qacc;
    for (let i = 0; i < nv; i++) qacc[i] = (vNext[i] - v[i]) / h;
    d.ctrl.set(target);
    mj.mj_inverse(m, d);
    const inv = d.qfrc_inverse;
    const tau = new Float64Array(nv);
    for (let i = 0; i < nv; i++) {
      tau[i] = inv[i] - (this.kpMain[i] * (target[i] - q[i]) - this.kvMain[i] * v[i]);
    }
    return tau;
  }

  /**
   * Advance the tracking simulation one step toward `target` and return the main
   * simulation's record (the Python PliantTracker.step).
   * @param {ArrayLike<number>} target (nv) [rad | m]
   * @param {number} kStiff in [1, 9]
   * @param {ArrayLike<number> | null} [targetVelocity] (nv) [rad/s | m/s]
   * @returns {TrackingRecord}
   */
  step(target, kStiff = 1, targetVelocity = null) {
    const { mj, model, data: d, nv, h } = this;
    const q = Float64Array.from(d.qpos);
    const v = this.v;
    v.set(d.qvel);
    d.ctrl.set(target);
    const applied = d.qfrc_applied;
    for (let i = 0; i < nv; i++) {
      applied[i] = this.useTargetVelocity && targetVelocity ? this.kvTrack[i] * targetVelocity[i] : 0;
    }
    mj.mj_step(model, d);
    const qNext = this.qNext;
    const vNext = this.vNext;
    qNext.set(d.qpos);
    vNext.set(d.qvel);
    // The torque, on this same data: mj_step left its position and velocity stages (the
    // kinematics, mass matrix, limits, bias and passive forces) at (q, v), and they do not
    // depend on the gains, so the inverse at (q, v) skips them and runs only its
    // acceleration stage, with the solver model's main gains and invdiscrete. This saves
    // the second forward pass that mj_inverse on the solver's own data repeated (equal
    // torques: tests/web/test_golden_js.py; this.torque is that longer path).
    d.qpos.set(q);
    d.qvel.set(v);
    const qacc = d.qacc;
    for (let i = 0; i < nv; i++) qacc[i] = (vNext[i] - v[i]) / h;
    this.setKStiff(kStiff);
    mj.mj_inverseSkip(this.solverModel, d, this.velStage, 1);
    const inv = d.qfrc_inverse;
    const torque = new Float64Array(nv);
    for (let i = 0; i < nv; i++) {
      torque[i] = inv[i] - (this.kpMain[i] * (target[i] - q[i]) - this.kvMain[i] * v[i]);
    }
    d.qpos.set(qNext);
    d.qvel.set(vNext);
    return { step: this.stepIndex++, q, torque };
  }

  /**
   * Simulated over wall time of `steps` tracking steps (tracking step and inverse
   * dynamics) after `warmup` steps that let the WebAssembly engine compile its fast tier,
   * from the current state; the state is restored afterwards.
   * @param {number} steps
   * @param {number} [warmup]
   * @returns {number} real-time factor
   */
  measureRtf(steps, warmup = 300) {
    const q = this.qpos();
    const v = Float64Array.from(this.data.qvel);
    const index = this.stepIndex;
    const target = Float64Array.from(q);
    for (let i = 0; i < warmup; i++) this.step(target, 1);
    const t0 = performance.now();
    for (let i = 0; i < steps; i++) {
      target[target.length - 1] = q[q.length - 1] + 0.2 * Math.sin(0.01 * i);
      this.step(target, 1);
    }
    const wall = (performance.now() - t0) / 1000;
    this.reset(q, v);
    this.stepIndex = index;
    return (steps * this.h) / Math.max(wall, 1e-9);
  }

  /** The tracking simulation's joint positions now (nv), a copy. */
  qpos() {
    return Float64Array.from(this.data.qpos);
  }

  /** Free the WebAssembly objects. */
  delete() {
    this.data.delete();
    this.model.delete();
    this.solverData.delete();
    this.solverModel.delete();
  }
}
