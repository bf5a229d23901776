// The arrays of an Upstream batch: fixed point, predicted along time, Rice-coded
// (docs/protocol.md, section 4.2). A port of pliant.shared.protocol.upstream_encoding:
// `pack` (the performer page's batches) and `unpack` write and read the same blocks as the
// Python functions of those names.

import { columns, maskedDecode, maskedEncode } from "./masked.js";
import { ProtocolError, unzigzag, zigzag } from "./rice.js";

/** Quantised samples must satisfy |q| < MAX_FIXED (2^24). */
export const MAX_FIXED = 2 ** 24;
export const MIN_BITS = 0;
export const MAX_BITS = 20;

/**
 * @typedef {object} UpstreamEncoding
 * @property {number} target_bits
 * @property {number} torque_bits
 * @property {number} velocity_bits
 * @property {number} stiffness_bits
 * @property {number} order 0, 1 or 2
 */

/**
 * Quantised rows of one array: integers in a Float64Array, row-major.
 * @typedef {object} Rows
 * @property {number} rows
 * @property {number} cols
 * @property {Float64Array} data (rows * cols)
 */

/**
 * [order, target_bits, torque_bits, velocity_bits, stiffness_bits] -> UpstreamEncoding,
 * checked as the Python constructor checks it.
 * @param {unknown[]} values
 * @returns {UpstreamEncoding}
 */
export function upstreamEncodingFromWire(values) {
  const [order, target_bits, torque_bits, velocity_bits, stiffness_bits] = values;
  /** @type {Record<string, unknown>} */
  const e = { target_bits, torque_bits, velocity_bits, stiffness_bits, order };
  for (const name of ["target_bits", "torque_bits", "velocity_bits", "stiffness_bits"]) {
    const v = e[name];
    if (!Number.isInteger(v)) {
      throw new ProtocolError("bad_type", `UpstreamEncoding.${name} must be an int`);
    }
    if (/** @type {number} */ (v) < MIN_BITS || /** @type {number} */ (v) > MAX_BITS) {
      throw new ProtocolError(
        "out_of_range",
        `UpstreamEncoding.${name}=${v} outside ${MIN_BITS}..${MAX_BITS}`,
      );
    }
  }
  if (!Number.isInteger(order)) {
    throw new ProtocolError("bad_type", "UpstreamEncoding.order must be an int");
  }
  if (/** @type {number} */ (order) < 0 || /** @type {number} */ (order) > 2) {
    throw new ProtocolError("out_of_range", `UpstreamEncoding.order=${order} not 0..2`);
  }
  return /** @type {UpstreamEncoding} */ (/** @type {unknown} */ (e));
}

/**
 * @param {UpstreamEncoding | null} a
 * @param {UpstreamEncoding | null} b
 */
function sameEncoding(a, b) {
  return (
    a !== null &&
    b !== null &&
    a.order === b.order &&
    a.target_bits === b.target_bits &&
    a.torque_bits === b.torque_bits &&
    a.velocity_bits === b.velocity_bits &&
    a.stiffness_bits === b.stiffness_bits
  );
}

/**
 * The default encoding, as the Python UpstreamEncoding() has it: targets 2^-11, torques
 * 2^-4 N m, target velocities 2^-7, k_stiff 2^-8, second-order prediction.
 * @returns {UpstreamEncoding}
 */
export function defaultUpstreamEncoding() {
  return { target_bits: 11, torque_bits: 4, velocity_bits: 7, stiffness_bits: 8, order: 2 };
}

/**
 * @param {UpstreamEncoding} e
 * @returns {number[]} [order, target_bits, torque_bits, velocity_bits, stiffness_bits]
 */
export function upstreamEncodingToWire(e) {
  return [e.order, e.target_bits, e.torque_bits, e.velocity_bits, e.stiffness_bits];
}

/**
 * floor(x * 2^bits + 0.5), checked to lie within +-MAX_FIXED (the Python `quantise`).
 * @param {ArrayLike<number>} x
 * @param {number} bits
 * @param {string} field
 * @returns {Float64Array} integers
 */
export function quantise(x, bits, field) {
  const scale = 2 ** bits;
  const q = new Float64Array(x.length);
  for (let i = 0; i < x.length; i++) {
    q[i] = Math.floor(x[i] * scale + 0.5);
    if (!(Math.abs(q[i]) < MAX_FIXED)) {
      throw new ProtocolError("out_of_range", `${field}: |value| must be below ${MAX_FIXED / scale}`);
    }
  }
  return q;
}

/**
 * Encode x (n * k values, row-major) with step 2^-bits and time prediction `order`,
 * continuing from the stream's quantised tail `previous` if given (a delta batch).
 * @param {ArrayLike<number>} x (n * k)
 * @param {number} n records
 * @param {number} k values per record
 * @param {number} bits
 * @param {number} order
 * @param {string} field
 * @param {Rows | null} previous
 * @returns {{block: Uint8Array, tail: Rows}} the Rice block and the last two quantised rows
 */
export function pack(x, n, k, bits, order, field, previous = null) {
  const q = quantise(x, bits, field);
  const prev = historyRows(previous, order, k);
  const total = prev.rows + n;
  const seq = new Float64Array(total * k);
  seq.set(prev.data, 0);
  seq.set(q, prev.rows * k);
  const r = residuals({ rows: total, cols: k, data: seq }, order).slice(prev.rows * k);
  const block = maskedEncode(Array.from(r, zigzag), groups(n, k, order, prev.rows), columns(n, k), k);
  const tailRows = Math.min(2, total);
  return { block, tail: { rows: tailRows, cols: k, data: seq.slice((total - tailRows) * k) } };
}

/**
 * Row i minus its prediction of order min(i, order) from the rows before it.
 * @param {Rows} s
 * @param {number} order
 * @returns {Float64Array}
 */
function residuals(s, order) {
  const { rows, cols, data } = s;
  const r = data.slice();
  for (let i = 1; i < rows; i++) {
    for (let j = 0; j < cols; j++) {
      const x = data[i * cols + j];
      const a = data[(i - 1) * cols + j];
      if (order >= 2 && i >= 2) r[i * cols + j] = x - 2 * a + data[(i - 2) * cols + j];
      else if (order >= 1) r[i * cols + j] = x - a;
    }
  }
  return r;
}

/**
 * Inverse of `residuals`.
 * @param {Float64Array} r (rows * cols)
 * @param {number} rows
 * @param {number} cols
 * @param {number} order
 * @returns {Float64Array}
 */
function integrate(r, rows, cols, order) {
  const s = r.slice();
  if (order === 0) return s;
  for (let j = 0; j < cols; j++) {
    let d = 0; // the running first difference (order 2)
    for (let i = 1; i < rows; i++) {
      const k = i * cols + j;
      if (order === 1) {
        s[k] = s[k - cols] + r[k];
      } else {
        d += r[k];
        s[k] = s[k - cols] + d;
      }
    }
  }
  return s;
}

/**
 * @param {number} n
 * @param {number} k
 * @param {number} order
 * @param {number} history rows of history used
 * @returns {number[]}
 */
function groups(n, k, order, history) {
  const head = Math.max(0, Math.min(n, order - history));
  return [...Array(head).fill(k), (n - head) * k];
}

/**
 * The history rows a batch of prediction `order` uses.
 * @param {Rows | null} previous
 * @param {number} order
 * @param {number} k
 * @returns {Rows}
 */
function historyRows(previous, order, k) {
  if (previous === null || order === 0) return { rows: 0, cols: k, data: new Float64Array(0) };
  const rows = Math.min(order, previous.rows);
  return { rows, cols: k, data: previous.data.slice((previous.rows - rows) * k) };
}

/**
 * Decode one array of a batch: (n, k) values on the 2^-bits grid, row-major, and the last
 * two quantised rows of the stream for the next batch.
 * @param {Uint8Array} data the Rice block
 * @param {number} n records
 * @param {number} k values per record
 * @param {number} bits
 * @param {number} order
 * @param {string} field
 * @param {Rows | null} previous the stream's tail (delta batches), or null
 * @returns {{values: Float64Array, tail: Rows}}
 */
export function unpack(data, n, k, bits, order, field, previous = null) {
  const prev = historyRows(previous, order, k);
  const sizes = groups(n, k, order, prev.rows);
  const r = maskedDecode(data, sizes, columns(n, k), k, field).map(unzigzag);
  const all = new Float64Array((prev.rows + n) * k);
  all.set(residuals(prev, order), 0);
  all.set(r, prev.rows * k);
  const seq = integrate(all, prev.rows + n, k, order);
  for (let i = 0; i < seq.length; i++) {
    if (Math.abs(seq[i]) >= MAX_FIXED) {
      throw new ProtocolError("out_of_range", `${field}: value outside the fixed-point range`);
    }
  }
  const scale = 2 ** bits;
  const values = seq.slice(prev.rows * k).map((x) => x / scale);
  const total = prev.rows + n;
  const tailRows = Math.min(2, total);
  const tail = { rows: tailRows, cols: k, data: seq.slice((total - tailRows) * k) };
  return { values, tail };
}

/**
 * The end of the last batch of one Upstream stream (a port of the Python UpstreamHistory).
 */
export class UpstreamHistory {
  constructor() {
    /** @type {number | null} */
    this._nextStep = null;
    /** @type {UpstreamEncoding | null} */
    this._encoding = null;
    /** @type {Map<string, Rows>} */
    this._tails = new Map();
  }

  /**
   * The tails a batch starting at `firstStep` with arrays of `widths` may use, or null.
   * @param {number} firstStep
   * @param {UpstreamEncoding} encoding
   * @param {Map<string, number>} widths array name -> values per record
   * @returns {Map<string, Rows> | null}
   */
  previous(firstStep, encoding, widths) {
    if (firstStep !== this._nextStep || !sameEncoding(encoding, this._encoding)) return null;
    if (widths.size !== this._tails.size) return null;
    for (const [name, k] of widths) {
      const tail = this._tails.get(name);
      if (tail === undefined || tail.cols !== k) return null;
    }
    return this._tails;
  }

  /**
   * @param {number} nextStep
   * @param {UpstreamEncoding} encoding
   * @param {Map<string, Rows>} tails
   */
  commit(nextStep, encoding, tails) {
    this._nextStep = nextStep;
    this._encoding = { ...encoding };
    this._tails = new Map(tails);
  }

  reset() {
    this._nextStep = null;
    this._encoding = null;
    this._tails = new Map();
  }
}
