// Messages <-> frames: one msgpack map per WebSocket binary frame (a port of
// pliant.shared.protocol.codec). `decode` reads every message type and checks it as the
// Python decoder does (throwing only ProtocolError). Snapshots (and Upstream batches) may
// be coded against the previous frames of the same connection: pass that connection's
// SnapshotHistory (UpstreamHistory) to every `decode`; it is updated only when a whole
// frame decodes.

import { Decoder, Encoder } from "@msgpack/msgpack";
import {
  checkBool,
  checkFloat,
  checkHexHash,
  checkInt,
  checkList,
  checkStr,
  checkValues,
  isMap,
} from "./checks.js";
import {
  MAX_DOF,
  MAX_ID,
  MAX_MJCF,
  MAX_PLAYER_ID,
  MAX_RECORDS,
  MAX_STEP,
  MAX_TEXT,
  MESSAGE_TYPES,
  PROTOCOL_VERSION,
  checkHello,
  checkUpstream,
} from "./messages.js";
import { ProtocolError } from "./rice.js";
import { decSnapshot } from "./snapshot_fields.js";
import { SnapshotHistory } from "./snapshot_encoding.js";
import { bin, dofArray } from "./wire_arrays.js";
import {
  UpstreamHistory,
  arrayBits,
  arrayOrder,
  checkedUpstreamEncoding,
  defaultUpstreamEncoding,
  pack as packArray,
  unpack,
  upstreamEncodingFromWire,
  upstreamEncodingToWire,
  upstreamOffsetsToWire,
} from "./upstream_encoding.js";

/** The largest frame either side sends or accepts. */
export const MAX_MESSAGE_BYTES = 256 * 1024;

/**
 * @typedef {import("./messages.js").Message} Message
 * @typedef {import("./messages.js").Hello} Hello
 * @typedef {import("./messages.js").Welcome} Welcome
 * @typedef {import("./messages.js").Upstream} Upstream
 * @typedef {import("./messages.js").Snapshot} Snapshot
 * @typedef {import("./messages.js").AvatarBodies} AvatarBodies
 * @typedef {import("./messages.js").PropPose} PropPose
 * @typedef {import("./messages.js").ContactEvent} ContactEvent
 * @typedef {import("./snapshot_encoding.js").SnapshotEncoding} SnapshotEncoding
 *
 * @typedef {object} Histories
 * @property {SnapshotHistory} [snapshots]
 * @property {UpstreamHistory} [upstream]
 */

// --- encoding ----------------------------------------------------------------------------

const encoder = new Encoder();

/**
 * @param {Record<string, unknown>} wire
 * @returns {Uint8Array<ArrayBuffer>} a fresh copy
 */
function pack(wire) {
  const data = /** @type {Uint8Array<ArrayBuffer>} */ (encoder.encode(wire));
  if (data.length > MAX_MESSAGE_BYTES) {
    throw new ProtocolError("too_large", `${wire.t} is ${data.length} bytes, max ${MAX_MESSAGE_BYTES}`);
  }
  return data;
}

/**
 * A Hello frame. A spectator sends `{player_name, mode: "spectator"}`; players send one of
 * `avatar` and `avatar_hash`. Keys are written in the documented order.
 * @param {object} hello
 * @param {string} hello.player_name 1..32 characters, no control characters
 * @param {"full" | "thin" | "spectator"} [hello.mode] default "full"
 * @param {"PLIANT" | "PD-WEAK" | "PD-STRONG" | "ONEWAY"} [hello.method] default "PLIANT"
 * @param {Record<string, unknown> | null} [hello.avatar]
 * @param {string | null} [hello.avatar_hash]
 * @param {string | null} [hello.token]
 * @param {string | null} [hello.resume_id]
 * @returns {Uint8Array<ArrayBuffer>}
 */
export function encodeHello(hello) {
  const msg = checkHello({
    protocol_version: PROTOCOL_VERSION,
    player_name: hello.player_name,
    avatar: hello.avatar ?? null,
    avatar_hash: hello.avatar_hash ?? null,
    token: hello.token ?? null,
    mode: hello.mode ?? "full",
    method: hello.method ?? "PLIANT",
    resume_id: hello.resume_id ?? null,
  });
  /** @type {Record<string, unknown>} */
  const w = { t: "Hello", v: PROTOCOL_VERSION };
  w.protocol_version = msg.protocol_version;
  w.player_name = msg.player_name;
  if (msg.avatar !== null) w.avatar = msg.avatar;
  if (msg.avatar_hash !== null) w.avatar_hash = msg.avatar_hash;
  if (msg.token !== null) w.token = msg.token;
  w.mode = msg.mode;
  w.method = msg.method;
  if (msg.resume_id !== null) w.resume_id = msg.resume_id;
  return pack(w);
}

/**
 * A Ping frame.
 * @param {number} clientTime [s] the client's clock now
 * @returns {Uint8Array<ArrayBuffer>}
 */
export function encodePing(clientTime) {
  checkFloat(clientTime, "Ping.client_time");
  return pack({ t: "Ping", v: PROTOCOL_VERSION, client_time: clientTime });
}

/**
 * An Upstream frame: n records of the tracking simulation (the Python `encode` of an
 * Upstream). With the connection's `history`, a batch that continues the stream is
 * delta-coded against it and then recorded in it (only once the frame is built).
 * @param {object} m
 * @param {number} m.first_step the tracking step of record 0
 * @param {number} m.nq targets per record
 * @param {number} [m.nv] torques per record (0 or left out in thin mode)
 * @param {ArrayLike<number>} m.targets (n * nq) [rad | m], row-major
 * @param {ArrayLike<number>} m.k_stiff (n) in [1, 9]
 * @param {ArrayLike<number> | null} [m.torques] (n * nv) [N m | N], row-major
 * @param {ArrayLike<number> | null} [m.target_velocities] (n * nq) [rad/s | m/s]
 * @param {import("./upstream_encoding.js").UpstreamEncoding} [m.encoding]
 * @param {UpstreamHistory | null} [history]
 * @returns {Uint8Array<ArrayBuffer>}
 */
export function encodeUpstream(m, history = null) {
  const torques = m.torques ?? null;
  const velocities = m.target_velocities ?? null;
  const nv = torques === null ? 0 : (m.nv ?? 0);
  const n = checkUpstream({ ...m, nv, torques, target_velocities: velocities });
  const e = checkedUpstreamEncoding(m.encoding ?? defaultUpstreamEncoding());
  checkOffsetWidths(e, m.nq, nv, velocities !== null);
  /** @type {[string, ArrayLike<number>, number][]} name, values, width */
  const arrays = [
    ["targets", m.targets, m.nq],
    ["k_stiff", m.k_stiff, 1],
  ];
  if (torques !== null) arrays.push(["torques", torques, nv]);
  if (velocities !== null) arrays.push(["target_velocities", velocities, m.nq]);
  const widths = new Map(arrays.map(([name, , k]) => [name, k]));
  const previous = history === null ? null : history.previous(m.first_step, e, widths);
  /** @type {Record<string, unknown>} */
  const w = { t: "Upstream", v: PROTOCOL_VERSION };
  w.first_step = m.first_step;
  w.n = n;
  w.nq = m.nq;
  w.nv = nv;
  if (previous === null) {
    // a key batch says how it is coded (`encoding` omitted when the default); a delta
    // batch has the encoding of the stream it continues
    const wireEncoding = upstreamEncodingToWire(e);
    if (wireEncoding.join() !== upstreamEncodingToWire(defaultUpstreamEncoding()).join()) {
      w.encoding = wireEncoding;
    }
    const offsets = upstreamOffsetsToWire(e);
    if (offsets !== null) w.column_bits = offsets;
  }
  w.delta = previous !== null;
  /** @type {Map<string, import("./upstream_encoding.js").Rows>} */
  const tails = new Map();
  for (const [name, values, k] of arrays) {
    const prev = previous === null ? null : (previous.get(name) ?? null);
    const bits = arrayBits(e, name);
    const { block, tail } = packArray(values, n, k, bits, arrayOrder(e, name), `Upstream.${name}`, prev);
    w[name] = block;
    tails.set(name, tail);
  }
  const data = pack(w);
  if (history !== null) history.commit(m.first_step + n, e, tails);
  return data;
}

/**
 * A Bye frame (send it, then close the socket).
 * @param {string} [reason]
 * @returns {Uint8Array<ArrayBuffer>}
 */
export function encodeBye(reason = "") {
  checkStr(reason, "Bye.reason", 0, MAX_TEXT);
  return pack({ t: "Bye", v: PROTOCOL_VERSION, reason });
}

// --- decoding ----------------------------------------------------------------------------

const decoder = new Decoder({
  mapKeyConverter: (key) => {
    if (typeof key !== "string") throw new TypeError("map keys must be strings");
    return key;
  },
});

/** The fields of one frame; `done` rejects any that nobody read. */
export class Fields {
  /**
   * @param {Record<string, unknown>} wire
   * @param {string} type
   */
  constructor(wire, type) {
    this.wire = wire;
    this.type = type;
    this.seen = new Set(["t", "v"]);
  }

  /** @param {string} name */
  get(name) {
    if (!Object.hasOwn(this.wire, name)) {
      throw new ProtocolError("malformed", `${this.type}.${name} is missing`);
    }
    this.seen.add(name);
    return this.wire[name];
  }

  /**
   * @param {string} name
   * @param {unknown} [fallback]
   */
  opt(name, fallback = null) {
    this.seen.add(name);
    const value = Object.hasOwn(this.wire, name) ? this.wire[name] : null;
    return value === null || value === undefined ? fallback : value;
  }

  done() {
    const extra = Object.keys(this.wire)
      .filter((k) => !this.seen.has(k))
      .sort();
    if (extra.length) {
      throw new ProtocolError("malformed", `${this.type} has unknown fields ${JSON.stringify(extra)}`);
    }
  }
}

/**
 * The message in one frame. Throws ProtocolError (and nothing else) if it is invalid,
 * with `code` as in docs/protocol.md section 6.
 *
 * A delta-coded Snapshot or Upstream batch needs its stream's history, which is updated
 * only when the whole frame decodes: pass the same `{snapshots}` for every frame of one
 * connection, in order.
 * @param {Uint8Array | ArrayBuffer} bytes one WebSocket binary message
 * @param {Histories | SnapshotHistory} [histories] the connection's histories (a
 *   SnapshotHistory alone is taken as `{snapshots: history}`)
 * @returns {Message}
 */
export function decode(bytes, histories = {}) {
  const h = histories instanceof SnapshotHistory ? { snapshots: histories } : histories;
  const data = bytes instanceof ArrayBuffer ? new Uint8Array(bytes) : bytes;
  if (!(data instanceof Uint8Array)) throw new ProtocolError("bad_type", "a frame must be bytes");
  if (data.length > MAX_MESSAGE_BYTES) {
    throw new ProtocolError("too_large", `frame of ${data.length} bytes, max ${MAX_MESSAGE_BYTES}`);
  }
  let wire;
  try {
    wire = decoder.decode(data);
  } catch (exc) {
    const why = exc instanceof Error ? exc.message : String(exc);
    throw new ProtocolError("malformed", `not a msgpack frame (${why})`);
  }
  if (!isMap(wire)) throw new ProtocolError("malformed", "a frame must be a msgpack map");
  const type = wire.t;
  if (typeof type !== "string" || !MESSAGE_TYPES.includes(/** @type {any} */ (type))) {
    throw new ProtocolError("bad_type", `unknown message type ${JSON.stringify(type) ?? "undefined"}`);
  }
  const version = wire.v;
  if (version !== PROTOCOL_VERSION) {
    throw new ProtocolError(
      "version_mismatch",
      `version ${JSON.stringify(version) ?? "undefined"}, this end speaks ${PROTOCOL_VERSION}`,
    );
  }
  const fields = new Fields(wire, type);
  let msg;
  let commit;
  try {
    [msg, commit] = DECODERS[type](fields, h);
    fields.done();
  } catch (exc) {
    const err = exc instanceof ProtocolError ? exc : new ProtocolError("malformed", `${type}: ${exc}`);
    err.messageType = type;
    throw err;
  }
  if (commit) commit();
  return msg;
}

/**
 * @typedef {[Message, (() => void) | null]} Decoded
 * @typedef {(f: Fields, h: Histories) => Decoded} DecodeFn
 */

/** @type {DecodeFn} */
function decHello(f) {
  const msg = checkHello({
    protocol_version: /** @type {number} */ (f.get("protocol_version")),
    player_name: /** @type {string} */ (f.get("player_name")),
    avatar: /** @type {any} */ (f.opt("avatar")),
    avatar_hash: /** @type {any} */ (f.opt("avatar_hash")),
    token: /** @type {any} */ (f.opt("token")),
    mode: /** @type {any} */ (f.get("mode")),
    method: /** @type {any} */ (f.get("method")),
    resume_id: /** @type {any} */ (f.opt("resume_id")),
  });
  return [msg, null];
}

/** @type {DecodeFn} */
function decWelcome(f) {
  const rawGains = f.get("gains");
  if (!isMap(rawGains)) throw new ProtocolError("bad_type", "Welcome.gains must be a map");
  /** @type {Record<string, Float64Array>} */
  const gains = {};
  for (const [name, value] of Object.entries(rawGains)) {
    checkStr(name, "Welcome.gains key", 1, MAX_ID);
    gains[name] = dofArray(value, `Welcome.gains.${name}`);
  }
  const torqueLimits = dofArray(f.get("torque_limits"), "Welcome.torque_limits");
  const names = checkList(f.get("joint_names"), "Welcome.joint_names", MAX_DOF);
  names.forEach((name, i) => checkStr(name, `Welcome.joint_names[${i}]`, 1, MAX_ID));
  /** @type {Welcome} */
  const msg = {
    t: "Welcome",
    player_id: checkInt(f.get("player_id"), "Welcome.player_id", 0, MAX_PLAYER_ID),
    resume_id: checkStr(f.get("resume_id"), "Welcome.resume_id", 1, MAX_ID),
    avatar_mjcf: checkStr(f.get("avatar_mjcf"), "Welcome.avatar_mjcf", 0, MAX_MJCF),
    avatar_hash: checkHexHash(f.get("avatar_hash"), "Welcome.avatar_hash"),
    timestep: checkFloat(f.get("timestep"), "Welcome.timestep", 1e-5, 0.1),
    gains,
    joint_names: /** @type {string[]} */ (names),
    server_step: checkInt(f.get("server_step"), "Welcome.server_step", 0, MAX_STEP),
    server_time: checkFloat(f.get("server_time"), "Welcome.server_time", 0),
    snapshot_rate: checkFloat(f.get("snapshot_rate"), "Welcome.snapshot_rate", 0.1, 1000),
    torque_limits: torqueLimits,
  };
  return [msg, null];
}

/**
 * A key batch's encoding: `encoding` (5 or 7 integers, the default if omitted) and
 * `column_bits` (three bins of int8 offsets, none if omitted).
 * @param {Fields} f
 */
function keyEncoding(f) {
  const fallback = upstreamEncodingToWire(defaultUpstreamEncoding());
  const raw = checkList(f.opt("encoding", fallback), "Upstream.encoding", 7);
  if (raw.length !== 5 && raw.length !== 7) {
    throw new ProtocolError("malformed", "Upstream.encoding must have 5 or 7 integers");
  }
  const columns = f.opt("column_bits");
  let offsets = null;
  if (columns !== null) {
    const parts = checkList(columns, "Upstream.column_bits", 3);
    if (parts.length !== 3) throw new ProtocolError("malformed", "Upstream.column_bits must have 3 bins");
    offsets = parts.map((p) => bin(p, "Upstream.column_bits"));
  }
  return upstreamEncodingFromWire(raw, offsets);
}

/**
 * Offsets, where given, have one value per column of their array (`bad_shape`).
 * @param {Required<import("./upstream_encoding.js").UpstreamEncoding>} e
 * @param {number} nq
 * @param {number} nv
 * @param {boolean} velocities
 */
function checkOffsetWidths(e, nq, nv, velocities) {
  for (const [name, offsets, k, present] of /** @type {[string, number[], number, boolean][]} */ ([
    ["target_offsets", e.target_offsets, nq, true],
    ["torque_offsets", e.torque_offsets, nv, nv > 0],
    ["velocity_offsets", e.velocity_offsets, nq, velocities],
  ])) {
    if (offsets.length && (!present || offsets.length !== k)) {
      throw new ProtocolError(
        "bad_shape",
        `UpstreamEncoding.${name} has ${offsets.length} values for ${present ? k : "no"} columns`,
      );
    }
  }
}

/** @type {DecodeFn} */
function decUpstream(f, h) {
  const history = h.upstream ?? null;
  const firstStep = checkInt(f.get("first_step"), "Upstream.first_step", 0, MAX_STEP);
  const n = checkInt(f.get("n"), "Upstream.n", 0, 2 ** 31);
  if (n > MAX_RECORDS) {
    throw new ProtocolError("too_large", `Upstream has ${n} records, max ${MAX_RECORDS}`);
  }
  if (n === 0) throw new ProtocolError("bad_shape", "Upstream has no records");
  const nq = checkInt(f.get("nq"), "Upstream.nq", 1, MAX_DOF);
  const nv = checkInt(f.get("nv"), "Upstream.nv", 0, MAX_DOF);
  const delta = checkBool(f.get("delta"), "Upstream.delta");
  let e = null;
  if (delta) {
    if (f.opt("encoding") !== null || f.opt("column_bits") !== null) {
      throw new ProtocolError("malformed", "Upstream: a delta batch has the encoding of its stream");
    }
    e = history === null ? null : history.encoding;
  } else {
    e = keyEncoding(f);
  }
  const velocities = f.opt("target_velocities") !== null;
  if (!nv && f.opt("torques") !== null) {
    throw new ProtocolError("bad_shape", "Upstream.torques present with nv=0");
  }
  /** @type {Map<string, number>} name -> width, in wire order */
  const widths = new Map([
    ["targets", nq],
    ["k_stiff", 1],
  ]);
  if (nv) widths.set("torques", nv);
  if (velocities) widths.set("target_velocities", nq);
  let previous = null;
  if (delta) {
    previous = history === null || e === null ? null : history.previous(firstStep, e, widths);
    if (previous === null) {
      throw new ProtocolError("malformed", "Upstream: a delta batch that does not continue the stream");
    }
  }
  const enc = /** @type {Required<import("./upstream_encoding.js").UpstreamEncoding>} */ (e);
  checkOffsetWidths(enc, nq, nv, velocities);
  /** @type {Record<string, Float64Array>} */
  const values = {};
  /** @type {Map<string, import("./upstream_encoding.js").Rows>} */
  const tails = new Map();
  for (const [name, k] of widths) {
    const data = bin(f.get(name), `Upstream.${name}`);
    const prev = previous === null ? null : (previous.get(name) ?? null);
    const out = unpack(data, n, k, arrayBits(enc, name), arrayOrder(enc, name), `Upstream.${name}`, prev);
    values[name] = out.values;
    tails.set(name, out.tail);
  }
  checkValues(values.k_stiff, "Upstream.k_stiff", 1, 9);
  /** @type {Upstream} */
  const msg = {
    t: "Upstream",
    first_step: firstStep,
    n,
    nq,
    nv,
    targets: values.targets,
    k_stiff: values.k_stiff,
    torques: values.torques ?? null,
    target_velocities: values.target_velocities ?? null,
    encoding: enc,
  };
  if (history === null) return [msg, null];
  return [msg, () => history.commit(firstStep + n, enc, tails)];
}

/**
 * @param {string} type
 * @param {[string, (value: unknown, field: string) => unknown][]} specs
 * @returns {DecodeFn}
 */
function decFields(type, specs) {
  return (f) => {
    /** @type {Record<string, unknown>} */
    const msg = { t: type };
    for (const [name, check] of specs) msg[name] = check(f.get(name), `${type}.${name}`);
    return [/** @type {Message} */ (msg), null];
  };
}

/** @param {number} lo @param {number} hi */
const str = (lo, hi) => (/** @type {unknown} */ v, /** @type {string} */ field) =>
  checkStr(v, field, lo, hi);
const float = (/** @type {unknown} */ v, /** @type {string} */ field) => checkFloat(v, field);

/** @type {Record<string, DecodeFn>} */
const DECODERS = {
  Hello: decHello,
  Welcome: decWelcome,
  Refuse: decFields("Refuse", [
    ["code", str(1, MAX_ID)],
    ["message", str(0, MAX_TEXT)],
  ]),
  Upstream: decUpstream,
  Snapshot: decSnapshot,
  Ping: decFields("Ping", [["client_time", float]]),
  Pong: decFields("Pong", [
    ["client_time", float],
    ["server_time", float],
  ]),
  Error: decFields("Error", [
    ["code", str(1, MAX_ID)],
    ["message", str(0, MAX_TEXT)],
  ]),
  Bye: decFields("Bye", [["reason", str(0, MAX_TEXT)]]),
};
