// WebXR poses -> device poses in the avatar's own frame, with the performer's calibration.
//
// WebXR's `local-floor` space is Y up, -Z forward (where the user faced at start), X right,
// metres, the floor at y = 0. The avatar's frame is +X forward, +Y left, +Z up (ik.js). A
// calibration, taken while the performer stands up straight, fixes
// - the scale: the avatar's eye height over the performer's (so a tall or short performer
//   moves the avatar's head and hands where the avatar's body can take them),
// - the origin and heading: the performer's head at calibration maps onto the avatar's
//   standing eyes, horizontally, facing the avatar's +X.

/** x_avatar = C x_xr: (x, y, z)_xr -> (-z, -x, y). A proper rotation (det 1). */
const C_QUAT = (() => {
  // C = [[0,0,-1],[-1,0,0],[0,1,0]] as a quaternion (w, x, y, z)
  const m = [0, 0, -1, -1, 0, 0, 0, 1, 0];
  const w = Math.sqrt(Math.max(0, 1 + m[0] + m[4] + m[8])) / 2;
  return [w, (m[7] - m[5]) / (4 * w), (m[2] - m[6]) / (4 * w), (m[3] - m[1]) / (4 * w)];
})();

/**
 * Hamilton product a b, quaternions (w, x, y, z).
 * @param {ArrayLike<number>} a
 * @param {ArrayLike<number>} b
 * @returns {number[]}
 */
export function quatMul(a, b) {
  return [
    a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
    a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
    a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
    a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
  ];
}

/** @param {ArrayLike<number>} q */
const conj = (q) => [q[0], -q[1], -q[2], -q[3]];

/** @param {number} yaw [rad] about +Z */
const yawQuat = (yaw) => [Math.cos(yaw / 2), 0, 0, Math.sin(yaw / 2)];

/**
 * An XR position (x, y, z) in the avatar's axes.
 * @param {ArrayLike<number>} p
 */
export function xrToAvatarPos(p) {
  return [-p[2], -p[0], p[1]];
}

/**
 * An XR orientation (x, y, z, w as WebXR's DOMPointReadOnly has it) in the avatar's axes
 * as (w, x, y, z): C q C^-1, so that a device held level and facing -Z maps to identity.
 * @param {{x: number, y: number, z: number, w: number}} o
 */
export function xrToAvatarQuat(o) {
  return quatMul(quatMul(C_QUAT, [o.w, o.x, o.y, o.z]), conj(C_QUAT));
}

/**
 * The grip's orientation in each hand bone's frame. The avatar's hand bones are world
 * aligned at the T pose: palm down, thumb forward (+X), fingers out along +Y (left) or -Y
 * (right). WebXR's grip space has -Z along a held rod toward the thumb and +X out of the
 * back of the right hand (the palm of the left), +Y implied. Fingers curled round a rod,
 * palm down, thumb forward: the right grip's axes are (+Z, +Y, -X) of the hand bone, a
 * turn of -90 deg about Y; the left's (-Z, -Y, -X), a half turn about (1, 0, -1).
 */
const GRIP_IN_HAND = {
  left: [0, Math.SQRT1_2, 0, -Math.SQRT1_2],
  right: [Math.SQRT1_2, 0, -Math.SQRT1_2, 0],
};

/**
 * A controller's grip orientation (WebXR x, y, z, w) as its hand bone's orientation in the
 * avatar's axes (w, x, y, z): C q G^-1, G the grip in the hand's frame. Without it a grip
 * held level and forward read as the T pose's sideways hand, and the hand's orientation
 * task pulled the palm 6-9 cm off its position target.
 * @param {"left" | "right"} hand
 * @param {{x: number, y: number, z: number, w: number}} o
 */
export function gripToHandQuat(hand, o) {
  return quatMul(quatMul(C_QUAT, [o.w, o.x, o.y, o.z]), conj(GRIP_IN_HAND[hand]));
}

/**
 * The yaw [rad] of an avatar-frame orientation (w, x, y, z): where its +X (forward) points,
 * robust to looking down (forward plus up, as ik.js does).
 * @param {ArrayLike<number>} q
 */
export function yawOf(q) {
  const [w, x, y, z] = q;
  const fx = 1 - 2 * (y * y + z * z) + 2 * (x * z + w * y);
  const fy = 2 * (x * y + w * z) + 2 * (y * z - w * x);
  return Math.atan2(fy, fx);
}

/**
 * @typedef {object} Calibration
 * @property {number} scale avatar eye height / performer eye height
 * @property {number[]} origin (3) the performer's head at calibration, avatar axes [m]
 * @property {number} yaw [rad] the performer's heading at calibration
 * @property {number[]} eye (3) the avatar's standing eyes [m]
 */

/**
 * A calibration from one standing head pose (avatar axes) and the avatar's standing eyes.
 * @param {number[]} headPos (3) [m], z above the floor
 * @param {number[]} headQuat (4)
 * @param {number[]} avatarEye (3) [m]
 * @returns {Calibration}
 */
export function calibrate(headPos, headQuat, avatarEye) {
  if (!(headPos[2] > 0.5 && headPos[2] < 2.6)) {
    throw new RangeError(`an eye height of ${headPos[2].toFixed(2)} m: stand up straight to calibrate`);
  }
  return { scale: avatarEye[2] / headPos[2], origin: [...headPos], yaw: yawOf(headQuat), eye: [...avatarEye] };
}

/**
 * One device pose (avatar axes) under a calibration: into the avatar's standing frame.
 * @param {Calibration} c
 * @param {number[]} p (3) [m]
 * @param {number[]} q (4)
 * @returns {{pos: number[], quat: number[]}}
 */
export function applyCalibration(c, p, q) {
  const cy = Math.cos(-c.yaw);
  const sy = Math.sin(-c.yaw);
  const dx = p[0] - c.origin[0];
  const dy = p[1] - c.origin[1];
  return {
    pos: [
      c.eye[0] + c.scale * (cy * dx - sy * dy),
      c.eye[1] + c.scale * (sy * dx + cy * dy),
      c.scale * p[2],
    ],
    quat: quatMul(yawQuat(-c.yaw), q),
  };
}
