// The performer page's pure parts: the WebXR -> avatar mapping and calibration, the record
// stream's pacing and batches (decoded back with the protocol module), the trigger map and
// the words for every Refuse and Error code.

import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";
import { fileURLToPath } from "node:url";

import { Performer } from "../src/performer.js";
import { UpstreamHistory, decode } from "../src/protocol.js";
import { CODE_TEXTS, breaksStream, describe } from "../src/refusals.js";
import { kStiffFromTrigger } from "../src/xr_input.js";
import { quatToMat } from "../src/ik.js";
import { applyCalibration, calibrate, gripToHandQuat, quatMul, xrToAvatarPos, xrToAvatarQuat, yawOf } from "../src/xr_mapping.js";

const close = (/** @type {number} */ a, /** @type {number} */ b, eps = 1e-9) =>
  assert.ok(Math.abs(a - b) <= eps, `${a} != ${b}`);

test("WebXR's axes map onto the avatar's: -Z forward is +X, X right is -Y, Y up is +Z", () => {
  assert.deepEqual(xrToAvatarPos([0, 0, -1]), [1, -0, 0]);
  assert.deepEqual(xrToAvatarPos([1, 0, 0]), [-0, -1, 0]);
  assert.deepEqual(xrToAvatarPos([0, 1, 0]), [-0, -0, 1]);
  const level = xrToAvatarQuat({ x: 0, y: 0, z: 0, w: 1 });
  [1, 0, 0, 0].forEach((v, i) => close(level[i], v));
  // turned 90 deg left in XR (about +Y): facing -X_xr, which is +Y in the avatar's axes
  const s = Math.SQRT1_2;
  close(yawOf(xrToAvatarQuat({ x: 0, y: s, z: 0, w: s })), Math.PI / 2);
});

test("the calibration puts the standing head on the avatar's eyes, scaled and turned", () => {
  const eye = [0.08, 0, 1.54];
  const yaw = 0.7;
  const head = [2, 1, 1.8];
  const q = [Math.cos(yaw / 2), 0, 0, Math.sin(yaw / 2)];
  const c = calibrate(head, q, eye);
  close(c.scale, 1.54 / 1.8);
  const h = applyCalibration(c, head, q);
  h.pos.forEach((v, i) => close(v, eye[i]));
  close(yawOf(h.quat), 0);
  // a hand 0.36 m in front of the head (along its heading) lands 0.36 * scale in front of the eyes
  const hand = applyCalibration(c, [2 + 0.36 * Math.cos(yaw), 1 + 0.36 * Math.sin(yaw), 1.8], q);
  close(hand.pos[0], eye[0] + 0.36 * c.scale);
  close(hand.pos[1], 0);
  assert.throws(() => calibrate([0, 0, 0.2], q, eye), /stand up straight/);
  assert.deepEqual(quatMul([1, 0, 0, 0], [0, 1, 0, 0]), [0, 1, 0, 0]);
});

test("a grip held like a torch at the side turns the hand bone fingers down, back of the hand out", () => {
  // WebXR's grip at identity: the held rod (toward the thumb) along -Z, forward; the back of
  // the right hand toward +X (right), of the left toward -X. The hand bones' T-pose axes:
  // fingers out along -Y (right) or +Y (left), the back of the hand +Z.
  const column = (/** @type {number[]} */ r, /** @type {number} */ j) => [r[j], r[3 + j], r[6 + j]];
  const level = { x: 0, y: 0, z: 0, w: 1 };
  const right = quatToMat(gripToHandQuat("right", level));
  const left = quatToMat(gripToHandQuat("left", level));
  column(right, 1).forEach((v, i) => close(-v, [0, 0, -1][i], 1e-12)); // fingers down
  column(left, 1).forEach((v, i) => close(v, [0, 0, -1][i], 1e-12));
  column(right, 2).forEach((v, i) => close(v, [0, -1, 0][i], 1e-12)); // backs outward
  column(left, 2).forEach((v, i) => close(v, [0, 1, 0][i], 1e-12));
  // the T pose's own hands, palm-down fists with the thumbs forward, are the bones'
  // identity: the right grip's back (X) up, its rod (-Z) forward, a quarter turn about +Z
  // in XR's axes; the left's back (-X) up, a quarter turn about -Z
  const s = Math.SQRT1_2;
  const tRight = gripToHandQuat("right", { x: 0, y: 0, z: s, w: s });
  const tLeft = gripToHandQuat("left", { x: 0, y: 0, z: -s, w: s });
  close(Math.abs(tRight[0]), 1, 1e-12);
  close(Math.abs(tLeft[0]), 1, 1e-12);
});

test("the trigger maps onto k_stiff 1 at rest, 9 pressed, clamped", () => {
  assert.equal(kStiffFromTrigger(0), 1);
  assert.equal(kStiffFromTrigger(1), 9);
  assert.equal(kStiffFromTrigger(0.5), 5);
  assert.equal(kStiffFromTrigger(2), 9);
  assert.equal(kStiffFromTrigger(-1), 1);
});

test("the performer sends one batch per 10 due steps, quantised, continuing its stream", () => {
  let now = 100;
  /** @type {Uint8Array[]} */
  const sent = [];
  const nq = 4;
  const p = new Performer({
    mode: "thin",
    tracker: null,
    nq,
    timestep: 0.002,
    send: (f) => sent.push(f),
    now: () => now,
    start: new Float64Array([0.1, 0.2, 0.3, 0.4]),
  });
  assert.equal(p.pump(), 0);
  now += 0.0199; // 9.95 steps: not a whole batch yet
  assert.equal(p.pump(), 0);
  now += 0.0201; // 20 steps
  p.setTarget(new Float64Array([0.5, 0.25, 1.0001, -0.3]), new Float64Array([1, 0, 0, 0]));
  p.setKStiff(12); // clamped to 9
  assert.equal(p.pump(), 2);
  const history = new UpstreamHistory();
  const msgs = sent.map((f) => /** @type {any} */ (decode(f, { upstream: history })));
  assert.deepEqual(msgs.map((m) => m.first_step), [0, 10]);
  assert.equal(msgs[1].torques, null); // thin: no torques
  assert.deepEqual([...msgs[1].k_stiff], Array(10).fill(9));
  close(msgs[1].targets[2], Math.floor(1.0001 * 2048 + 0.5) / 2048, 0);
  close(msgs[1].target_velocities[0], 1, 0);
  // far behind (a stalled page): it skips ahead rather than sending a backlog
  now += 5;
  p.pump();
  const last = /** @type {any} */ (decode(sent[sent.length - 1], { upstream: history }));
  assert.ok(last.first_step >= 2490 && p.skipped > 2000, `${last.first_step}`);
});

test("after the server dropped frames, the next batch is a key batch a fresh decoder reads", () => {
  let now = 0;
  /** @type {Uint8Array[]} */
  const sent = [];
  const p = new Performer({ mode: "thin", tracker: null, nq: 3, timestep: 0.002, send: (f) => sent.push(f), now: () => now, start: new Float64Array([0.1, 0.2, 0.3]) });
  now += 0.04;
  assert.equal(p.pump(), 2);
  const delta = sent[1];
  assert.throws(() => decode(delta, { upstream: new UpstreamHistory() })); // needs the first
  const gap = { code: "malformed", message: "Upstream: a delta batch that does not continue the stream: frames were dropped (rate_limited); send a key batch" };
  assert.ok(breaksStream({ code: "rate_limited", message: "frames dropped" }) && breaksStream(gap));
  assert.ok(!breaksStream({ code: "malformed", message: "a bad frame" }));
  p.history.reset(); // what the worker does on such an Error
  now += 0.02;
  assert.equal(p.pump(), 1);
  const fresh = /** @type {any} */ (decode(sent[2], { upstream: new UpstreamHistory() }));
  assert.equal(fresh.first_step, 20);
});

test("every Refuse and Error code of the protocol has words, and unknown ones still say something", () => {
  const codes = readFileSync(fileURLToPath(new URL("../../shared/protocol/codes.py", import.meta.url)), "utf8");
  const all = [...codes.matchAll(/= "([a-z_]+)"/g)].map((m) => m[1]);
  assert.ok(all.length >= 17);
  for (const code of all) assert.ok(CODE_TEXTS[code], `no text for ${code}`);
  assert.match(describe("room_full", "12 of 12"), /The room is full.*room_full: 12 of 12/);
  assert.match(describe("new_code", ""), /new_code/);
});
