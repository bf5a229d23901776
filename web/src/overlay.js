// The text overlay: room, connection, rates, ping, players.

/**
 * @param {string} text
 */
function escape(text) {
  return text.replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c] ?? c);
}

/**
 * Events per second over a sliding window.
 */
export class RateMeter {
  /** @param {number} [window] [s] */
  constructor(window = 2) {
    this.window = window;
    /** @type {[number, number][]} (time, value) */
    this.samples = [];
  }

  /**
   * @param {number} now [s]
   * @param {number} [value] e.g. the tick, for a rate of that counter; default: count events
   */
  add(now, value) {
    this.samples.push([now, value ?? 0]);
    while (this.samples.length > 2 && this.samples[0][0] < now - this.window) this.samples.shift();
  }

  /**
   * @param {number} now [s]
   * @param {boolean} [counter] rate of the values (true) or of the events (false)
   * @returns {number} per second over the window ending now, 0 without enough samples
   */
  rate(now, counter = false) {
    while (this.samples.length && this.samples[0][0] < now - this.window) this.samples.shift();
    const s = this.samples;
    if (s.length < 2) return 0;
    const dt = s[s.length - 1][0] - s[0][0];
    if (dt <= 0) return 0;
    return counter ? (s[s.length - 1][1] - s[0][1]) / dt : (s.length - 1) / dt;
  }

  clear() {
    this.samples = [];
  }
}

/**
 * @param {HTMLElement} element
 * @param {import("./main.js").State} state
 * @param {Record<string, {name?: string, color?: number[]}>} avatars from the geometry
 */
export function renderOverlay(element, state, avatars) {
  const conn = state.connected ? "connected" : state.connection;
  const rtt = state.rtt === null ? "–" : `${state.rtt.toFixed(1)} ms`;
  const players = state.players
    .map((id) => {
      const spec = avatars[String(id)];
      const [r, g, b] = spec?.color ?? [0.6, 0.6, 0.65];
      const swatch = `rgb(${Math.round(r * 255)},${Math.round(g * 255)},${Math.round(b * 255)})`;
      const name = spec?.name ? escape(spec.name) : "<i>unknown</i>";
      return `<li><span class="swatch" style="background:${swatch}"></span>${id} ${name}</li>`;
    })
    .join("");
  element.innerHTML = `
    <div class="title">Pliant <span class="room">${escape(state.room)}</span></div>
    <div class="row"><span>connection</span><b class="conn ${state.connected ? "ok" : "bad"}">${escape(conn)}</b></div>
    <div class="row"><span>snapshots</span><b>${state.snapshotRate.toFixed(1)} /s</b></div>
    <div class="row"><span>ticks</span><b>${state.tickRate.toFixed(0)} /s</b></div>
    <div class="row"><span>tick</span><b>${state.lastTick ?? "–"}</b></div>
    <div class="row"><span>ping</span><b>${rtt}</b></div>
    <div class="row"><span>players</span><b>${state.players.length}</b></div>
    <ul class="players">${players}</ul>
    ${state.lastError ? `<div class="error">${escape(state.lastError)}</div>` : ""}`;
}
