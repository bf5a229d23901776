// Three-point input (headset, two controllers) to full-body joint targets: a small damped
// least-squares IK on MuJoCo's Jacobians (mj_jac), in the spirit of the Python client's
// `threepoint:` input (client/motion/threepoint.py, which uses mink):
// - the legs stay at the standing pose;
// - the hips are set, not solved: under the head horizontally, turned with the head's
//   yaw, upright; they go down only when the eyes drop more than CROUCH_SLACK below
//   standing height;
// - spine, neck, head and both arms follow the head (position and orientation) and the
//   two palms (position, a little orientation) by `iterations` damped least-squares steps
//   a frame, with a light pull toward the standing pose in the tasks' null space, and a
//   joint that reaches a limit held there while the others make up for it
//   (nullSpaceStep, the clamping loop in solve).
// Device poses are in the avatar's own frame (+X forward, +Y left, +Z up, metres;
// quaternions w, x, y, z): xr_mapping.js turns WebXR poses into it. A hand's pose is the
// palm's (the grip's, the Python `left_palm` site) and the hand bone's orientation.

/** The eyes relative to the head joint [m] (the Python ThreePointIK's eye_offset). */
export const EYE_OFFSET = [0.08, 0.0, 0.1];
export const CROUCH_SLACK = 0.12; // [m]
/** The grip's distance from the wrist, a fraction of the hand bone (the Python palm_fraction). */
export const PALM_FRACTION = 0.35;
const LEG_BONES = ["UpperLeg", "LowerLeg", "Foot", "Toes"];
const ROOT = ["hips_tx", "hips_ty", "hips_tz", "hips_rz", "hips_ry", "hips_rx"];
const W_HEAD_POS = 3.0;
const W_HEAD_ROT = 1.5;
const W_HAND_POS = 1.0;
const W_HAND_ROT = 0.1;
const LAMBDA = 0.05;
const POSTURE = 0.02; // share of the way back to the standing pose per iteration
const NULL_EPS = 1e-6; // regularises the null-space projection at singular poses
const MAX_CLAMPS = 3; // passes of the clamping loop per iteration

/**
 * @typedef {object} ThreePointSample device poses in the avatar's frame
 * @property {number[]} headPos (3) [m] the eyes
 * @property {number[]} headQuat (4) (w, x, y, z)
 * @property {number[]} leftPos (3) [m] the left palm (the controller's grip)
 * @property {number[]} leftQuat (4) the left hand bone's orientation
 * @property {number[]} rightPos (3) [m]
 * @property {number[]} rightQuat (4)
 */

/**
 * The standing pose (nv): the rest pose with the arms lowered 70 deg and the elbows bent
 * 30 deg (pliant.client.motion.threepoint_devices.standing_qpos).
 * @param {Float64Array} rest (nv)
 * @param {string[]} names joint names
 */
export function standingQpos(rest, names) {
  const q = Float64Array.from(rest);
  const deg = Math.PI / 180;
  for (const [side, sign] of /** @type {[string, number][]} */ ([["left", 1], ["right", -1]])) {
    const arm = names.indexOf(`${side}UpperArm_rx`);
    const elbow = names.indexOf(`${side}LowerArm_rz`);
    if (arm >= 0) q[arm] = -sign * 70 * deg;
    if (elbow >= 0) q[elbow] = -sign * 30 * deg;
  }
  return q;
}

/**
 * Where each palm sits on its hand body [m], in the hand's frame: PALM_FRACTION of the hand
 * bone's tail (the Python site_model's `left_palm`), from the Hello's avatar description;
 * the wrist where the description has no such bone.
 * @param {any} description the avatar description ({bones: [{name, tail}, ...]})
 * @returns {{left: number[], right: number[]}}
 */
export function palmOffsets(description) {
  const bones = Array.isArray(description?.bones) ? description.bones : [];
  const at = (/** @type {string} */ name) => {
    const tail = bones.find((/** @type {any} */ b) => b?.name === name)?.tail;
    return Array.isArray(tail) && tail.length === 3 ? tail.map((x) => PALM_FRACTION * Number(x)) : [0, 0, 0];
  };
  return { left: at("leftHand"), right: at("rightHand") };
}

/**
 * Rotation matrix (row-major 3x3) of a unit quaternion (w, x, y, z).
 * @param {ArrayLike<number>} q
 */
export function quatToMat(q) {
  const [w, x, y, z] = q;
  return [
    1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
    2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
    2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
  ];
}

/**
 * The rotation vector taking R (row-major) to Rt: axis * angle in the world frame, half
 * the vee of Rt R^T - R Rt^T (small-angle accurate, enough for a DLS step).
 * @param {ArrayLike<number>} r
 * @param {ArrayLike<number>} rt
 */
function rotationError(r, rt) {
  // E = Rt R^T
  /** @type {number[]} */
  const e = [];
  for (let i = 0; i < 3; i++) {
    for (let j = 0; j < 3; j++) {
      e.push(rt[3 * i] * r[3 * j] + rt[3 * i + 1] * r[3 * j + 1] + rt[3 * i + 2] * r[3 * j + 2]);
    }
  }
  return [(e[7] - e[5]) / 2, (e[2] - e[6]) / 2, (e[3] - e[1]) / 2];
}

/**
 * Solve A x = b in place (A m x m, row-major), Gaussian elimination with partial pivoting.
 * @param {Float64Array} a
 * @param {Float64Array} b
 * @param {number} m
 */
function solve(a, b, m) {
  for (let c = 0; c < m; c++) {
    let p = c;
    for (let r = c + 1; r < m; r++) if (Math.abs(a[r * m + c]) > Math.abs(a[p * m + c])) p = r;
    if (p !== c) {
      for (let k = 0; k < m; k++) [a[c * m + k], a[p * m + k]] = [a[p * m + k], a[c * m + k]];
      [b[c], b[p]] = [b[p], b[c]];
    }
    const d = a[c * m + c];
    for (let r = c + 1; r < m; r++) {
      const f = a[r * m + c] / d;
      if (f === 0) continue;
      for (let k = c; k < m; k++) a[r * m + k] -= f * a[c * m + k];
      b[r] -= f * b[c];
    }
  }
  for (let c = m - 1; c >= 0; c--) {
    let s = b[c];
    for (let k = c + 1; k < m; k++) s -= a[c * m + k] * b[k];
    b[c] = s / a[c * m + c];
  }
  return b;
}

/**
 * One DLS step on weighted rows, over the free columns only (the others stay put):
 *     dq = WJ^T (G + lambda^2 I)^-1 W e  +  d0 - WJ^T (G + eps I)^-1 WJ d0,   G = WJ WJ^T,
 * the damped task step plus the pull d0 toward the standing pose projected onto the tasks'
 * null space (undamped but for eps), so that the pull moves no task: added after a damped
 * step it biased the palms by a centimetre.
 * @param {Float64Array} wj (m x k, row-major) the weighted Jacobian
 * @param {Float64Array} we (m) the weighted task errors
 * @param {Float64Array} d0 (k) the posture pull
 * @param {Uint8Array} free (k) 1 where the column may move
 * @param {number} m rows
 * @param {number} k columns
 * @returns {Float64Array} (k) dq
 */
function nullSpaceStep(wj, we, d0, free, m, k) {
  const g = new Float64Array(m * m);
  const jd0 = new Float64Array(m);
  for (let i = 0; i < m; i++) {
    for (let j = 0; j <= i; j++) {
      let sum = 0;
      for (let c = 0; c < k; c++) if (free[c]) sum += wj[i * k + c] * wj[j * k + c];
      g[i * m + j] = g[j * m + i] = sum;
    }
    for (let c = 0; c < k; c++) if (free[c]) jd0[i] += wj[i * k + c] * d0[c];
  }
  const a = Float64Array.from(g);
  for (let i = 0; i < m; i++) {
    a[i * m + i] += LAMBDA * LAMBDA;
    g[i * m + i] += NULL_EPS;
  }
  const y = solve(a, Float64Array.from(we), m);
  const z = solve(g, jd0, m);
  const dq = new Float64Array(k);
  for (let c = 0; c < k; c++) {
    if (!free[c]) continue;
    let v = d0[c];
    for (let i = 0; i < m; i++) v += wj[i * k + c] * (y[i] - z[i]);
    dq[c] = v;
  }
  return dq;
}

export class ThreePointIK {
  /**
   * @param {any} mujoco the loaded module
   * @param {string} mjcf the avatar's MJCF (portable, see tracker.js)
   * @param {string[]} jointNames the Welcome's joint_names (one DoF each)
   * @param {object} [options]
   * @param {number} [options.iterations] DLS steps per solve
   * @param {{left: number[], right: number[]}} [options.palms] the palms on the hand bodies
   *   [m] (palmOffsets); default the wrists
   */
  constructor(mujoco, mjcf, jointNames, options = {}) {
    this.mj = mujoco;
    this.model = mujoco.MjModel.from_xml_string(mjcf);
    this.data = new mujoco.MjData(this.model);
    this.nv = this.model.nv;
    this.names = jointNames;
    this.iterations = options.iterations ?? 3;
    const body = (/** @type {string} */ n) => mujoco.mj_name2id(this.model, mujoco.mjtObj.mjOBJ_BODY.value, n);
    this.bodies = { hips: body("hips"), head: body("head"), left: body("leftHand"), right: body("rightHand") };
    this.shoulders = [body("leftUpperArm"), body("rightUpperArm")];
    const palms = options.palms ?? { left: [0, 0, 0], right: [0, 0, 0] };
    this.palms = [palms.left, palms.right];
    this.rest = Float64Array.from(this.data.qpos);
    this.standing = standingQpos(this.rest, jointNames);
    this.root = ROOT.map((n) => jointNames.indexOf(n));
    /** the DoFs the IK moves: neither legs nor the root */
    this.solved = jointNames
      .map((n, i) => [n, i])
      .filter(([n]) => !ROOT.includes(/** @type {string} */ (n)) && !LEG_BONES.some((b) => String(n).includes(b)))
      .map(([, i]) => /** @type {number} */ (i));
    this.legs = jointNames.flatMap((n, i) => (LEG_BONES.some((b) => n.includes(b)) ? [i] : []));
    const range = Float64Array.from(this.model.jnt_range);
    this.lo = new Float64Array(this.nv).fill(-Infinity);
    this.hi = new Float64Array(this.nv).fill(Infinity);
    for (let j = 0; j < this.model.njnt; j++) {
      if (range[2 * j] < range[2 * j + 1]) {
        const k = this.model.jnt_qposadr[j];
        this.lo[k] = range[2 * j];
        this.hi[k] = range[2 * j + 1];
      }
    }
    this.jacp = new mujoco.DoubleBuffer(3 * this.nv);
    this.jacr = new mujoco.DoubleBuffer(3 * this.nv);
    this.q = Float64Array.from(this.standing);
    // at the standing pose: the eyes relative to the hips, and each arm's reach
    this.forward(this.standing);
    const eye = this.eye();
    const hips = this.xpos(this.bodies.hips);
    this.eyeFromHips = [eye[0] - hips[0], eye[1] - hips[1], eye[2] - hips[2]];
    this.hipsHeight = hips[2];
    this.standingSample = this.sample();
    this.forward(this.rest);
    this.reach = [this.bodies.left, this.bodies.right].map((b, k) => {
      const p = this.palm(k);
      const s = this.xpos(this.shoulders[k]);
      return Math.hypot(p[0] - s[0], p[1] - s[1], p[2] - s[2]);
    });
    this.forward(this.q);
  }

  /** The bodies' names in snapshot order (the model's bodies after the world). */
  bodyNames() {
    const names = [];
    for (let b = 1; b < this.model.nbody; b++) names.push(this.mj.mj_id2name(this.model, this.mj.mjtObj.mjOBJ_BODY.value, b));
    return names;
  }

  /** @param {ArrayLike<number>} q */
  forward(q) {
    this.data.qpos.set(q);
    this.mj.mj_kinematics(this.model, this.data);
    this.mj.mj_comPos(this.model, this.data);
  }

  /** @param {number} b */
  xpos(b) {
    const x = this.data.xpos;
    return [x[3 * b], x[3 * b + 1], x[3 * b + 2]];
  }

  /** @param {number} b */
  xmat(b) {
    return Array.from(this.data.xmat.slice(9 * b, 9 * b + 9));
  }

  /**
   * A point fixed on body b, given in b's frame, in the world [m] at the current pose.
   * @param {number} b
   * @param {ArrayLike<number>} o (3)
   */
  point(b, o) {
    const p = this.xpos(b);
    const r = this.xmat(b);
    return [0, 1, 2].map((i) => p[i] + r[3 * i] * o[0] + r[3 * i + 1] * o[1] + r[3 * i + 2] * o[2]);
  }

  /** The eyes' world position [m] at the current pose. */
  eye() {
    return this.point(this.bodies.head, EYE_OFFSET);
  }

  /**
   * A palm's world position [m] at the current pose.
   * @param {number} k 0 left, 1 right
   */
  palm(k) {
    return this.point(k === 0 ? this.bodies.left : this.bodies.right, this.palms[k]);
  }

  /**
   * The device sample the current pose produces (eyes, palms); orientations as the bones'.
   * @returns {ThreePointSample}
   */
  sample() {
    const quat = (/** @type {number} */ b) => Array.from(this.data.xquat.slice(4 * b, 4 * b + 4));
    return {
      headPos: this.eye(),
      headQuat: quat(this.bodies.head),
      leftPos: this.palm(0),
      leftQuat: quat(this.bodies.left),
      rightPos: this.palm(1),
      rightQuat: quat(this.bodies.right),
    };
  }

  /**
   * The hips target for a sample: root slides [m] and yaw [rad].
   * @param {ThreePointSample} s
   */
  rootTarget(s) {
    const r = quatToMat(s.headQuat);
    const yaw = Math.atan2(r[3] + r[5], r[0] + r[2]); // forward (x + z columns), robust to looking down
    const c = Math.cos(yaw);
    const sn = Math.sin(yaw);
    const o = this.eyeFromHips;
    const drop = this.hipsHeight + o[2] - s.headPos[2];
    const x = s.headPos[0] - (c * o[0] - sn * o[1]);
    const y = s.headPos[1] - (sn * o[0] + c * o[1]);
    const z = -Math.max(0, drop - CROUCH_SLACK);
    // the root slides are offsets from the MJCF's hips position (x, y 0 there)
    return { x, y, z, yaw };
  }

  /**
   * Joint targets (nv) for one sample: `iterations` DLS steps from the last solution.
   * @param {ThreePointSample} s
   * @returns {Float64Array} a copy
   */
  solve(s) {
    const q = this.q;
    const root = this.rootTarget(s);
    const [tx, ty, tz, rz, ry, rx] = this.root;
    q[tx] = root.x;
    q[ty] = root.y;
    q[tz] = root.z;
    q[rz] = root.yaw;
    q[ry] = 0;
    q[rx] = 0;
    for (const i of this.legs) q[i] = this.standing[i];
    const targets = [s.leftPos, s.rightPos].map((p, k) => this.reachable(p, k));
    const headRot = quatToMat(s.headQuat);
    const handRot = [quatToMat(s.leftQuat), quatToMat(s.rightQuat)];
    const cols = this.solved;
    const k = cols.length;
    const m = 18;
    const J = new Float64Array(m * k);
    const e = new Float64Array(m);
    const w = new Float64Array(m);
    const d0 = new Float64Array(k);
    const free = new Uint8Array(k);
    for (let it = 0; it < this.iterations; it++) {
      this.forward(q);
      let row = 0;
      /**
       * Six rows: a point on body b (position) and b's orientation.
       * @param {number} b body
       * @param {number[]} point world point on b [m]
       * @param {number[]} err (3) position error [m]
       * @param {number[]} rotErr (3) orientation error [rad]
       * @param {number} posWeight
       * @param {number} rotWeight
       */
      const task = (b, point, err, rotErr, posWeight, rotWeight) => {
        this.mj.mj_jacBody(this.model, this.data, this.jacp, this.jacr, b);
        const jp = this.jacp.GetView();
        const jr = this.jacr.GetView();
        const x = this.xpos(b);
        const r = [point[0] - x[0], point[1] - x[1], point[2] - x[2]];
        const nv = this.nv;
        for (let c = 0; c < k; c++) {
          const j = cols[c];
          const wx = jr[j];
          const wy = jr[nv + j];
          const wz = jr[2 * nv + j];
          // the point's velocity: v_body + omega x r
          J[row * k + c] = jp[j] + wy * r[2] - wz * r[1];
          J[(row + 1) * k + c] = jp[nv + j] + wz * r[0] - wx * r[2];
          J[(row + 2) * k + c] = jp[2 * nv + j] + wx * r[1] - wy * r[0];
          J[(row + 3) * k + c] = wx;
          J[(row + 4) * k + c] = wy;
          J[(row + 5) * k + c] = wz;
        }
        for (let i = 0; i < 3; i++) {
          e[row + i] = err[i];
          e[row + 3 + i] = rotErr[i];
          w[row + i] = posWeight;
          w[row + 3 + i] = rotWeight;
        }
        row += 6;
      };
      const eye = this.eye();
      const head = this.bodies.head;
      const d3 = (/** @type {number[]} */ a, /** @type {number[]} */ b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
      task(head, eye, d3(s.headPos, eye), rotationError(this.xmat(head), headRot), W_HEAD_POS, W_HEAD_ROT);
      [this.bodies.left, this.bodies.right].forEach((b, h) => {
        const p = this.palm(h);
        task(b, p, d3(targets[h], p), rotationError(this.xmat(b), handRot[h]), W_HAND_POS, W_HAND_ROT);
      });
      for (let c = 0; c < k; c++) d0[c] = POSTURE * (this.standing[cols[c]] - q[cols[c]]);
      for (let i = 0; i < m; i++) {
        for (let c = 0; c < k; c++) J[i * k + c] *= w[i];
        e[i] *= w[i];
      }
      // the clamping loop: a joint the step would take past a limit stops there, and the
      // others are solved again for what it left undone (clamping after the step left the
      // palms 6-8 mm off their targets, against the limits of the shoulder and wrist)
      free.fill(1);
      for (let pass = 0; pass <= MAX_CLAMPS; pass++) {
        const dq = nullSpaceStep(J, e, d0, free, m, k);
        let clamped = false;
        for (let c = 0; c < k; c++) {
          if (!free[c]) continue;
          const j = cols[c];
          const to = Math.min(this.hi[j], Math.max(this.lo[j], q[j] + dq[c]));
          if (to !== q[j] + dq[c] && pass < MAX_CLAMPS) {
            free[c] = 0;
            d0[c] = 0;
            for (let i = 0; i < m; i++) e[i] -= J[i * k + c] * (to - q[j]);
            q[j] = to;
            clamped = true;
          }
        }
        if (clamped) continue;
        for (let c = 0; c < k; c++) {
          const j = cols[c];
          if (free[c]) q[j] = Math.min(this.hi[j], Math.max(this.lo[j], q[j] + dq[c]));
        }
        break;
      }
    }
    this.forward(q);
    return Float64Array.from(q);
  }

  /**
   * A palm target out of reach is pulled in along the line from the shoulder.
   * @param {number[]} p
   * @param {number} k 0 left, 1 right
   */
  reachable(p, k) {
    const s = this.xpos(this.shoulders[k]);
    const d = [p[0] - s[0], p[1] - s[1], p[2] - s[2]];
    const n = Math.hypot(...d);
    const max = this.reach[k] + 0.05;
    if (n <= max) return p;
    return d.map((v, i) => s[i] + (v * max) / n);
  }

  delete() {
    this.jacp.delete();
    this.jacr.delete();
    this.data.delete();
    this.model.delete();
  }
}
