// Arrays in frames: msgpack bin fields as little-endian float64, float32 or uint16
// (a port of the array helpers of pliant.shared.protocol.codec).

import { checkValues } from "./checks.js";
import { MAX_DOF } from "./messages.js";
import { ProtocolError } from "./rice.js";

/**
 * @param {unknown} value
 * @param {string} field
 * @returns {Uint8Array}
 */
export function bin(value, field) {
  if (!(value instanceof Uint8Array)) throw new ProtocolError("bad_type", `${field} must be bin`);
  return value;
}

/**
 * A little-endian array of `dtype` ("f8", "f4", "u2") as float64, of `count` items.
 * @param {unknown} value
 * @param {string} field
 * @param {"f8" | "f4" | "u2"} dtype
 * @param {number} count
 * @returns {Float64Array}
 */
export function fromBin(value, field, dtype, count) {
  const data = bin(value, field);
  const size = { f8: 8, f4: 4, u2: 2 }[dtype];
  if (data.length !== count * size) {
    throw new ProtocolError("bad_shape", `${field} has ${data.length} bytes, expected ${count * size}`);
  }
  const view = new DataView(data.buffer, data.byteOffset, data.byteLength);
  const out = new Float64Array(count);
  for (let i = 0; i < count; i++) {
    if (dtype === "f8") out[i] = view.getFloat64(8 * i, true);
    else if (dtype === "f4") out[i] = view.getFloat32(4 * i, true);
    else out[i] = view.getUint16(2 * i, true);
  }
  return out;
}

/**
 * A bin of float64 whose length gives the count (Welcome arrays), >= 0, <= MAX_DOF items.
 * @param {unknown} value
 * @param {string} field
 */
export function dofArray(value, field) {
  const data = bin(value, field);
  const out = fromBin(data, field, "f8", Math.floor(data.length / 8));
  checkValues(out, field, 0);
  if (out.length > MAX_DOF) throw new ProtocolError("too_large", `${field} is too long`);
  return out;
}

