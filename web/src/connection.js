// The page's WebSocket: Hello (a spectator's, or the performer page's own through
// `options.hello`), a Ping every second, decoding with this connection's SnapshotHistory,
// reconnecting with exponential backoff.

import { ProtocolError, SnapshotHistory, decode, encodeBye, encodeHello, encodePing } from "./protocol.js";

const PING_INTERVAL_MS = 1000;
const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 10000;
const ERROR_LIMIT = 10; // invalid frames from the server within ERROR_WINDOW_MS close it
const ERROR_WINDOW_MS = 10000;

/** @returns {number} [s] the client's clock */
export const clientNow = () => performance.now() / 1000;

/**
 * @typedef {object} Handlers
 * @property {(state: string, detail?: string) => void} [onState] "connecting", "open"
 *   (socket open, Hello sent), "welcome", "closed" (reconnect scheduled)
 * @property {(msg: import("./protocol.js").Message) => void} [onMessage] every decoded message
 * @property {(err: Error) => void} [onError] a frame that did not decode
 */

export class Connection {
  /**
   * @param {string} url ws:// or wss:// URL of /ws/<room>
   * @param {object} options
   * @param {string} [options.playerName]
   * @param {string | null} [options.token] a token room's join token for playerName
   * @param {Handlers} [options.handlers]
   * @param {() => Parameters<typeof encodeHello>[0]} [options.hello] the Hello of each
   *   connection (default: a spectator's with playerName and token)
   */
  constructor(url, { playerName = "spectator", token = null, handlers = {}, hello } = {}) {
    this.hello = hello ?? (() => ({ player_name: this.playerName, mode: "spectator", token: this.token }));
    this.url = url;
    this.playerName = playerName;
    this.token = token; // a token room's join token for playerName, or null
    this.handlers = handlers;
    /** @type {WebSocket | null} */
    this.ws = null;
    this.history = new SnapshotHistory();
    this.backoff = BACKOFF_MIN_MS;
    this.attempts = 0;
    /** @type {number[]} times of recent invalid frames */
    this.errorTimes = [];
    /** @type {ReturnType<typeof setInterval> | undefined} */
    this.pinger = undefined;
    /** @type {ReturnType<typeof setTimeout> | undefined} */
    this.retry = undefined;
    this.stopped = false;
  }

  start() {
    this.stopped = false;
    this.open();
  }

  /** Say Bye and close for good. */
  stop() {
    this.stopped = true;
    clearTimeout(this.retry);
    this.close("leaving");
  }

  open() {
    clearTimeout(this.retry);
    this.attempts++;
    this.history = new SnapshotHistory(); // each connection starts a new snapshot stream
    this.errorTimes = [];
    this.handlers.onState?.("connecting");
    let ws;
    try {
      ws = new WebSocket(this.url);
    } catch (err) {
      this.scheduleReconnect(String(err));
      return;
    }
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      ws.send(encodeHello(this.hello()));
      this.ping();
      this.pinger = setInterval(() => this.ping(), PING_INTERVAL_MS);
      this.handlers.onState?.("open");
    };
    ws.onmessage = (event) => this.receive(event.data);
    ws.onclose = (event) => {
      if (this.ws !== ws) return;
      this.ws = null;
      clearInterval(this.pinger);
      this.scheduleReconnect(`closed (${event.code}${event.reason ? ` ${event.reason}` : ""})`);
    };
    ws.onerror = () => {}; // onclose follows
  }

  ping() {
    if (this.ws?.readyState === WebSocket.OPEN) this.ws.send(encodePing(clientNow()));
  }

  /** @param {string} reason */
  close(reason) {
    const ws = this.ws;
    if (!ws) return;
    clearInterval(this.pinger);
    if (ws.readyState === WebSocket.OPEN) {
      try {
        ws.send(encodeBye(reason.slice(0, 1024)));
      } catch {
        // closing anyway
      }
    }
    ws.close(1000);
  }

  /** Drop the socket without a Bye (the server keeps a player's avatar for a resume) and
   * connect again. */
  reconnect() {
    clearInterval(this.pinger);
    this.ws?.close(1000);
  }

  /** @param {string} why */
  scheduleReconnect(why) {
    this.handlers.onState?.("closed", why);
    if (this.stopped) return;
    const delay = this.backoff * (0.75 + 0.5 * Math.random());
    this.backoff = Math.min(BACKOFF_MAX_MS, this.backoff * 2);
    this.retry = setTimeout(() => this.open(), delay);
  }

  /**
   * Send a frame if the socket is open; -> whether it went out.
   * @param {Uint8Array} frame
   */
  send(frame) {
    if (this.ws?.readyState !== WebSocket.OPEN) return false;
    this.ws.send(frame);
    return true;
  }

  /** @param {unknown} data */
  receive(data) {
    if (!(data instanceof ArrayBuffer)) {
      this.invalid(new ProtocolError("malformed", "a text frame"));
      return;
    }
    let msg;
    try {
      msg = decode(new Uint8Array(data), { snapshots: this.history });
    } catch (err) {
      const e = err instanceof Error ? err : new Error(String(err));
      // A Snapshot that did not decode leaves this end's history behind the server's:
      // the next deltas would decode to wrong poses, so start a new stream at once.
      if (e instanceof ProtocolError && e.messageType === "Snapshot") {
        this.handlers.onError?.(e);
        this.close(`${e.code}: ${e.detail}`.slice(0, 1024));
        return;
      }
      this.invalid(e);
      return;
    }
    if (msg.t === "Welcome") {
      this.backoff = BACKOFF_MIN_MS;
      this.handlers.onState?.("welcome");
    }
    this.handlers.onMessage?.(msg);
    if (msg.t === "Bye" || msg.t === "Refuse") this.ws?.close(1000);
  }

  /** @param {Error} err */
  invalid(err) {
    this.handlers.onError?.(err);
    const now = Date.now();
    this.errorTimes = this.errorTimes.filter((t) => now - t < ERROR_WINDOW_MS);
    this.errorTimes.push(now);
    if (this.errorTimes.length >= ERROR_LIMIT) this.close(`too_many_errors: ${err.message}`);
  }
}
