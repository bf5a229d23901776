// The Upstream encoder against the golden frames of tests/golden (written by the Python
// reference implementation): the same arrays give the same bytes, key and delta batches.

import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";
import { fileURLToPath } from "node:url";

import { decode as unpackMsgpack, encode as packMsgpack } from "@msgpack/msgpack";

import { UpstreamHistory, decode, encodeUpstream } from "../src/protocol.js";

const GOLDEN = fileURLToPath(new URL("../../tests/golden/", import.meta.url));
/** @param {string} name */
const frame = (name) => new Uint8Array(readFileSync(`${GOLDEN}${name}.msgpack`));
const EXPECTED = JSON.parse(readFileSync(`${GOLDEN}expected.json`, "utf8"));

/** @param {any} e an expected.json Upstream entry */
function fromExpected(e) {
  return {
    first_step: e.first_step,
    nq: e.targets[0].length,
    nv: e.torques === null ? 0 : e.torques[0].length,
    targets: e.targets.flat(),
    k_stiff: e.k_stiff,
    torques: e.torques === null ? null : e.torques.flat(),
    target_velocities: e.target_velocities === null ? null : e.target_velocities.flat(),
    encoding: e.encoding,
  };
}

test("encodeUpstream writes the golden key and delta batches byte for byte", () => {
  const history = new UpstreamHistory();
  const first = encodeUpstream(fromExpected(EXPECTED.upstream), history);
  assert.deepEqual(Buffer.from(first), Buffer.from(frame("upstream")));
  const second = encodeUpstream(fromExpected(EXPECTED.upstream_delta), history);
  assert.deepEqual(Buffer.from(second), Buffer.from(frame("upstream_delta")));
  // without a history every batch is a key batch: the first golden frame again
  assert.deepEqual(Buffer.from(encodeUpstream(fromExpected(EXPECTED.upstream))), Buffer.from(frame("upstream")));
});

test("per-column steps and per-array orders (protocol 3): the golden stream byte for byte", () => {
  // the key batch carries `encoding` and `column_bits`, the delta batch neither
  const history = new UpstreamHistory();
  const key = encodeUpstream(fromExpected(EXPECTED.upstream_columns), history);
  assert.deepEqual(Buffer.from(key), Buffer.from(frame("upstream_columns")));
  const delta = encodeUpstream(fromExpected(EXPECTED.upstream_columns_delta), history);
  assert.deepEqual(Buffer.from(delta), Buffer.from(frame("upstream_columns_delta")));
  // and they decode to the arrays on their grids (2^6 N for the first torque column)
  const dec = new UpstreamHistory();
  const a = /** @type {any} */ (decode(frame("upstream_columns"), { upstream: dec }));
  const b = /** @type {any} */ (decode(frame("upstream_columns_delta"), { upstream: dec }));
  assert.deepEqual(Array.from(a.torques), EXPECTED.upstream_columns.torques.flat());
  assert.deepEqual(Array.from(b.torques), EXPECTED.upstream_columns_delta.torques.flat());
  assert.deepEqual(Array.from(b.target_velocities), EXPECTED.upstream_columns_delta.target_velocities.flat());
  assert.deepEqual(b.encoding.torque_offsets, [-10, -6, 0, 2]);
  // a delta batch that names an encoding is malformed: it has its stream's
  const again = new UpstreamHistory();
  decode(frame("upstream_columns"), { upstream: again });
  const wire = /** @type {Record<string, unknown>} */ (unpackMsgpack(frame("upstream_columns_delta")));
  const wrong = packMsgpack({ ...wire, encoding: [2, 11, 4, 0, 8, 1, 1] });
  assert.throws(() => decode(wrong, { upstream: again }), { code: "malformed" });
  assert.equal(b.first_step, 10);
});

test("offsets must match their array's columns", () => {
  const m = fromExpected(EXPECTED.upstream_columns);
  m.encoding = { ...m.encoding, torque_offsets: [0, 0] };
  assert.throws(() => encodeUpstream(m), { code: "bad_shape" });
  m.encoding = { ...m.encoding, torque_offsets: [-13, 0, 0, 0] }; // 2^-9: below 2^-8
  assert.throws(() => encodeUpstream(m), { code: "out_of_range" });
});

test("encodeUpstream writes the golden masked batch byte for byte, and it decodes", () => {
  const data = encodeUpstream(fromExpected(EXPECTED.upstream_masked));
  assert.deepEqual(Buffer.from(data), Buffer.from(frame("upstream_masked")));
  const msg = /** @type {any} */ (decode(frame("upstream_masked")));
  assert.deepEqual(Array.from(msg.targets), EXPECTED.upstream_masked.targets.flat());
});

test("JS-encoded batches with velocities decode in JS to the quantised arrays", () => {
  const enc = new UpstreamHistory();
  const dec = new UpstreamHistory();
  const nq = 5;
  const nv = 5;
  for (let b = 0; b < 4; b++) {
    const n = 10;
    const t = (/** @type {number} */ i, /** @type {number} */ j) => Math.sin(0.01 * (10 * b + i) + j);
    const m = {
      first_step: 10 * b,
      nq,
      nv,
      targets: Array.from({ length: n * nq }, (_, x) => t(Math.floor(x / nq), x % nq)),
      k_stiff: Array.from({ length: n }, (_, i) => 1 + 0.3 * i),
      torques: Array.from({ length: n * nv }, (_, x) => 40 * t(Math.floor(x / nv), x % nv)),
      target_velocities: Array.from({ length: n * nq }, (_, x) => 0.01 * x),
    };
    const msg = /** @type {any} */ (decode(encodeUpstream(m, enc), { upstream: dec }));
    assert.equal(msg.n, n);
    const steps = /** @type {[string, number][]} */ ([["targets", 2 ** -11], ["k_stiff", 2 ** -8], ["torques", 2 ** -4], ["target_velocities", 2 ** -7]]);
    for (const [name, step] of steps) {
      const want = /** @type {number[]} */ (m[/** @type {keyof typeof m} */ (name)]);
      want.forEach((w, i) => assert.ok(Math.abs(msg[name][i] - w) <= step / 2, `${name}[${i}] batch ${b}`));
    }
  }
});

test("encodeUpstream refuses what the server would refuse, with the protocol's codes", () => {
  const ok = fromExpected(EXPECTED.upstream);
  assert.throws(() => encodeUpstream({ ...ok, k_stiff: [2, 2, 9.5] }), { code: "out_of_range" });
  assert.throws(() => encodeUpstream({ ...ok, k_stiff: [2, 2, 0.5] }), { code: "out_of_range" });
  assert.throws(() => encodeUpstream({ ...ok, targets: ok.targets.slice(1) }), { code: "bad_shape" });
  assert.throws(() => encodeUpstream({ ...ok, torques: [NaN, ...ok.torques.slice(1)] }), { code: "not_finite" });
  assert.throws(() => encodeUpstream({ ...ok, k_stiff: [] , targets: []}), { code: "bad_shape" });
  assert.throws(() => encodeUpstream({ ...ok, targets: ok.targets.map(() => 1e5) }), { code: "out_of_range" });
});
