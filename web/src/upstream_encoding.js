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
/** A column's bits (the array's plus its offset) lie in COLUMN_MIN_BITS..MAX_BITS. */
export const COLUMN_MIN_BITS = -8;

/**
 * The Python UpstreamEncoding: steps 2^-bits per array (plus, since protocol version 3,
 * an offset per column where `*_offsets` is not empty) and prediction orders.
 * @typedef {object} UpstreamEncoding
 * @property {number} target_bits
 * @property {number} torque_bits
 * @property {number} velocity_bits
 * @property {number} stiffness_bits
 * @property {number} order 0, 1 or 2 (targets and k_stiff)
 * @property {number} [torque_order] default `order`
 * @property {number} [velocity_order] default `order`
 * @property {number[]} [target_offsets] one per column, or empty
 * @property {number[]} [torque_offsets]
 * @property {number[]} [velocity_offsets]
 */

/**
 * Quantised rows of one array: integers in a Float64Array, row-major.
 * @typedef {object} Rows
 * @property {number} rows
 * @property {number} cols
 * @property {Float64Array} data (rows * cols)
 */

/**
 * @param {unknown} v
 * @param {string} name
 * @param {number} lo
 * @param {number} hi
 */
function checkEncodingInt(v, name, lo, hi) {
  if (!Number.isInteger(v)) {
    throw new ProtocolError("bad_type", `UpstreamEncoding.${name} must be an int`);
  }
  if (/** @type {number} */ (v) < lo || /** @type {number} */ (v) > hi) {
    throw new ProtocolError("out_of_range", `UpstreamEncoding.${name}=${v} outside ${lo}..${hi}`);
  }
  return /** @type {number} */ (v);
}

/**
 * An UpstreamEncoding with every field set and checked, as the Python constructor checks it.
 * @param {UpstreamEncoding} e
 * @returns {Required<UpstreamEncoding>}
 */
export function checkedUpstreamEncoding(e) {
  for (const name of ["target_bits", "torque_bits", "velocity_bits", "stiffness_bits"]) {
    checkEncodingInt(/** @type {Record<string, unknown>} */ (e)[name], name, MIN_BITS, MAX_BITS);
  }
  checkEncodingInt(e.order, "order", 0, 2);
  const out = {
    target_bits: e.target_bits,
    torque_bits: e.torque_bits,
    velocity_bits: e.velocity_bits,
    stiffness_bits: e.stiffness_bits,
    order: e.order,
    torque_order: checkEncodingInt(e.torque_order ?? e.order, "torque_order", 0, 2),
    velocity_order: checkEncodingInt(e.velocity_order ?? e.order, "velocity_order", 0, 2),
    target_offsets: Array.from(e.target_offsets ?? []),
    torque_offsets: Array.from(e.torque_offsets ?? []),
    velocity_offsets: Array.from(e.velocity_offsets ?? []),
  };
  for (const [name, base] of /** @type {[string, number][]} */ ([
    ["target_offsets", out.target_bits],
    ["torque_offsets", out.torque_bits],
    ["velocity_offsets", out.velocity_bits],
  ])) {
    const offsets = /** @type {number[]} */ (/** @type {Record<string, unknown>} */ (out)[name]);
    if (offsets.length > 256) throw new ProtocolError("too_large", `UpstreamEncoding.${name}: > 256`);
    for (const o of offsets) checkEncodingInt(o, name, COLUMN_MIN_BITS - base, MAX_BITS - base);
  }
  return out;
}

/**
 * [order, target_bits, torque_bits, velocity_bits, stiffness_bits] (and, since version 3,
 * torque_order, velocity_order) and the `column_bits` (three int8 byte strings, or null)
 * -> UpstreamEncoding, checked as the Python constructor checks it.
 * @param {unknown[]} values
 * @param {Uint8Array[] | null} [offsets]
 * @returns {Required<UpstreamEncoding>}
 */
export function upstreamEncodingFromWire(values, offsets = null) {
  const [order, target_bits, torque_bits, velocity_bits, stiffness_bits] = values;
  const [torque_order, velocity_order] = values.length === 7 ? values.slice(5) : [order, order];
  const int8 = (/** @type {Uint8Array} */ b) => Array.from(new Int8Array(b.buffer, b.byteOffset, b.length));
  const [t, q, v] = offsets === null ? [[], [], []] : offsets.map(int8);
  return checkedUpstreamEncoding(
    /** @type {UpstreamEncoding} */ ({
      target_bits,
      torque_bits,
      velocity_bits,
      stiffness_bits,
      order,
      torque_order,
      velocity_order,
      target_offsets: t,
      torque_offsets: q,
      velocity_offsets: v,
    }),
  );
}

/**
 * @param {UpstreamEncoding | null} a
 * @param {UpstreamEncoding | null} b
 */
function sameEncoding(a, b) {
  if (a === null || b === null) return false;
  const x = checkedUpstreamEncoding(a);
  const y = checkedUpstreamEncoding(b);
  return (
    upstreamEncodingToWire(x).join() === upstreamEncodingToWire(y).join() &&
    x.target_offsets.join() === y.target_offsets.join() &&
    x.torque_offsets.join() === y.torque_offsets.join() &&
    x.velocity_offsets.join() === y.velocity_offsets.join()
  );
}

/**
 * The default encoding, as the Python UpstreamEncoding() has it: targets 2^-11, torques
 * 2^-4 N m, target velocities 2^-7, k_stiff 2^-8, second-order prediction.
 * @returns {Required<UpstreamEncoding>}
 */
export function defaultUpstreamEncoding() {
  return checkedUpstreamEncoding({
    target_bits: 11,
    torque_bits: 4,
    velocity_bits: 7,
    stiffness_bits: 8,
    order: 2,
  });
}

/**
 * @param {UpstreamEncoding} e
 * @returns {number[]} [order, target_bits, torque_bits, velocity_bits, stiffness_bits], then
 *   [torque_order, velocity_order] when either differs from `order`
 */
export function upstreamEncodingToWire(e) {
  const out = [e.order, e.target_bits, e.torque_bits, e.velocity_bits, e.stiffness_bits];
  const t = e.torque_order ?? e.order;
  const v = e.velocity_order ?? e.order;
  if (t !== e.order || v !== e.order) out.push(t, v);
  return out;
}

/**
 * The offsets as the `column_bits` field: three int8 byte strings, or null when none.
 * @param {UpstreamEncoding} e
 * @returns {Uint8Array[] | null}
 */
export function upstreamOffsetsToWire(e) {
  const parts = [e.target_offsets ?? [], e.torque_offsets ?? [], e.velocity_offsets ?? []];
  if (parts.every((p) => p.length === 0)) return null;
  return parts.map((p) => new Uint8Array(Int8Array.from(p).buffer));
}

/**
 * The bits of one array: a number, or one per column (the array's bits plus its offsets).
 * @param {UpstreamEncoding} e
 * @param {string} name targets, k_stiff, torques or target_velocities
 * @returns {number | number[]}
 */
export function arrayBits(e, name) {
  /** @type {Record<string, [number, number[]]>} */
  const of = {
    targets: [e.target_bits, e.target_offsets ?? []],
    k_stiff: [e.stiffness_bits, []],
    torques: [e.torque_bits, e.torque_offsets ?? []],
    target_velocities: [e.velocity_bits, e.velocity_offsets ?? []],
  };
  const [base, offsets] = of[name];
  return offsets.length ? offsets.map((o) => base + o) : base;
}

/**
 * The prediction order of one array.
 * @param {UpstreamEncoding} e
 * @param {string} name
 */
export function arrayOrder(e, name) {
  if (name === "torques") return e.torque_order ?? e.order;
  if (name === "target_velocities") return e.velocity_order ?? e.order;
  return e.order;
}

/**
 * @param {number | number[]} bits
 * @param {number} k columns
 * @param {string} field
 * @returns {Float64Array} 2^bits per column
 */
function columnScales(bits, k, field) {
  if (typeof bits === "number") return new Float64Array(k).fill(2 ** bits);
  if (bits.length !== k) throw new ProtocolError("bad_shape", `${field}: ${bits.length} steps for ${k} columns`);
  return Float64Array.from(bits, (b) => 2 ** b);
}

/**
 * floor(x * 2^bits + 0.5), checked to lie within +-MAX_FIXED (the Python `quantise`);
 * `bits` one for every value, or one per column of k.
 * @param {ArrayLike<number>} x
 * @param {number | number[]} bits
 * @param {string} field
 * @param {number} [k] columns (row-major x), needed with per-column bits
 * @returns {Float64Array} integers
 */
export function quantise(x, bits, field, k = 1) {
  const scales = columnScales(bits, typeof bits === "number" ? 1 : k, field);
  const q = new Float64Array(x.length);
  for (let i = 0; i < x.length; i++) {
    const scale = scales[i % scales.length];
    q[i] = Math.floor(x[i] * scale + 0.5);
    if (!(Math.abs(q[i]) < MAX_FIXED)) {
      throw new ProtocolError("out_of_range", `${field}: |value| must be below ${MAX_FIXED / scale} (its step)`);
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
 * @param {number | number[]} bits one for the array, or one per column
 * @param {number} order
 * @param {string} field
 * @param {Rows | null} previous
 * @returns {{block: Uint8Array, tail: Rows}} the Rice block and the last two quantised rows
 */
export function pack(x, n, k, bits, order, field, previous = null) {
  const q = quantise(x, bits, field, k);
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
  if (previous === null) return { rows: 0, cols: k, data: new Float64Array(0) };
  // at least the row that a one-row batch's tail keeps (as the Python side by side)
  const rows = Math.min(Math.max(order, 1), previous.rows);
  return { rows, cols: k, data: previous.data.slice((previous.rows - rows) * k) };
}

/**
 * Decode one array of a batch: (n, k) values on the 2^-bits grid, row-major, and the last
 * two quantised rows of the stream for the next batch.
 * @param {Uint8Array} data the Rice block
 * @param {number} n records
 * @param {number} k values per record
 * @param {number | number[]} bits one for the array, or one per column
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
  const scales = columnScales(bits, k, field);
  const values = seq.slice(prev.rows * k).map((x, i) => x / scales[i % k]);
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

  /** The encoding of the stream so far (a delta batch's, which it does not carry). */
  get encoding() {
    return this._encoding;
  }

  /**
   * @param {number} nextStep
   * @param {UpstreamEncoding} encoding
   * @param {Map<string, Rows>} tails
   */
  commit(nextStep, encoding, tails) {
    this._nextStep = nextStep;
    this._encoding = checkedUpstreamEncoding(encoding);
    this._tails = new Map(tails);
  }

  reset() {
    this._nextStep = null;
    this._encoding = null;
    this._tails = new Map();
  }
}
