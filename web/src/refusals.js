// What the performer page tells a person for each Refuse and Error code
// (pliant.shared.protocol.codes.ErrorCode), and whether joining again can help.

/** @type {Record<string, {text: string, retry: boolean}>} */
export const CODE_TEXTS = {
  malformed: { text: "The page and the server disagree about a message (a bug): reload the page.", retry: false },
  bad_type: { text: "The server did not understand a message of this page: reload the page.", retry: false },
  bad_shape: { text: "The avatar's data did not fit its body: reload the page.", retry: false },
  not_finite: { text: "A tracking value was not a number (a tracking glitch): rejoining.", retry: true },
  out_of_range: { text: "A value left its allowed range (name too long, stiffness outside 1 to 9, ...).", retry: false },
  too_large: { text: "A message was too large for the server.", retry: false },
  version_mismatch: { text: "This page speaks another protocol version than the server: reload the page.", retry: false },
  unexpected: { text: "A message came out of order: rejoining.", retry: true },
  rate_limited: { text: "This page sent faster than the server allows: rejoining.", retry: true },
  too_many_errors: { text: "The server closed the connection after repeated errors: rejoining.", retry: true },
  bad_token: { text: "This room needs a join token for your name: add &token=... to the address.", retry: false },
  room_full: { text: "The room is full: try again later or pick another room.", retry: false },
  room_busy: { text: "Many people are joining this room right now: retrying shortly.", retry: true },
  bad_avatar: { text: "The server could not build this avatar.", retry: false },
  unknown_avatar: { text: "The server does not know this avatar: reload the page.", retry: false },
  unknown_room: { text: "There is no room of that name on this server: check ?room= in the address.", retry: false },
  bad_resume: { text: "Your avatar was no longer waiting: joining afresh.", retry: true },
  server_error: { text: "The server failed to let you in: try again in a moment.", retry: true },
};

/**
 * The sentence for a Refuse or Error, with the server's own words after it.
 * @param {string} code
 * @param {string} message
 */
export function describe(code, message) {
  const known = CODE_TEXTS[code];
  const text = known ? known.text : `The server said "${code}".`;
  return message ? `${text} (${code}: ${message})` : `${text} (${code})`;
}

/**
 * Whether an Error says the server dropped some of this page's frames (flooded, or too busy
 * to read them in time), so that the Upstream deltas no longer continue its stream and the
 * next batch must be a key batch: "rate_limited" (the Python client's rule), and the gap
 * the server reports once after it.
 * @param {{code: string, message: string}} e
 */
export function breaksStream(e) {
  return e.code === "rate_limited" || e.message.includes("send a key batch");
}
