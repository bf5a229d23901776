// Rice blocks that leave out what did not change (docs/protocol.md, section 4.1): a mask
// of the units (columns of an Upstream array, bodies of a Snapshot avatar) that hold a
// non-zero residual, then a Rice block of only those units' values. A port of
// pliant.shared.protocol.masked: the same layout, the same choice, the same checks.
//
//   byte 0          0xFF, the marker (a plain block starts with a parameter 0..26)
//   bytes 1 .. M    the mask, bit u (MSB first) set when unit u holds a non-zero value
//   then            a plain Rice block of the set units' values, each group keeping its own
//
// The encoder writes the shorter of the plain and the masked form (plain on a tie).

import { ProtocolError, riceDecode, riceEncode } from "./rice.js";

/** First byte of a masked block. */
export const MARKER = 0xff;

/**
 * @param {boolean[]} keep per value
 * @param {number[]} sizes the group sizes
 * @returns {number[]} how many values each group keeps
 */
function keptSizes(keep, sizes) {
  const out = [];
  let i = 0;
  for (const size of sizes) {
    let c = 0;
    for (let j = 0; j < size; j++, i++) if (keep[i]) c++;
    out.push(c);
  }
  return out;
}

/**
 * @param {ArrayLike<number>} values non-negative integers, in groups of `sizes`
 * @param {number[]} sizes
 * @param {ArrayLike<number>} units the unit (0..nUnits-1) of each value
 * @param {number} nUnits
 * @returns {Uint8Array}
 */
export function maskedEncode(values, sizes, units, nUnits) {
  const plain = riceEncode(values, sizes);
  const used = new Array(nUnits).fill(false);
  for (let i = 0; i < values.length; i++) if (values[i] !== 0) used[units[i]] = true;
  const keep = Array.from(units, (u) => used[u]);
  const kept = Array.prototype.filter.call(values, (_, i) => keep[i]);
  const rice = riceEncode(kept, keptSizes(keep, sizes));
  const m = Math.ceil(nUnits / 8);
  if (1 + m + rice.length >= plain.length) return plain;
  const out = new Uint8Array(1 + m + rice.length);
  out[0] = MARKER;
  for (let u = 0; u < nUnits; u++) if (used[u]) out[1 + (u >> 3)] |= 0x80 >> (u & 7);
  out.set(rice, 1 + m);
  return out;
}

/**
 * Inverse of `maskedEncode`, plain or masked block alike.
 * @param {Uint8Array} data
 * @param {number[]} sizes
 * @param {ArrayLike<number>} units
 * @param {number} nUnits
 * @param {string} field names the data in error messages
 * @returns {number[]}
 */
export function maskedDecode(data, sizes, units, nUnits, field) {
  if (data.length === 0 || data[0] !== MARKER) return riceDecode(data, sizes, field);
  const m = Math.ceil(nUnits / 8);
  if (data.length < 1 + m) throw new ProtocolError("malformed", `${field}: truncated unit mask`);
  const used = [];
  for (let u = 0; u < 8 * m; u++) {
    const bit = (data[1 + (u >> 3)] >> (7 - (u & 7))) & 1;
    if (u >= nUnits && bit) {
      throw new ProtocolError("malformed", `${field}: bad padding after the unit mask`);
    }
    used.push(bit === 1);
  }
  const keep = Array.from(units, (u) => used[u]);
  const kept = riceDecode(data.subarray(1 + m), keptSizes(keep, sizes), field);
  const out = new Array(units.length).fill(0);
  let j = 0;
  for (let i = 0; i < units.length; i++) if (keep[i]) out[i] = kept[j++];
  return out;
}

/**
 * The units of an (rows, k) array coded row-major: its columns.
 * @param {number} rows
 * @param {number} k
 * @returns {number[]}
 */
export function columns(rows, k) {
  return Array.from({ length: rows * k }, (_, i) => i % k);
}

/**
 * The units of a Snapshot avatar's values: each body's position, then each quaternion.
 * @param {number} nb
 * @returns {number[]}
 */
export function bodyUnits(nb) {
  const out = [];
  for (let b = 0; b < nb; b++) out.push(b, b, b);
  for (let b = 0; b < nb; b++) out.push(nb + b, nb + b, nb + b, nb + b);
  return out;
}
