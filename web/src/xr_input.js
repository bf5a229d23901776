// The headset: a WebXR `immersive-vr` session on `local-floor`, read once per XR frame into
// a three-point sample in the avatar's axes (xr_mapping.js), calibrated, the right trigger
// as k_stiff, and haptic pulses on a controller.

import { applyCalibration, calibrate, gripToHandQuat, xrToAvatarPos, xrToAvatarQuat } from "./xr_mapping.js";

/** @typedef {import("./xr_mapping.js").Calibration} Calibration */
/** @typedef {import("./ik.js").ThreePointSample} ThreePointSample */

/** k_stiff from an analog trigger in [0, 1]: 1 at rest, 9 fully pressed (the HID client's map). */
export function kStiffFromTrigger(/** @type {number} */ value) {
  return 1 + 8 * Math.min(1, Math.max(0, value));
}

/**
 * @typedef {object} XrReading device poses in the avatar's axes, uncalibrated
 * @property {number[]} headPos the eyes
 * @property {number[]} headQuat
 * @property {{pos: number[], quat: number[]} | null} left the grip (the palm) and the
 *   orientation of the hand bone holding it (xr_mapping.js gripToHandQuat)
 * @property {{pos: number[], quat: number[]} | null} right
 * @property {number} trigger the right trigger [0, 1]
 */

/**
 * Whether this browser offers immersive VR.
 * @returns {Promise<boolean>}
 */
export async function vrSupported() {
  const xr = /** @type {any} */ (navigator).xr;
  if (!xr) return false;
  try {
    return await xr.isSessionSupported("immersive-vr");
  } catch {
    return false;
  }
}

/**
 * Ask for an immersive-vr session with a local-floor space (call it from a click).
 * @returns {Promise<any>} the XRSession
 */
export async function startSession() {
  const xr = /** @type {any} */ (navigator).xr;
  return xr.requestSession("immersive-vr", { requiredFeatures: ["local-floor"] });
}

/**
 * One XR frame's devices.
 * @param {any} frame XRFrame
 * @param {any} space the local-floor XRReferenceSpace
 * @returns {XrReading | null} null while the headset is not tracked
 */
export function readFrame(frame, space) {
  const viewer = frame.getViewerPose(space);
  if (!viewer) return null;
  /** @type {XrPoses} */
  const poses = { head: viewer.transform, left: null, right: null, trigger: 0 };
  for (const source of frame.session.inputSources) {
    const hand = source.handedness;
    if (hand !== "left" && hand !== "right") continue;
    const pose = source.gripSpace ? frame.getPose(source.gripSpace, space) : null;
    if (pose) poses[hand] = pose.transform;
    if (hand === "right" && source.gamepad && source.gamepad.buttons.length) {
      poses.trigger = source.gamepad.buttons[0].value;
    }
  }
  return readPoses(poses);
}

/**
 * @typedef {{position: {x: number, y: number, z: number}, orientation: {x: number, y: number, z: number, w: number}}} XrPose
 *   an XRRigidTransform's fields (local-floor)
 * @typedef {object} XrPoses what one XR frame tracks
 * @property {XrPose} head the viewer
 * @property {XrPose | null} left the left grip
 * @property {XrPose | null} right
 * @property {number} [trigger] the right trigger [0, 1]
 */

/**
 * WebXR poses in the avatar's axes: the head as it is, each grip as the pose of the palm
 * and hand bone holding it.
 * @param {XrPoses} poses
 * @returns {XrReading}
 */
export function readPoses(poses) {
  const p = poses.head.position;
  /** @type {XrReading} */
  const out = {
    headPos: xrToAvatarPos([p.x, p.y, p.z]),
    headQuat: xrToAvatarQuat(poses.head.orientation),
    left: null,
    right: null,
    trigger: poses.trigger ?? 0,
  };
  for (const hand of /** @type {const} */ (["left", "right"])) {
    const g = poses[hand];
    if (g) out[hand] = { pos: xrToAvatarPos([g.position.x, g.position.y, g.position.z]), quat: gripToHandQuat(hand, g.orientation) };
  }
  return out;
}

/**
 * One reading as the IK's sample, in the avatar's standing frame under a calibration
 * (taken from this reading where `calibration` is null: the performer stands up
 * straight); an untracked controller's hand stays where the standing pose has it.
 * @param {XrReading} r
 * @param {Calibration | null} calibration
 * @param {ThreePointSample} standing the avatar's standing sample (ik.js)
 * @returns {{sample: ThreePointSample, calibration: Calibration}}
 */
export function calibratedSample(r, calibration, standing) {
  const c = calibration ?? calibrate(r.headPos, r.headQuat, standing.headPos);
  const head = applyCalibration(c, r.headPos, r.headQuat);
  const left = r.left ? applyCalibration(c, r.left.pos, r.left.quat) : { pos: standing.leftPos, quat: standing.leftQuat };
  const right = r.right ? applyCalibration(c, r.right.pos, r.right.quat) : { pos: standing.rightPos, quat: standing.rightQuat };
  return {
    sample: { headPos: head.pos, headQuat: head.quat, leftPos: left.pos, leftQuat: left.quat, rightPos: right.pos, rightQuat: right.quat },
    calibration: c,
  };
}

/**
 * WebXR poses straight to the IK's sample (readPoses, then calibratedSample).
 * @param {XrPoses} poses
 * @param {Calibration | null} calibration
 * @param {ThreePointSample} standing
 */
export function sampleFromXr(poses, calibration, standing) {
  return calibratedSample(readPoses(poses), calibration, standing);
}

/**
 * A haptic pulse on one controller; -> whether one was requested.
 * @param {any} session XRSession
 * @param {"left" | "right"} hand
 * @param {number} strength [0, 1]
 * @param {number} durationMs
 */
export function pulse(session, hand, strength, durationMs) {
  for (const source of session.inputSources) {
    if (source.handedness !== hand || !source.gamepad) continue;
    const actuator = source.gamepad.hapticActuators?.[0];
    if (actuator && typeof actuator.pulse === "function") {
      actuator.pulse(strength, durationMs);
      return true;
    }
  }
  return false;
}
