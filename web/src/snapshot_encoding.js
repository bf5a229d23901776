// The avatars of a Snapshot: fixed point, predicted from the previous snapshots of the same
// connection, Rice-coded (docs/protocol.md, section 4.3). A port of
// pliant.shared.protocol.snapshot_encoding (the decoding half).
//
// mode 0, key:  root position against 0, other positions against the root's, quaternions
//               against 0;
// mode 1:       everything against the player's previous frame in this stream;
// mode 2:       everything against 2 f[-1] - f[-2];
// mode 3:       everything against 3 f[-1] - 3 f[-2] + f[-3].
// An avatar sent `coarse` (1..3) is on a grid 2^coarse coarser (position_bits - coarse,
// quaternion_bits - coarse); its deltas refer to frames of the same coarseness.
// Groups: root position (3), other positions (3 (nb - 1)), quaternions (4 nb).

import { bodyUnits, maskedDecode } from "./masked.js";
import { ProtocolError, unzigzag } from "./rice.js";
import { MAX_FIXED } from "./upstream_encoding.js";

export const KEY = 0;
export const DELTA1 = 1;
export const DELTA2 = 2;
export const DELTA3 = 3;
export const MAX_MODE = DELTA3;
export const MAX_COARSE = 3;

/**
 * @typedef {object} SnapshotEncoding
 * @property {number} position_bits 4..16, default 10 (2^-10 m steps)
 * @property {number} quaternion_bits 8..15, default 11
 */

/**
 * One avatar's quantised state: integers, stored in Float64Arrays (exact below 2^53).
 * @typedef {object} Frame
 * @property {number} nb body count
 * @property {Float64Array} positions (nb * 3) quantised positions, row-major
 * @property {Float64Array} quaternions (nb * 4) quantised quaternions, row-major
 * @property {number} coarse the grid: 2^-(bits - coarse)
 */

/**
 * @param {SnapshotEncoding | null} a
 * @param {SnapshotEncoding | null} b
 */
function sameEncoding(a, b) {
  return (
    a !== null &&
    b !== null &&
    a.position_bits === b.position_bits &&
    a.quaternion_bits === b.quaternion_bits
  );
}

/**
 * The last three quantised frames of each player, as one end of a snapshot stream holds them
 * (a port of the Python SnapshotHistory). Keep one per connection; start a new one on
 * every reconnect.
 */
export class SnapshotHistory {
  constructor() {
    /** @type {SnapshotEncoding | null} */
    this._encoding = null;
    /** @type {Map<number, Frame[]>} */
    this._frames = new Map();
  }

  /**
   * The frames a delta may use: 0 to 3, oldest first.
   * @param {number} playerId
   * @param {SnapshotEncoding} encoding
   * @param {number} nb
   * @param {number} [coarse]
   * @returns {Frame[]}
   */
  previous(playerId, encoding, nb, coarse = 0) {
    if (!sameEncoding(encoding, this._encoding)) return [];
    const frames = this._frames.get(playerId) ?? [];
    const last = frames[frames.length - 1];
    if (last && (last.nb !== nb || last.coarse !== coarse)) return [];
    return frames;
  }

  /**
   * Record the frames of one snapshot (after it decoded whole).
   * @param {SnapshotEncoding} encoding
   * @param {boolean} full
   * @param {Map<number, Frame>} frames
   * @param {number[]} left
   */
  commit(encoding, full, frames, left) {
    if (full || !sameEncoding(encoding, this._encoding)) {
      this._frames = new Map();
      this._encoding = { ...encoding };
    }
    for (const [playerId, frame] of frames) {
      let old = this._frames.get(playerId) ?? [];
      const last = old[old.length - 1];
      if (last && (last.nb !== frame.nb || last.coarse !== frame.coarse)) old = [];
      this._frames.set(playerId, [...old.slice(-(MAX_MODE - 1)), frame]);
    }
    for (const playerId of left) this._frames.delete(playerId);
  }

  /** @returns {number[]} the players with frames, ascending */
  players() {
    return [...this._frames.keys()].sort((a, b) => a - b);
  }

  /** Forget everything (a new connection). */
  reset() {
    this._encoding = null;
    this._frames = new Map();
  }
}

/**
 * @param {number} nb
 * @returns {number[]}
 */
function groups(nb) {
  return [3, 3 * (nb - 1), 4 * nb];
}

/** Weights of f[-1], f[-2], ... per delta mode: constant, linear, quadratic extrapolation. */
const WEIGHTS = [[], [1], [2, -1], [3, -3, 1]];

/**
 * The prediction of `mode` from the last frames (previous[-1] the newest).
 * @param {Frame[]} previous
 * @param {number} mode
 * @param {number} nb
 * @returns {[Float64Array, Float64Array]}
 */
function prediction(previous, mode, nb) {
  const p = new Float64Array(nb * 3);
  const q = new Float64Array(nb * 4);
  WEIGHTS[mode].forEach((w, i) => {
    const f = previous[previous.length - 1 - i];
    for (let j = 0; j < p.length; j++) p[j] += w * f.positions[j];
    for (let j = 0; j < q.length; j++) q[j] += w * f.quaternions[j];
  });
  return [p, q];
}

/**
 * Decode one avatar's Rice block; `previous` must hold at least `mode` frames.
 * @param {Uint8Array} payload
 * @param {number} nb
 * @param {number} mode 0, 1 or 2
 * @param {SnapshotEncoding} encoding
 * @param {Frame[]} previous
 * @param {number} [coarse] 0..3
 * @returns {Frame}
 */
export function decodeAvatar(payload, nb, mode, encoding, previous, coarse = 0) {
  if (previous.length < mode) {
    throw new ProtocolError(
      "malformed",
      `Snapshot.bodies: mode ${mode} delta without a previous frame`,
    );
  }
  const coded = maskedDecode(payload, groups(nb), bodyUnits(nb), 2 * nb, "Snapshot.bodies");
  const residual = coded.map(unzigzag);
  const [p, q] = prediction(previous, mode, nb);
  for (let i = 0; i < 3 * nb; i++) p[i] += residual[i];
  if (mode === KEY) for (let i = 3; i < 3 * nb; i++) p[i] += p[i % 3];
  for (let i = 0; i < 4 * nb; i++) q[i] += residual[3 * nb + i];
  for (let i = 0; i < p.length; i++) {
    if (Math.abs(p[i]) >= MAX_FIXED) {
      throw new ProtocolError("out_of_range", "Snapshot.bodies: position out of range");
    }
  }
  const qmax = 2 * 2 ** (encoding.quaternion_bits - coarse);
  for (let i = 0; i < q.length; i++) {
    if (Math.abs(q[i]) > qmax) {
      throw new ProtocolError("out_of_range", "Snapshot.bodies: quaternion out of range");
    }
  }
  return { nb, positions: p, quaternions: q, coarse };
}

/**
 * A frame in SI units, on the quantisation grid.
 * @param {Frame} frame
 * @param {SnapshotEncoding} encoding
 * @returns {{positions: Float64Array, quaternions: Float64Array}}
 */
export function frameToFloat(frame, encoding) {
  const ps = 2 ** (encoding.position_bits - frame.coarse);
  const qs = 2 ** (encoding.quaternion_bits - frame.coarse);
  return {
    positions: frame.positions.map((x) => x / ps),
    quaternions: frame.quaternions.map((x) => x / qs),
  };
}
