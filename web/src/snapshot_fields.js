// The Snapshot's fields in a frame: avatars (Rice-coded against the stream's
// SnapshotHistory), props and contacts (pliant.shared.protocol.codec's Snapshot decoder).

import { checkBool, checkFloat, checkInt, checkList, checkStr, checkUnitQuaternions, checkValues, isMap } from "./checks.js";
import { MAX_AVATARS, MAX_BODIES, MAX_CONTACTS, MAX_ID, MAX_PLAYER_ID, MAX_PROPS, MAX_STEP } from "./messages.js";
import { ProtocolError } from "./rice.js";
import { KEY, MAX_COARSE, MAX_MODE, decodeAvatar, frameToFloat } from "./snapshot_encoding.js";
import { bin, fromBin } from "./wire_arrays.js";

/**
 * @typedef {import("./messages.js").Snapshot} Snapshot
 * @typedef {import("./messages.js").AvatarBodies} AvatarBodies
 * @typedef {import("./messages.js").PropPose} PropPose
 * @typedef {import("./messages.js").ContactEvent} ContactEvent
 * @typedef {import("./snapshot_encoding.js").SnapshotEncoding} SnapshotEncoding
 */

/**
 * @param {unknown} raw
 * @returns {SnapshotEncoding}
 */
function snapshotEncoding(raw) {
  const list = checkList(raw, "Snapshot.encoding", 2);
  if (list.length !== 2) throw new ProtocolError("malformed", "Snapshot.encoding must have 2 integers");
  const [position_bits, quaternion_bits] = list;
  /** @type {[string, unknown, number, number][]} */
  const specs = [
    ["position_bits", position_bits, 4, 16],
    ["quaternion_bits", quaternion_bits, 8, 15],
  ];
  for (const [name, value, lo, hi] of specs) {
    if (!Number.isInteger(value)) {
      throw new ProtocolError("bad_type", `SnapshotEncoding.${name} must be an int`);
    }
    const v = /** @type {number} */ (value);
    if (v < lo || v > hi) {
      throw new ProtocolError("out_of_range", `SnapshotEncoding.${name}=${v} outside ${lo}..${hi}`);
    }
  }
  return {
    position_bits: /** @type {number} */ (position_bits),
    quaternion_bits: /** @type {number} */ (quaternion_bits),
  };
}

/**
 * @param {unknown} raw
 * @returns {PropPose[]}
 */
function decodeProps(raw) {
  if (!isMap(raw)) throw new ProtocolError("bad_type", "Snapshot.props must be a map");
  if (Object.keys(raw).length === 0) return [];
  const names = checkList(raw.names, "Snapshot.props.names", MAX_PROPS);
  const k = names.length;
  const pos = fromBin(raw.positions, "Snapshot.props.positions", "f4", 3 * k);
  const quat = fromBin(raw.quaternions, "Snapshot.props.quaternions", "f4", 4 * k);
  const keys = Object.keys(raw).sort().join(",");
  if (keys !== "names,positions,quaternions") {
    throw new ProtocolError("malformed", "Snapshot.props has unknown fields");
  }
  const props = names.map((name, i) => {
    checkStr(name, "PropPose.name", 1, MAX_ID);
    const position = pos.slice(3 * i, 3 * i + 3);
    const quaternion = quat.slice(4 * i, 4 * i + 4);
    checkValues(position, "PropPose.position");
    checkValues(quaternion, "PropPose.quaternion");
    checkUnitQuaternions(quaternion, "PropPose.quaternion");
    return { name: /** @type {string} */ (name), position, quaternion };
  });
  if (new Set(names).size !== names.length) {
    throw new ProtocolError("malformed", "Snapshot.props repeats a name");
  }
  return props;
}

/**
 * @param {unknown} raw
 * @returns {ContactEvent[]}
 */
function decodeContacts(raw) {
  if (!isMap(raw)) throw new ProtocolError("bad_type", "Snapshot.contacts must be a map");
  if (Object.keys(raw).length === 0) return [];
  const ids = bin(raw.player_id, "Snapshot.contacts.player_id");
  const k = Math.floor(ids.length / 2);
  if (k > MAX_CONTACTS) throw new ProtocolError("too_large", `Snapshot has ${k} contacts`);
  const playerId = fromBin(raw.player_id, "Snapshot.contacts.player_id", "u2", k);
  const body = fromBin(raw.body, "Snapshot.contacts.body", "u2", k);
  const force = fromBin(raw.force, "Snapshot.contacts.force", "f4", k);
  const position = fromBin(raw.position, "Snapshot.contacts.position", "f4", 3 * k);
  if (Object.keys(raw).sort().join(",") !== "body,force,player_id,position") {
    throw new ProtocolError("malformed", "Snapshot.contacts has unknown fields");
  }
  /** @type {ContactEvent[]} */
  const contacts = [];
  for (let i = 0; i < k; i++) {
    checkInt(body[i], "ContactEvent.body", 0, MAX_BODIES - 1);
    checkFloat(force[i], "ContactEvent.force", 0, 1e9);
    const p = /** @type {[number, number, number]} */ ([...position.slice(3 * i, 3 * i + 3)]);
    checkValues(p, "ContactEvent.position");
    contacts.push({ player_id: playerId[i], body: body[i], force: force[i], position: p });
  }
  return contacts;
}

/**
 * @param {unknown} raw
 * @param {string} field
 * @returns {number[]}
 */
function playerList(raw, field) {
  const items = checkList(raw, field, MAX_AVATARS);
  items.forEach((pid, i) => checkInt(pid, `${field}[${i}]`, 0, MAX_PLAYER_ID));
  return /** @type {number[]} */ (items);
}

/**
 * The Snapshot of a frame's fields, and the history commit to run once it all decoded.
 * @param {import("./codec.js").Fields} f
 * @param {import("./codec.js").Histories} h
 * @returns {[Snapshot, (() => void) | null]}
 */
export function decSnapshot(f, h) {
  const history = h.snapshots ?? null;
  const encoding = snapshotEncoding(f.opt("encoding", [10, 11])); // omitted when the default
  const full = f.opt("full", false);
  const echo = f.opt("echo"); // the receiving player's own step last played; null otherwise
  /** @type {Map<number, import("./snapshot_encoding.js").Frame>} */
  const frames = new Map();
  /** @type {AvatarBodies[]} */
  const bodies = [];
  /** @type {number[]} */
  const coarse = [];
  checkList(f.get("bodies"), "Snapshot.bodies", MAX_AVATARS).forEach((entry, i) => {
    const where = `Snapshot.bodies[${i}]`;
    if (!Array.isArray(entry) || (entry.length !== 4 && entry.length !== 5)) {
      throw new ProtocolError("malformed", `${where} must be [player_id, nb, mode, bin(, coarse)]`);
    }
    const pid = checkInt(entry[0], `${where}.player_id`, 0, MAX_PLAYER_ID);
    const nb = checkInt(entry[1], `${where}.nb`, 1, MAX_BODIES);
    const mode = checkInt(entry[2], `${where}.mode`, 0, MAX_MODE);
    const c = entry.length === 5 ? checkInt(entry[4], `${where}.coarse`, 0, MAX_COARSE) : 0;
    coarse.push(c);
    if (full === true && mode !== KEY) {
      throw new ProtocolError("malformed", `${where}: a full snapshot is key-coded`);
    }
    if (frames.has(pid)) throw new ProtocolError("malformed", "Snapshot.bodies repeats a player");
    const previous = history === null ? [] : history.previous(pid, encoding, nb, c);
    const frame = decodeAvatar(bin(entry[3], where), nb, mode, encoding, previous, c);
    frames.set(pid, frame);
    const { positions, quaternions } = frameToFloat(frame, encoding);
    checkUnitQuaternions(quaternions, "AvatarBodies.quaternions");
    bodies.push({ player_id: pid, positions, quaternions });
  });
  const props = decodeProps(f.opt("props", {}));
  const contacts = decodeContacts(f.opt("contacts", {}));
  /** @type {Snapshot} */
  const msg = {
    t: "Snapshot",
    tick: checkInt(f.get("tick"), "Snapshot.tick", 0, MAX_STEP),
    server_time: checkFloat(f.get("server_time"), "Snapshot.server_time", 0),
    echo: echo === null ? null : checkInt(echo, "Snapshot.echo", 0, MAX_STEP),
    bodies,
    props,
    contacts,
    full: checkBool(full, "Snapshot.full"),
    joined: playerList(f.opt("joined", []), "Snapshot.joined"),
    left: playerList(f.opt("left", []), "Snapshot.left"),
    encoding,
    coarse: coarse.some((c) => c !== 0) ? coarse : [],
  };
  if (history === null) return [msg, null];
  return [msg, () => history.commit(encoding, msg.full, frames, msg.left)];
}

