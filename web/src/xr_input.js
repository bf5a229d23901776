// The headset: a WebXR `immersive-vr` session on `local-floor`, read once per XR frame into
// a three-point sample in the avatar's axes (xr_mapping.js), the right trigger as k_stiff,
// and haptic pulses on a controller.

import { xrToAvatarPos, xrToAvatarQuat } from "./xr_mapping.js";

/** k_stiff from an analog trigger in [0, 1]: 1 at rest, 9 fully pressed (the HID client's map). */
export function kStiffFromTrigger(/** @type {number} */ value) {
  return 1 + 8 * Math.min(1, Math.max(0, value));
}

/**
 * @typedef {object} XrReading device poses in the avatar's axes, uncalibrated
 * @property {number[]} headPos
 * @property {number[]} headQuat
 * @property {{pos: number[], quat: number[]} | null} left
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
  const t = viewer.transform;
  /** @type {XrReading} */
  const out = {
    headPos: xrToAvatarPos([t.position.x, t.position.y, t.position.z]),
    headQuat: xrToAvatarQuat(t.orientation),
    left: null,
    right: null,
    trigger: 0,
  };
  for (const source of frame.session.inputSources) {
    const hand = source.handedness;
    if (hand !== "left" && hand !== "right") continue;
    const pose = source.gripSpace ? frame.getPose(source.gripSpace, space) : null;
    if (pose) {
      const p = pose.transform;
      out[hand] = {
        pos: xrToAvatarPos([p.position.x, p.position.y, p.position.z]),
        quat: xrToAvatarQuat(p.orientation),
      };
    }
    if (hand === "right" && source.gamepad && source.gamepad.buttons.length) {
      out.trigger = source.gamepad.buttons[0].value;
    }
  }
  return out;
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
