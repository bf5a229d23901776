// Field checks of decoded messages, as pliant.shared.protocol.checks does them: each returns
// the value or throws a ProtocolError whose message names the field.
//
// One difference from Python: JavaScript numbers do not say whether msgpack carried an
// integer or a float, so an integer field accepts a float64 with an integral value.

import { ProtocolError } from "./rice.js";

/**
 * @param {unknown} value
 * @param {string} field
 * @param {number} lo
 * @param {number} hi
 * @returns {number}
 */
export function checkInt(value, field, lo, hi) {
  if (typeof value !== "number" || !Number.isInteger(value)) {
    throw new ProtocolError("bad_type", `${field} must be an integer`);
  }
  if (value < lo || value > hi) {
    throw new ProtocolError("out_of_range", `${field}=${value} outside ${lo}..${hi}`);
  }
  return value;
}

/**
 * A finite number (an integer is accepted: JavaScript encoders write 1.0 as 1).
 * @param {unknown} value
 * @param {string} field
 * @param {number} [lo]
 * @param {number} [hi]
 * @returns {number}
 */
export function checkFloat(value, field, lo = -Infinity, hi = Infinity) {
  if (typeof value !== "number") throw new ProtocolError("bad_type", `${field} must be a number`);
  if (!Number.isFinite(value)) throw new ProtocolError("not_finite", `${field} is not finite`);
  if (value < lo || value > hi) {
    throw new ProtocolError("out_of_range", `${field}=${value} outside [${lo}, ${hi}]`);
  }
  return value;
}

/**
 * @param {unknown} value
 * @param {string} field
 * @returns {boolean}
 */
export function checkBool(value, field) {
  if (typeof value !== "boolean") throw new ProtocolError("bad_type", `${field} must be a boolean`);
  return value;
}

// Unicode category Cc: C0 controls, DEL and C1 controls.
const CONTROL = /[\u0000-\u001f\u007f-\u009f]/;

/**
 * A string of lo..hi characters (code points, as Python counts them); `printable` also
 * rules out control characters.
 * @param {unknown} value
 * @param {string} field
 * @param {number} lo
 * @param {number} hi
 * @param {boolean} [printable]
 * @returns {string}
 */
export function checkStr(value, field, lo, hi, printable = false) {
  if (typeof value !== "string") throw new ProtocolError("bad_type", `${field} must be a string`);
  const length = [...value].length;
  if (length < lo || length > hi) {
    throw new ProtocolError("out_of_range", `${field} has ${length} characters, not ${lo}..${hi}`);
  }
  if (printable && CONTROL.test(value)) {
    throw new ProtocolError("out_of_range", `${field} contains control characters`);
  }
  return value;
}

/**
 * @param {unknown} value
 * @param {string} field
 * @param {number} lo
 * @param {number} hi
 * @returns {string | null}
 */
export function checkOptStr(value, field, lo, hi) {
  return value === null || value === undefined ? null : checkStr(value, field, lo, hi);
}

/**
 * A SHA-256 digest as 64 lowercase hexadecimal digits.
 * @param {unknown} value
 * @param {string} field
 * @returns {string}
 */
export function checkHexHash(value, field) {
  const text = checkStr(value, field, 64, 64);
  if (!/^[0-9a-f]{64}$/.test(text)) {
    throw new ProtocolError("out_of_range", `${field} is not lowercase hexadecimal`);
  }
  return text;
}

/**
 * @param {unknown} value
 * @param {string} field
 * @param {readonly string[]} choices
 * @returns {string}
 */
export function checkChoice(value, field, choices) {
  if (typeof value !== "string") throw new ProtocolError("bad_type", `${field} must be a string`);
  if (!choices.includes(value)) {
    throw new ProtocolError("out_of_range", `${field}=${JSON.stringify(value)} not one of ${choices}`);
  }
  return value;
}

/**
 * A list of at most `hi` items.
 * @param {unknown} value
 * @param {string} field
 * @param {number} hi
 * @returns {unknown[]}
 */
export function checkList(value, field, hi) {
  if (!Array.isArray(value)) throw new ProtocolError("bad_type", `${field} must be a list`);
  if (value.length > hi) {
    throw new ProtocolError("too_large", `${field} has ${value.length} items, max ${hi}`);
  }
  return value;
}

/**
 * A msgpack map (a plain object after decoding).
 * @param {unknown} value
 * @returns {value is Record<string, unknown>}
 */
export function isMap(value) {
  return (
    typeof value === "object" &&
    value !== null &&
    !Array.isArray(value) &&
    !ArrayBuffer.isView(value)
  );
}

/**
 * Every value finite, within [lo, hi].
 * @param {ArrayLike<number>} values
 * @param {string} field
 * @param {number} [lo]
 * @param {number} [hi]
 */
export function checkValues(values, field, lo = -Infinity, hi = Infinity) {
  for (let i = 0; i < values.length; i++) {
    if (!Number.isFinite(values[i])) {
      throw new ProtocolError("not_finite", `${field} contains NaN or infinity`);
    }
  }
  for (let i = 0; i < values.length; i++) {
    if (values[i] < lo || values[i] > hi) {
      throw new ProtocolError("out_of_range", `${field} has values outside [${lo}, ${hi}]`);
    }
  }
}

/**
 * Rows of q (n * 4, row-major) have norm 1 +- tolerance.
 * @param {ArrayLike<number>} q
 * @param {string} field
 * @param {number} [tolerance]
 */
export function checkUnitQuaternions(q, field, tolerance = 0.01) {
  for (let i = 0; i + 3 < q.length; i += 4) {
    const norm = Math.hypot(q[i], q[i + 1], q[i + 2], q[i + 3]);
    if (Math.abs(norm - 1) > tolerance) {
      throw new ProtocolError("out_of_range", `${field} are not unit quaternions`);
    }
  }
}

const MAX_JSON_DEPTH = 32;

/**
 * A JSON-like value: str, int, finite float, bool, nil, list, str-keyed map.
 * @param {unknown} value
 * @param {string} field
 * @param {number} [depth]
 */
export function checkJson(value, field, depth = 0) {
  if (depth > MAX_JSON_DEPTH) {
    throw new ProtocolError("too_large", `${field} nests deeper than ${MAX_JSON_DEPTH}`);
  }
  if (value === null || typeof value === "string" || typeof value === "boolean") return;
  if (typeof value === "number") {
    if (!Number.isFinite(value)) {
      throw new ProtocolError("not_finite", `${field} contains NaN or infinity`);
    }
    return;
  }
  if (Array.isArray(value)) {
    value.forEach((item, i) => checkJson(item, `${field}[${i}]`, depth + 1));
    return;
  }
  if (isMap(value)) {
    for (const [key, item] of Object.entries(value)) checkJson(item, `${field}.${key}`, depth + 1);
    return;
  }
  throw new ProtocolError("bad_type", `${field} holds a ${typeof value}`);
}
