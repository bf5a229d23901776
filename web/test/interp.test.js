// Snapshot playback: clock estimate, interpolation, partial snapshots and players leaving.

import assert from "node:assert/strict";
import { test } from "node:test";

import { ServerClock, SnapshotBuffer, slerpRows } from "../src/interp.js";

/**
 * A Snapshot as decode returns it, with one body per player.
 * @param {number} time
 * @param {Record<number, [number[], number[]]>} bodies id -> [position, quaternion]
 * @param {{full?: boolean, left?: number[]}} [extra]
 * @returns {import("../src/protocol.js").Snapshot}
 */
function snap(time, bodies, { full = false, left = [] } = {}) {
  return {
    t: "Snapshot",
    tick: Math.round(time * 500),
    server_time: time,
    bodies: Object.entries(bodies).map(([pid, [p, q]]) => ({
      player_id: Number(pid),
      positions: Float64Array.from(p),
      quaternions: Float64Array.from(q),
    })),
    props: [],
    contacts: [],
    full,
    joined: [],
    left,
    encoding: { position_bits: 10, quaternion_bits: 11 },
  };
}

const I = [1, 0, 0, 0];
const Z90 = [Math.SQRT1_2, 0, 0, Math.SQRT1_2];

test("positions lerp and quaternions slerp between two snapshots", () => {
  const b = new SnapshotBuffer();
  b.push(snap(1.0, { 7: [[0, 0, 1], I] }, { full: true }));
  b.push(snap(1.1, { 7: [[1, 0, 1], Z90] }));
  const mid = b.sample(1.05)?.avatars.get(7);
  if (!mid) throw new Error("no pose");
  assert.ok(Math.abs(mid.positions[0] - 0.5) < 1e-12);
  const half = Math.PI / 8; // 45 degrees about z, halved
  assert.ok(Math.abs(mid.quaternions[0] - Math.cos(half)) < 1e-9);
  assert.ok(Math.abs(mid.quaternions[3] - Math.sin(half)) < 1e-9);
  // Before the first and after the last: held.
  assert.equal(b.sample(0.5)?.avatars.get(7)?.positions[0], 0);
  assert.equal(b.sample(2.0)?.avatars.get(7)?.positions[0], 1);
});

test("an avatar carried every other snapshot moves smoothly between its samples", () => {
  // 60 Hz snapshots; avatar 7 (own) in every one, avatar 9 in every other, both moving at 1 m/s
  const b = new SnapshotBuffer();
  for (let i = 0; i < 12; i++) {
    const t = 1 + i / 60;
    /** @type {Record<number, [number[], number[]]>} */
    const bodies = { 7: [[t, 0, 1], I] };
    if (i % 2 === 0) bodies[9] = [[t, 2, 1], I];
    b.push(snap(t, bodies, { full: i === 0 }));
  }
  // between 1 + 2/60 and 1 + 8/60: 9 is where it was, not held and then jumping
  for (let k = 0; k <= 60; k++) {
    const t = 1 + 2 / 60 + (k / 60) * (6 / 60);
    const x = b.sample(t)?.avatars.get(9)?.positions[0] ?? NaN;
    assert.ok(Math.abs(x - t) < 1e-9, `at ${t}: ${x}`);
  }
  // after its newest sample (1 + 10/60) and before the next: its last pose, held
  assert.equal(b.sample(1 + 10.5 / 60)?.avatars.get(9)?.positions[0], 1 + 10 / 60);
  assert.ok(Math.abs((b.sample(1 + 10.5 / 60)?.avatars.get(7)?.positions[0] ?? NaN) - (1 + 10.5 / 60)) < 1e-9);
});

test("between four samples the avatar follows the curve through them: a quadratic exactly", () => {
  const b = new SnapshotBuffer();
  const x = (/** @type {number} */ t) => 3 * (t - 1) ** 2 - (t - 1);
  for (let i = 0; i < 12; i++) {
    const t = 1 + i / 60;
    /** @type {Record<number, [number[], number[]]>} */
    const bodies = { 7: [[0, 0, 1], I] };
    if (i % 2 === 0) bodies[9] = [[x(t), 2, 1], Z90];
    b.push(snap(t, bodies, { full: i === 0 }));
  }
  // samples of 9 at 0, 2, .., 10 / 60: the curve from 2/60 to 8/60
  for (let k = 0; k <= 30; k++) {
    const t = 1 + 2 / 60 + (k / 30) * (6 / 60);
    const pose = b.sample(t)?.avatars.get(9);
    assert.ok(Math.abs((pose?.positions[0] ?? NaN) - x(t)) < 1e-9, `at ${t}`);
    assert.ok(Math.abs((pose?.quaternions[3] ?? NaN) - Math.SQRT1_2) < 1e-12);
  }
});

test("slerp takes the short way when the signs differ", () => {
  const out = slerpRows(Float64Array.from(I), Float64Array.from([-1, 0, 0, 0]), 0.5, new Float64Array(4));
  assert.ok(Math.abs(Math.abs(out[0]) - 1) < 1e-12);
});

test("a partial snapshot keeps the others; left and full snapshots drop them", () => {
  const b = new SnapshotBuffer();
  b.push(snap(1.0, { 7: [[0, 0, 1], I], 9: [[2, 0, 1], I] }, { full: true }));
  b.push(snap(1.1, { 7: [[1, 0, 1], I] }));
  assert.deepEqual([...(b.sample(1.1)?.avatars.keys() ?? [])].sort(), [7, 9]);
  b.push(snap(1.2, { 7: [[1, 0, 1], I] }, { left: [9] }));
  assert.deepEqual([...(b.sample(1.2)?.avatars.keys() ?? [])], [7]);
  b.push(snap(1.3, { 9: [[1, 0, 1], I] }, { full: true }));
  assert.deepEqual([...(b.sample(1.3)?.avatars.keys() ?? [])], [9]);
});

test("old snapshots are dropped and time going back starts afresh", () => {
  const b = new SnapshotBuffer(0.5);
  for (let i = 0; i < 120; i++) b.push(snap(i / 60, { 1: [[i, 0, 0], I] }, { full: i === 0 }));
  assert.ok(b.entries.length <= 32);
  b.push(snap(0.1, { 1: [[0, 0, 0], I] }, { full: true }));
  assert.equal(b.entries.length, 1);
});

test("the clock follows the earliest arrivals and resets on a jump", () => {
  const c = new ServerClock({ creep: 0.02 });
  assert.equal(c.serverNow(5), null);
  c.observe(10.0, 100.05); // 50 ms late
  c.observe(10.1, 100.11); // 10 ms late: offset jumps up
  assert.ok(Math.abs(/** @type {number} */ (c.offset) - (10.1 - 100.11)) < 1e-12);
  c.observe(10.2, 100.3); // 100 ms late: creeps down by at most 0.02 s/s
  assert.ok(/** @type {number} */ (c.offset) > 10.1 - 100.11 - 0.005);
  assert.equal(c.observe(500, 100.4), true); // a restarted server
  assert.ok(Math.abs(/** @type {number} */ (c.serverNow(100.4)) - 500) < 1e-9);
});
