// Smooth playback of snapshots: the page draws the room as it was `delay` seconds before the
// newest snapshot, interpolating each avatar between the two snapshots around that moment
// that carried it: on the cubic Hermite curve whose velocities come from the samples either
// side (Catmull-Rom; quaternion components alike, then normalised), or lerped and slerped
// where one of those is missing. The server sends the other avatars every other snapshot
// (docs/protocol.md 4.3.3), so `delay` should be at least two carrying intervals (2/30 s) plus
// the network's jitter (one for the straight line). client/playback.py does the same in
// Python. No three.js here, so node can test it.

/**
 * @typedef {object} Pose
 * @property {Float64Array} positions (nb * 3)
 * @property {Float64Array} quaternions (nb * 4) (w, x, y, z), normalised
 *
 * @typedef {object} Entry
 * @property {number} time [s] server time of the snapshot
 * @property {number} tick
 * @property {Map<number, Pose>} avatars player id -> pose (the last one carried)
 * @property {Map<string, Pose>} props prop name -> pose (one body)
 * @property {Set<number>} carried the players this snapshot carried
 * @property {Set<string>} carriedProps the props it carried
 */

/**
 * Server clock from the client's: offset = server - client, estimated from the snapshots'
 * arrival. The earliest-arriving snapshots (largest server_time - now) carry the least
 * delay; the estimate jumps up to them at once and creeps down slowly otherwise, so jitter
 * does not shake the playback clock. A jump of more than `resetAfter` seconds (a restarted
 * server, a paused tab) starts afresh.
 */
export class ServerClock {
  /**
   * @param {object} [options]
   * @param {number} [options.creep] [s/s] how fast the estimate may drift down
   * @param {number} [options.resetAfter] [s]
   */
  constructor({ creep = 0.02, resetAfter = 1.0 } = {}) {
    this.creep = creep;
    this.resetAfter = resetAfter;
    /** @type {number | null} */
    this.offset = null;
    /** @type {number | null} */
    this._last = null;
  }

  /**
   * A snapshot of server time `serverTime` arrived at client time `now` [s].
   * @param {number} serverTime
   * @param {number} now
   * @returns {boolean} true when the clock was reset (the buffer should be cleared)
   */
  observe(serverTime, now) {
    const sample = serverTime - now;
    if (this.offset === null || this._last === null || Math.abs(sample - this.offset) > this.resetAfter) {
      const reset = this.offset !== null;
      this.offset = sample;
      this._last = now;
      return reset;
    }
    const dt = Math.max(0, now - this._last);
    this._last = now;
    this.offset = sample > this.offset ? sample : Math.max(sample, this.offset - this.creep * dt);
    return false;
  }

  /**
   * @param {number} now [s] client time
   * @returns {number | null} server time now, or null before the first snapshot
   */
  serverNow(now) {
    return this.offset === null ? null : now + this.offset;
  }

  reset() {
    this.offset = null;
    this._last = null;
  }
}

/**
 * Normalise quaternions in place.
 * @param {Float64Array} q (n * 4)
 * @returns {Float64Array}
 */
export function normalise(q) {
  for (let i = 0; i < q.length; i += 4) {
    const norm = Math.hypot(q[i], q[i + 1], q[i + 2], q[i + 3]) || 1;
    for (let k = 0; k < 4; k++) q[i + k] /= norm;
  }
  return q;
}

/**
 * Spherical interpolation of quaternion rows (shortest path), into `out`.
 * @param {Float64Array} a (n * 4)
 * @param {Float64Array} b (n * 4)
 * @param {number} t 0..1
 * @param {Float64Array} out (n * 4)
 * @returns {Float64Array}
 */
export function slerpRows(a, b, t, out) {
  for (let i = 0; i < a.length; i += 4) {
    let dot = a[i] * b[i] + a[i + 1] * b[i + 1] + a[i + 2] * b[i + 2] + a[i + 3] * b[i + 3];
    const sign = dot < 0 ? -1 : 1;
    dot *= sign;
    let wa = 1 - t;
    let wb = t * sign;
    if (dot < 0.9995) {
      const theta = Math.acos(Math.min(1, dot));
      const s = Math.sin(theta);
      wa = Math.sin((1 - t) * theta) / s;
      wb = (Math.sin(t * theta) / s) * sign;
    }
    for (let k = 0; k < 4; k++) out[i + k] = wa * a[i + k] + wb * b[i + k];
  }
  return normalise(out);
}

/**
 * @param {Pose} a
 * @param {Pose} b
 * @param {number} t 0..1
 * @returns {Pose}
 */
export function interpolatePose(a, b, t) {
  if (a.positions.length !== b.positions.length) return t < 0.5 ? a : b;
  const positions = a.positions.map((x, i) => x + (b.positions[i] - x) * t);
  const quaternions = slerpRows(a.quaternions, b.quaternions, t, new Float64Array(a.quaternions.length));
  return { positions, quaternions };
}

/**
 * The pose at `time` between samples 1 and 2 of four (times `t`, poses `p`), on the cubic
 * Hermite curve whose velocity at each inner sample is the slope between its neighbours;
 * quaternion components alike, their signs first aligned with sample 1's, then normalised.
 * @param {number[]} t 4 times [s]
 * @param {Pose[]} p 4 poses
 * @param {number} time
 * @returns {Pose}
 */
export function hermitePose(t, p, time) {
  const n = p[1].positions.length;
  if (p.some((x) => x.positions.length !== n)) return interpolatePose(p[1], p[2], (time - t[1]) / (t[2] - t[1]));
  const h = t[2] - t[1];
  const u = (time - t[1]) / h;
  const w1 = 2 * u ** 3 - 3 * u ** 2 + 1; // the two ends
  const w2 = -2 * u ** 3 + 3 * u ** 2;
  const v1 = (u ** 3 - 2 * u ** 2 + u) * h; // their velocities
  const v2 = (u ** 3 - u ** 2) * h;
  /** @param {Float64Array[]} a 4 arrays of one length @returns {Float64Array} */
  const curve = (a) => {
    const out = new Float64Array(a[1].length);
    for (let k = 0; k < out.length; k++) {
      const m1 = (a[2][k] - a[0][k]) / (t[2] - t[0]);
      const m2 = (a[3][k] - a[1][k]) / (t[3] - t[1]);
      out[k] = w1 * a[1][k] + v1 * m1 + w2 * a[2][k] + v2 * m2;
    }
    return out;
  };
  const q1 = p[1].quaternions;
  /** @param {Float64Array} q @returns {Float64Array} q's rows, signed as q1's */
  const aligned = (q) => {
    const out = q.slice();
    for (let i = 0; i < q.length; i += 4) {
      if (q[i] * q1[i] + q[i + 1] * q1[i + 1] + q[i + 2] * q1[i + 2] + q[i + 3] * q1[i + 3] < 0) {
        for (let k = 0; k < 4; k++) out[i + k] = -q[i + k];
      }
    }
    return out;
  };
  return {
    positions: curve(p.map((x) => x.positions)),
    quaternions: normalise(curve([aligned(p[0].quaternions), q1, aligned(p[2].quaternions), aligned(p[3].quaternions)])),
  };
}

/**
 * The snapshots of the last `keep` seconds, and the room at any moment between them.
 */
export class SnapshotBuffer {
  /** @param {number} [keep] [s] of history kept */
  constructor(keep = 1.0) {
    this.keep = keep;
    /** @type {Entry[]} ordered by time */
    this.entries = [];
  }

  /**
   * Add a decoded Snapshot. Entries hold the whole room: a snapshot that is not `full` may
   * list only some avatars (and props), so the others keep their last pose until they are
   * in `left` or a full snapshot leaves them out.
   * @param {import("./protocol.js").Snapshot} snapshot
   */
  push(snapshot) {
    const last = this.entries[this.entries.length - 1];
    if (last && snapshot.server_time < last.time) this.entries = []; // time went back
    const previous = this.entries[this.entries.length - 1];
    const full = snapshot.full || !previous;
    /** @type {Map<number, Pose>} */
    const avatars = full ? new Map() : new Map(previous.avatars);
    for (const b of snapshot.bodies) {
      avatars.set(b.player_id, {
        positions: b.positions,
        quaternions: normalise(b.quaternions.slice()),
      });
    }
    for (const pid of snapshot.left) avatars.delete(pid);
    /** @type {Map<string, Pose>} */
    const props = full ? new Map() : new Map(previous.props);
    for (const p of snapshot.props) {
      props.set(p.name, { positions: p.position, quaternions: normalise(p.quaternion.slice()) });
    }
    const entry = {
      time: snapshot.server_time,
      tick: snapshot.tick,
      avatars,
      props,
      carried: new Set(snapshot.bodies.map((b) => b.player_id)),
      carriedProps: new Set(snapshot.props.map((p) => p.name)),
    };
    if (previous && entry.time === previous.time) this.entries.pop();
    this.entries.push(entry);
    const oldest = entry.time - this.keep;
    while (this.entries.length > 2 && this.entries[1].time <= oldest) this.entries.shift();
  }

  clear() {
    this.entries = [];
  }

  /** @returns {Entry | undefined} */
  newest() {
    return this.entries[this.entries.length - 1];
  }

  /**
   * The room at server time `time`: each avatar (and prop) interpolated between the two
   * snapshots around `time` that carried it; the oldest before them, the newest after
   * (held, not extrapolated), and an avatar whose next carrying snapshot has not come yet
   * holds its last pose. A player who is only in the later snapshot (joined) is drawn as
   * it is there; one only in the earlier (left) not.
   * @param {number} time [s]
   * @returns {{avatars: Map<number, Pose>, props: Map<string, Pose>, tick: number} | null}
   */
  sample(time) {
    const e = this.entries;
    if (e.length === 0) return null;
    let i = e.length - 1;
    while (i > 0 && e[i - 1].time > time) i--;
    // e[i - 1].time <= time < e[i].time, or the ends.
    if (i === 0 || time >= e[e.length - 1].time) {
      const only = time >= e[e.length - 1].time ? e[e.length - 1] : e[0];
      return { avatars: only.avatars, props: only.props, tick: only.tick };
    }
    const a = e[i - 1];
    const b = e[i];
    const t = (time - a.time) / (b.time - a.time);
    return {
      avatars: blend(e, i, time, (x) => x.avatars, (x) => x.carried),
      props: blend(e, i, time, (x) => x.props, (x) => x.carriedProps),
      tick: t < 0.5 ? a.tick : b.tick,
    };
  }
}

/**
 * The first entry from `j` on in direction `step` (-1, 1) that carried `key`, looking only
 * as far as `key` is in the room; -1 if none.
 * @template K
 * @param {Entry[]} e
 * @param {number} j
 * @param {number} step
 * @param {K} key
 * @param {(x: Entry) => Map<K, Pose>} poses
 * @param {(x: Entry) => Set<K>} carried
 * @returns {number}
 */
function carriedNext(e, j, step, key, poses, carried) {
  for (; j >= 0 && j < e.length && poses(e[j]).has(key); j += step) {
    if (carried(e[j]).has(key)) return j;
  }
  return -1;
}

/**
 * Each key of entries[i] (e[i - 1].time <= time < e[i].time) interpolated between the
 * latest entry at or before `time` and the first after it that carried it, looking only
 * as far as the key is in the room (a leave or a full snapshot without it ends its track).
 * @template K
 * @param {Entry[]} e
 * @param {number} i
 * @param {number} time
 * @param {(x: Entry) => Map<K, Pose>} poses
 * @param {(x: Entry) => Set<K>} carried
 * @returns {Map<K, Pose>}
 */
function blend(e, i, time, poses, carried) {
  /** @type {Map<K, Pose>} */
  const out = new Map();
  for (const [key, pose] of poses(e[i])) {
    const before = carriedNext(e, i - 1, -1, key, poses, carried);
    const after = carriedNext(e, i, 1, key, poses, carried);
    if (before < 0 || after < 0) {
      // joined since (drawn as it came), or its next sample has not come: its last pose
      out.set(key, before < 0 ? pose : /** @type {Pose} */ (poses(e[before]).get(key)));
      continue;
    }
    const pa = /** @type {Pose} */ (poses(e[before]).get(key));
    const pb = /** @type {Pose} */ (poses(e[after]).get(key));
    const first = carriedNext(e, before - 1, -1, key, poses, carried);
    const last = carriedNext(e, after + 1, 1, key, poses, carried);
    if (first < 0 || last < 0) {
      out.set(key, interpolatePose(pa, pb, (time - e[before].time) / (e[after].time - e[before].time)));
      continue;
    }
    const at = [first, before, after, last];
    out.set(
      key,
      hermitePose(
        at.map((j) => e[j].time),
        at.map((j) => /** @type {Pose} */ (poses(e[j]).get(key))),
        time,
      ),
    );
  }
  return out;
}
