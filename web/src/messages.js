// The messages of the Pliant wire protocol, version 3 (docs/protocol.md): their names,
// limits and field checks, as pliant.shared.protocol.messages has them. Messages are plain
// objects with the Python dataclasses' field names plus `t`, the type name; the bytes are
// codec.js's business.

import {
  checkChoice,
  checkHexHash,
  checkInt,
  checkJson,
  checkOptStr,
  checkStr,
  checkValues,
  isMap,
} from "./checks.js";
import { ProtocolError } from "./rice.js";

export const PROTOCOL_VERSION = 3;
export const MODES = /** @type {const} */ (["full", "thin", "spectator"]);
export const METHODS = /** @type {const} */ (["PLIANT", "PD-WEAK", "PD-STRONG", "ONEWAY"]);
export const MESSAGE_TYPES = /** @type {const} */ ([
  "Hello",
  "Welcome",
  "Refuse",
  "Upstream",
  "Snapshot",
  "Ping",
  "Pong",
  "Error",
  "Bye",
]);

export const MAX_NAME = 32;
export const MAX_TEXT = 1024;
export const MAX_ID = 64;
export const MAX_TOKEN = 1024;
export const MAX_MJCF = 200_000;
export const MAX_DOF = 256;
export const MAX_RECORDS = 64;
export const MAX_BODIES = 64;
export const MAX_AVATARS = 64;
export const MAX_PROPS = 256;
export const MAX_CONTACTS = 1024;
export const MAX_PLAYER_ID = 65535;
export const MAX_STEP = 2 ** 53;

// --- message types (JSDoc) ---------------------------------------------------------------

/**
 * @typedef {import("./snapshot_encoding.js").SnapshotEncoding} SnapshotEncoding
 * @typedef {import("./upstream_encoding.js").UpstreamEncoding} UpstreamEncoding
 *
 * @typedef {object} Hello
 * @property {"Hello"} t
 * @property {number} protocol_version
 * @property {string} player_name
 * @property {Record<string, unknown> | null} avatar
 * @property {string | null} avatar_hash
 * @property {string | null} token
 * @property {"full" | "thin" | "spectator"} mode
 * @property {"PLIANT" | "PD-WEAK" | "PD-STRONG" | "ONEWAY"} method
 * @property {string | null} resume_id
 *
 * @typedef {object} Welcome
 * @property {"Welcome"} t
 * @property {number} player_id
 * @property {string} resume_id
 * @property {string} avatar_mjcf
 * @property {string} avatar_hash
 * @property {number} timestep [s]
 * @property {Record<string, Float64Array>} gains
 * @property {string[]} joint_names
 * @property {number} server_step
 * @property {number} server_time [s]
 * @property {number} snapshot_rate [Hz]
 * @property {Float64Array} torque_limits
 *
 * @typedef {object} AvatarBodies
 * @property {number} player_id
 * @property {Float64Array} positions (nb * 3) [m], row-major, world frame
 * @property {Float64Array} quaternions (nb * 4) (w, x, y, z), unit within the step
 *
 * @typedef {object} PropPose
 * @property {string} name
 * @property {Float64Array} position (3) [m]
 * @property {Float64Array} quaternion (4) (w, x, y, z)
 *
 * @typedef {object} ContactEvent
 * @property {number} player_id
 * @property {number} body index into that player's bodies
 * @property {number} force [N]
 * @property {[number, number, number]} position [m]
 *
 * @typedef {object} Snapshot
 * @property {"Snapshot"} t
 * @property {number} tick
 * @property {number} server_time [s]
 * @property {number | null} echo the client step last played into the receiving player's own avatar (null: a spectator, or none played yet)
 * @property {AvatarBodies[]} bodies
 * @property {PropPose[]} props
 * @property {ContactEvent[]} contacts
 * @property {boolean} full
 * @property {number[]} joined
 * @property {number[]} left
 * @property {SnapshotEncoding} encoding
 * @property {number[]} coarse per avatar of `bodies`, how much coarser it came (0..3); [] when all 0
 *
 * @typedef {object} Upstream
 * @property {"Upstream"} t
 * @property {number} first_step
 * @property {number} n records
 * @property {number} nq
 * @property {number} nv
 * @property {Float64Array} targets (n * nq), row-major
 * @property {Float64Array} k_stiff (n)
 * @property {Float64Array | null} torques (n * nv), row-major
 * @property {Float64Array | null} target_velocities (n * nq), row-major
 * @property {UpstreamEncoding} encoding
 *
 * @typedef {{t: "Refuse", code: string, message: string}} Refuse
 * @typedef {{t: "Ping", client_time: number}} Ping
 * @typedef {{t: "Pong", client_time: number, server_time: number}} Pong
 * @typedef {{t: "Error", code: string, message: string}} ErrorMessage
 * @typedef {{t: "Bye", reason: string}} Bye
 *
 * @typedef {Hello | Welcome | Refuse | Upstream | Snapshot | Ping | Pong | ErrorMessage | Bye} Message
 */

/**
 * The checks of the Python Hello constructor.
 * @param {Omit<Hello, "t">} m
 * @returns {Hello}
 */
export function checkHello(m) {
  checkInt(m.protocol_version, "Hello.protocol_version", 0, 2 ** 31);
  checkStr(m.player_name, "Hello.player_name", 1, MAX_NAME, true);
  checkChoice(m.mode, "Hello.mode", MODES);
  if (m.mode === "spectator") {
    if (m.avatar !== null || m.avatar_hash !== null) {
      throw new ProtocolError("malformed", "a spectator's Hello has no avatar");
    }
  } else if ((m.avatar === null) === (m.avatar_hash === null)) {
    throw new ProtocolError("malformed", "Hello needs exactly one of avatar and avatar_hash");
  }
  if (m.avatar !== null) {
    if (!isMap(m.avatar)) throw new ProtocolError("bad_type", "Hello.avatar must be a map");
    checkJson(m.avatar, "Hello.avatar");
  }
  if (m.avatar_hash !== null) checkHexHash(m.avatar_hash, "Hello.avatar_hash");
  checkOptStr(m.token, "Hello.token", 0, MAX_TOKEN);
  checkChoice(m.method, "Hello.method", METHODS);
  checkOptStr(m.resume_id, "Hello.resume_id", 1, MAX_ID);
  return { t: "Hello", ...m };
}


/** The range of k_stiff, the main gains' multiplier (pliant.shared.config). */
export const K_STIFF_RANGE = /** @type {const} */ ([1, 9]);

/**
 * The checks of the Python Upstream constructor, on flat row-major arrays: n records
 * (the length of k_stiff), nq targets and nv torques each.
 * @param {object} m
 * @param {number} m.first_step the client's tracking step of record 0
 * @param {number} m.nq
 * @param {number} m.nv 0 without torques (thin mode)
 * @param {ArrayLike<number>} m.targets (n * nq) [rad | m]
 * @param {ArrayLike<number>} m.k_stiff (n) in [1, 9]
 * @param {ArrayLike<number> | null} m.torques (n * nv) [N m | N], or null
 * @param {ArrayLike<number> | null} m.target_velocities (n * nq) [rad/s | m/s], or null
 * @returns {number} n
 */
export function checkUpstream(m) {
  checkInt(m.first_step, "Upstream.first_step", 0, MAX_STEP);
  const n = m.k_stiff.length;
  if (n > MAX_RECORDS) throw new ProtocolError("too_large", `Upstream has ${n} records, max ${MAX_RECORDS}`);
  checkInt(m.nq, "Upstream.nq", 1, MAX_DOF);
  if (n === 0 || m.targets.length !== n * m.nq) {
    throw new ProtocolError("bad_shape", `Upstream.targets has ${m.targets.length} values for ${n} x ${m.nq}`);
  }
  checkValues(m.targets, "Upstream.targets");
  checkValues(m.k_stiff, "Upstream.k_stiff", ...K_STIFF_RANGE);
  if (m.torques !== null) {
    checkInt(m.nv, "Upstream.nv", 1, MAX_DOF);
    if (m.torques.length !== n * m.nv) {
      throw new ProtocolError("bad_shape", `Upstream.torques has ${m.torques.length} values for ${n} x ${m.nv}`);
    }
    checkValues(m.torques, "Upstream.torques");
  } else if (m.nv !== 0) {
    throw new ProtocolError("bad_shape", "Upstream: nv > 0 without torques");
  }
  if (m.target_velocities !== null) {
    if (m.target_velocities.length !== n * m.nq) {
      throw new ProtocolError("bad_shape", "Upstream.target_velocities must have n x nq values");
    }
    checkValues(m.target_velocities, "Upstream.target_velocities");
  }
  return n;
}
