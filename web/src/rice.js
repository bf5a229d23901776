// Golomb-Rice blocks of small non-negative integers (docs/protocol.md, section 4.1).
// A port of pliant.shared.protocol.rice: the same layout, the same checks, the same codes.
//
//   byte 0 .. G-1   the Rice parameter m of each group (0..26; 0 for an empty group)
//   then bits       every value's quotient v >> m in unary (q one-bits, then a zero-bit),
//                   then every value's low m bits, most significant first; packed MSB
//                   first, the last byte padded with zero-bits.

/** Largest Rice parameter. */
export const MAX_PARAM = 26;
/** Largest codable value (2^27 - 1). */
export const MAX_VALUE = 2 ** 27 - 1;

/**
 * A wire message is malformed or not allowed; `code` is one of the protocol's error codes
 * (docs/protocol.md, section 6) and `detail` names the offending field.
 */
export class ProtocolError extends Error {
  /**
   * @param {string} code
   * @param {string} detail
   */
  constructor(code, detail) {
    super(`${code}: ${detail}`);
    this.name = "ProtocolError";
    /** @type {string} */
    this.code = code;
    /** @type {string} */
    this.detail = detail;
    /** @type {string | undefined} the frame's type, when the error came after reading it */
    this.messageType = undefined;
  }
}

/**
 * Signed -> unsigned: 0, -1, 1, -2, 2 -> 0, 1, 2, 3, 4.
 * @param {number} r an integer
 * @returns {number}
 */
export function zigzag(r) {
  return r >= 0 ? 2 * r : -2 * r - 1;
}

/**
 * Inverse of `zigzag`.
 * @param {number} z a non-negative integer
 * @returns {number}
 */
export function unzigzag(z) {
  return z % 2 === 0 ? z / 2 : -(z + 1) / 2;
}

/**
 * The smallest m that minimises the Rice-coded bit count of `values` (the encoder's choice).
 * @param {ArrayLike<number>} values non-negative integers
 * @returns {number}
 */
export function bestParam(values) {
  if (values.length === 0) return 0;
  let best = 0;
  let bestBits = Infinity;
  for (let m = 0; m <= MAX_PARAM; m++) {
    const div = 2 ** m;
    let bits = values.length * (1 + m);
    for (let i = 0; i < values.length; i++) bits += Math.floor(values[i] / div);
    if (bits < bestBits) {
      bestBits = bits;
      best = m;
    }
  }
  return best;
}

/**
 * Rice-code `values` (all in 0..MAX_VALUE) split into consecutive groups of `sizes`.
 * @param {ArrayLike<number>} values
 * @param {number[]} sizes
 * @returns {Uint8Array}
 */
export function riceEncode(values, sizes) {
  const n = sizes.reduce((a, b) => a + b, 0);
  if (n !== values.length) {
    throw new RangeError(`group sizes ${sizes} do not add up to ${values.length} values`);
  }
  for (let i = 0; i < n; i++) {
    const v = values[i];
    if (!Number.isInteger(v) || v < 0 || v > MAX_VALUE) {
      throw new ProtocolError("out_of_range", `residual outside 0..${MAX_VALUE}`);
    }
  }
  /** @type {number[]} */
  const params = [];
  /** @type {number[]} m of each value */
  const m = [];
  let start = 0;
  for (const size of sizes) {
    const p = bestParam(Array.prototype.slice.call(values, start, start + size));
    params.push(p);
    for (let i = 0; i < size; i++) m.push(p);
    start += size;
  }
  let bits = 0;
  for (let i = 0; i < n; i++) bits += Math.floor(values[i] / 2 ** m[i]) + 1 + m[i];
  const out = new Uint8Array(params.length + Math.ceil(bits / 8));
  out.set(params, 0);
  let pos = params.length * 8;
  const put = (/** @type {number} */ bit) => {
    if (bit) out[pos >> 3] |= 0x80 >> (pos & 7);
    pos++;
  };
  for (let i = 0; i < n; i++) {
    const q = Math.floor(values[i] / 2 ** m[i]);
    for (let j = 0; j < q; j++) put(1);
    put(0);
  }
  for (let i = 0; i < n; i++) {
    const r = values[i] % 2 ** m[i];
    for (let j = m[i] - 1; j >= 0; j--) put(Math.floor(r / 2 ** j) & 1);
  }
  return out;
}

/**
 * Inverse of `riceEncode`. Throws ProtocolError "malformed" for a truncated, over-long or
 * badly padded block and "out_of_range" for a value above MAX_VALUE.
 * @param {Uint8Array} data the block
 * @param {number[]} sizes the group sizes (both ends know them)
 * @param {string} field names the data in error messages
 * @returns {number[]} the values
 */
export function riceDecode(data, sizes, field) {
  const groups = sizes.length;
  const n = sizes.reduce((a, b) => a + b, 0);
  if (data.length < groups) {
    throw new ProtocolError("malformed", `${field}: truncated Rice block`);
  }
  for (let g = 0; g < groups; g++) {
    if (data[g] > MAX_PARAM) {
      throw new ProtocolError("malformed", `${field}: Rice parameter above ${MAX_PARAM}`);
    }
  }
  for (let g = 0; g < groups; g++) {
    if (sizes[g] === 0 && data[g] !== 0) {
      throw new ProtocolError("malformed", `${field}: parameter of an empty group is not 0`);
    }
  }
  const nbits = (data.length - groups) * 8;
  const bit = (/** @type {number} */ i) => (data[groups + (i >> 3)] >> (7 - (i & 7))) & 1;
  if (n === 0) {
    if (nbits) throw new ProtocolError("malformed", `${field}: data after an empty Rice block`);
    return [];
  }
  /** @type {number[]} */
  const m = [];
  for (let g = 0; g < groups; g++) for (let i = 0; i < sizes[g]; i++) m.push(data[g]);
  // Unary part: it ends at the n-th zero-bit.
  const q = new Array(n);
  let pos = 0;
  for (let i = 0; i < n; i++) {
    let count = 0;
    while (pos < nbits && bit(pos) === 1) {
      count++;
      pos++;
    }
    if (pos >= nbits) throw new ProtocolError("malformed", `${field}: truncated Rice block`);
    pos++; // the zero-bit
    q[i] = count;
  }
  let total = pos;
  for (let i = 0; i < n; i++) total += m[i];
  if (total > nbits) throw new ProtocolError("malformed", `${field}: truncated Rice block`);
  let padding = false;
  for (let i = total; i < nbits; i++) padding = padding || bit(i) === 1;
  if (nbits - total >= 8 || padding) {
    throw new ProtocolError("malformed", `${field}: bad padding after the Rice block`);
  }
  const values = new Array(n);
  for (let i = 0; i < n; i++) {
    if (q[i] > MAX_VALUE) {
      throw new ProtocolError("out_of_range", `${field}: residual above ${MAX_VALUE}`);
    }
    let r = 0;
    for (let j = 0; j < m[i]; j++) r = r * 2 + bit(pos++);
    const v = q[i] * 2 ** m[i] + r;
    if (v > MAX_VALUE) {
      throw new ProtocolError("out_of_range", `${field}: residual above ${MAX_VALUE}`);
    }
    values[i] = v;
  }
  return values;
}
