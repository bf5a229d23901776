// The room's geometry from GET /rooms/<room>/geometry, fetched again when players join or
// leave or an unknown player id turns up (at most one request at a time, and not more
// often than every `minInterval` ms for the same reason).

/**
 * @typedef {import("./scene.js").Geometry} Geometry
 */

export class GeometrySource {
  /**
   * @param {string} url
   * @param {(geometry: Geometry) => void} onGeometry
   * @param {object} [options]
   * @param {number} [options.minInterval] [ms] between requests
   * @param {(err: Error) => void} [options.onError]
   */
  constructor(url, onGeometry, { minInterval = 1000, onError = () => {} } = {}) {
    this.url = url;
    this.onGeometry = onGeometry;
    this.onError = onError;
    this.minInterval = minInterval;
    /** @type {Geometry | null} */
    this.geometry = null;
    this.inFlight = false;
    this.again = false;
    this.lastRequest = -Infinity;
    this.fetches = 0;
    this.failures = 0; // in a row: the retry interval doubles with each, up to 30 s
    /** @type {ReturnType<typeof setTimeout> | undefined} */
    this.timer = undefined;
  }

  /**
   * Fetch now, or as soon as the running request ends and `interval` ms have passed since
   * the last one.
   * @param {number} [interval] [ms]
   */
  refresh(interval = this.minInterval) {
    if (this.inFlight) {
      this.again = true;
      return;
    }
    if (this.failures) interval = Math.max(interval, Math.min(30000, this.minInterval * 2 ** this.failures));
    const wait = this.lastRequest + interval - performance.now();
    if (wait > 0) {
      if (this.timer === undefined) {
        this.timer = setTimeout(() => {
          this.timer = undefined;
          this.refresh();
        }, wait);
      }
      return;
    }
    this.load();
  }

  async load() {
    this.inFlight = true;
    this.again = false;
    this.lastRequest = performance.now();
    this.fetches++;
    try {
      const response = await fetch(this.url, { cache: "no-store" });
      if (!response.ok) throw new Error(`${this.url}: HTTP ${response.status}`);
      const geometry = /** @type {Geometry} */ (await response.json());
      this.geometry = geometry;
      this.failures = 0;
      this.onGeometry(geometry);
    } catch (err) {
      this.failures++;
      this.onError(err instanceof Error ? err : new Error(String(err)));
      this.again = true; // try again, later and later
    } finally {
      this.inFlight = false;
    }
    if (this.again) {
      this.refresh(Math.min(30000, this.minInterval * 2 ** this.failures));
    }
  }

  /**
   * Does the geometry know this player?
   * @param {number} playerId
   */
  knows(playerId) {
    return Boolean(this.geometry?.avatars && String(playerId) in this.geometry.avatars);
  }

  /**
   * Look at a snapshot: refetch when its `joined` or `left` are not empty, or it has a
   * player (or prop) the geometry does not know (then at most every 5 intervals, in case
   * the server's geometry lags behind or never lists it).
   * @param {import("./protocol.js").Snapshot} snapshot
   */
  check(snapshot) {
    if (this.geometry === null) {
      this.refresh();
      return;
    }
    const unknown =
      snapshot.bodies.some((b) => !this.knows(b.player_id)) ||
      snapshot.props.some((p) => !(this.geometry?.props && p.name in this.geometry.props));
    if (snapshot.joined.length || snapshot.left.length) this.refresh();
    else if (unknown) this.refresh(5 * this.minInterval);
  }
}
