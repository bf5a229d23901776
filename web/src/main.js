// The spectator page: /?room=<room> (default "demo"; a token room also needs &name=<player
// name>&token=<its join token>). Connects to ws(s)://<host>/ws/<room>
// as a spectator, draws the room from GET /rooms/<room>/geometry and the snapshots,
// `delay` ms (default 100) behind the newest one. The socket lives in a Web Worker
// (spectator_worker.js), so that a slow frame delays neither the Pings nor the reading of
// the snapshots. window.pliant.state is for tests.

import { clientNow } from "./connection.js";
import { GeometrySource } from "./geometry.js";
import { ServerClock, SnapshotBuffer } from "./interp.js";
import { RateMeter, renderOverlay } from "./overlay.js";
import { RoomView } from "./scene.js";

/**
 * What a headless-browser test can assert on (window.pliant.state).
 * @typedef {object} State
 * @property {string} room
 * @property {string} connection "connecting", "open" (Hello sent), "welcome", "closed"
 * @property {boolean} connected the socket is open
 * @property {boolean} welcomed a Welcome came on this connection
 * @property {number} snapshots Snapshots received (all connections)
 * @property {number | null} lastTick tick of the newest Snapshot
 * @property {number | null} lastServerTime [s] of the newest Snapshot
 * @property {number[]} players ids of the avatars drawn, ascending
 * @property {string[]} props names of the free props drawn (from the geometry)
 * @property {number} fixed meshes of fixed props (geometry `fixed`)
 * @property {number} meshes avatar meshes built from the geometry, in the scene
 * @property {number} placeholders placeholder spheres of avatars the geometry lacks
 * @property {number} snapshotRate [1/s] measured over 2 s
 * @property {number} tickRate [1/s] simulation ticks per second of client time, over 5 s
 * @property {number | null} rtt [ms] of the last Pong (measured in the worker)
 * @property {number | null} rttMin [ms] smallest this connection
 * @property {{at: number, rtt: number}[]} pongs the last 30 Pongs: arrival in the worker
 *   [s] (clientNow's clock) and round trip [ms]
 * @property {number} contacts contact events received
 * @property {boolean} geometryLoaded
 * @property {number} geometryFetches
 * @property {number} connects connection attempts
 * @property {number} errors frames that did not decode, and server Error messages
 * @property {string | null} lastError
 * @property {number} frames frames rendered
 * @property {number} delay [ms] playback delay behind the newest snapshot
 */

const params = new URLSearchParams(location.search);
const room = params.get("room") || "demo";
const delay = Math.max(0, Number(params.get("delay") ?? 100) || 0);
const scheme = location.protocol === "https:" ? "wss:" : "ws:";
const wsUrl = params.get("ws") || `${scheme}//${location.host}/ws/${encodeURIComponent(room)}`;
const geometryUrl = `/rooms/${encodeURIComponent(room)}/geometry`;

/** @type {State} */
const state = {
  room,
  connection: "connecting",
  connected: false,
  welcomed: false,
  snapshots: 0,
  lastTick: null,
  lastServerTime: null,
  players: [],
  props: [],
  fixed: 0,
  meshes: 0,
  placeholders: 0,
  snapshotRate: 0,
  tickRate: 0,
  rtt: null,
  rttMin: null,
  pongs: [],
  contacts: 0,
  geometryLoaded: false,
  geometryFetches: 0,
  connects: 0,
  errors: 0,
  lastError: null,
  frames: 0,
  delay,
};

const view = new RoomView(/** @type {HTMLElement} */ (document.getElementById("view")));
const overlay = /** @type {HTMLElement} */ (document.getElementById("overlay"));
const buffer = new SnapshotBuffer(1.0);
const clock = new ServerClock();
const snapshotMeter = new RateMeter(2);
const tickMeter = new RateMeter(5);

/** @param {string} text */
function fail(text) {
  state.errors++;
  state.lastError = text;
  console.warn("pliant:", text);
}

const geometry = new GeometrySource(
  geometryUrl,
  (g) => {
    view.setGeometry(g);
    state.geometryLoaded = true;
  },
  { onError: (err) => fail(`geometry: ${err.message}`) },
);

/**
 * @param {import("./protocol.js").Message} msg
 * @param {number} now [s] its arrival in the worker, on this page's clock
 * @param {number | null} rtt [ms] a Pong's round trip, measured in the worker
 */
function onMessage(msg, now, rtt) {
  switch (msg.t) {
    case "Snapshot": {
      state.snapshots++;
      state.lastTick = msg.tick;
      state.lastServerTime = msg.server_time;
      if (clock.observe(msg.server_time, now)) buffer.clear();
      buffer.push(msg);
      snapshotMeter.add(now);
      tickMeter.add(now, msg.tick);
      state.contacts += msg.contacts.length;
      if (msg.contacts.length) view.flash(msg.contacts, now);
      geometry.check(msg);
      break;
    }
    case "Pong": {
      if (rtt === null) break;
      state.rtt = rtt;
      state.rttMin = state.rttMin === null ? rtt : Math.min(state.rttMin, rtt);
      state.pongs.push({ at: now, rtt });
      if (state.pongs.length > 30) state.pongs.shift();
      break;
    }
    case "Welcome":
      state.welcomed = true;
      break;
    case "Error":
      fail(`server: ${msg.code}: ${msg.message}`);
      break;
    case "Refuse":
      refused = true;
      fail(`refused: ${msg.code}: ${msg.message}`);
      break;
    case "Bye":
      state.lastError = `bye: ${msg.reason}`;
      break;
    default:
      break;
  }
}

let refused = false; // on this connection: its close then says nothing new

/** @param {string} s @param {string | undefined} detail */
function onState(s, detail) {
  state.connection = s;
  state.connected = s === "open" || s === "welcome";
  if (s === "connecting") {
    refused = false;
    state.connects++;
    state.welcomed = false;
    state.rtt = null;
    state.rttMin = null;
    buffer.clear(); // a new stream: old poses and clock no longer apply
    clock.reset();
    snapshotMeter.clear();
    tickMeter.clear();
  }
  // the close that follows a Refuse keeps the refusal as the last error (the worker hands
  // both over at once: the refusal was there for a moment only)
  if (s === "closed" && detail && !refused) state.lastError = detail;
}

// the socket (spectator_worker.js)
const worker = new Worker("/static/spectator_worker.js", { type: "module" });
worker.onmessage = (e) => {
  const m = e.data;
  if (m.t === "net") onState(m.state, m.detail);
  else if (m.t === "msg") onMessage(m.msg, m.at - performance.timeOrigin / 1000, m.rtt);
  else if (m.t === "error") fail(m.message);
};
worker.onerror = (e) => fail(`the page's socket worker failed: ${e.message}`);

function frame() {
  const now = clientNow();
  const serverNow = clock.serverNow(now);
  if (serverNow !== null) {
    const room = buffer.sample(serverNow - delay / 1000);
    if (room) view.draw(room.avatars, room.props);
  }
  view.render(now);
  const counts = view.counts();
  state.players = counts.players;
  state.props = counts.props;
  state.fixed = counts.fixed;
  state.meshes = counts.meshes;
  state.placeholders = counts.placeholders;
  state.frames++;
  requestAnimationFrame(frame);
}

function refreshOverlay() {
  const now = clientNow();
  state.snapshotRate = snapshotMeter.rate(now);
  state.tickRate = tickMeter.rate(now, true);
  state.geometryFetches = geometry.fetches;
  renderOverlay(overlay, state, geometry.geometry?.avatars ?? {});
}

/** @type {HTMLAnchorElement} */ (document.getElementById("perform-link")).href =
  `/perform?room=${encodeURIComponent(room)}`;
/** @type {any} */ (window).pliant = { state, view, worker, buffer }; // tests read the buffer
geometry.refresh();
worker.postMessage({
  t: "start",
  url: wsUrl,
  playerName: params.get("name") || "spectator",
  token: params.get("token"), // token rooms: /?room=vip&name=ada&token=...
});
setInterval(refreshOverlay, 250);
refreshOverlay();
requestAnimationFrame(frame);
addEventListener("pagehide", () => worker.postMessage({ t: "stop" }));
