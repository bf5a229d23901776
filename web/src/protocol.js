// The Pliant wire protocol, version 3 (docs/protocol.md), in JavaScript: the public surface
// of messages.js (names, limits, field checks) and codec.js (frames <-> messages), as
// pliant.shared.protocol's __init__ names that of messages.py and codec.py.

export { ProtocolError } from "./rice.js";
export { SnapshotHistory } from "./snapshot_encoding.js";
export { UpstreamHistory, defaultUpstreamEncoding } from "./upstream_encoding.js";
export { K_STIFF_RANGE, MESSAGE_TYPES, METHODS, MODES, PROTOCOL_VERSION } from "./messages.js";
export {
  MAX_MESSAGE_BYTES,
  decode,
  encodeBye,
  encodeHello,
  encodePing,
  encodeUpstream,
} from "./codec.js";

/**
 * @typedef {import("./messages.js").Message} Message
 * @typedef {import("./messages.js").Hello} Hello
 * @typedef {import("./messages.js").Welcome} Welcome
 * @typedef {import("./messages.js").Refuse} Refuse
 * @typedef {import("./messages.js").Upstream} Upstream
 * @typedef {import("./messages.js").Snapshot} Snapshot
 * @typedef {import("./messages.js").AvatarBodies} AvatarBodies
 * @typedef {import("./messages.js").PropPose} PropPose
 * @typedef {import("./messages.js").ContactEvent} ContactEvent
 * @typedef {import("./messages.js").Ping} Ping
 * @typedef {import("./messages.js").Pong} Pong
 * @typedef {import("./messages.js").ErrorMessage} ErrorMessage
 * @typedef {import("./messages.js").Bye} Bye
 * @typedef {import("./codec.js").Histories} Histories
 */
