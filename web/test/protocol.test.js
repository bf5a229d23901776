// The JavaScript protocol module against the golden frames of tests/golden (written by
// tests/golden/make_golden.py from the Python reference implementation).

import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";
import { fileURLToPath } from "node:url";

import {
  PROTOCOL_VERSION,
  ProtocolError,
  SnapshotHistory,
  UpstreamHistory,
  decode,
  encodeBye,
  encodeHello,
  encodePing,
} from "../src/protocol.js";
import { columns, maskedDecode, maskedEncode } from "../src/masked.js";
import { riceDecode, riceEncode, unzigzag, zigzag } from "../src/rice.js";

const GOLDEN = fileURLToPath(new URL("../../tests/golden/", import.meta.url));
/** @param {string} name */
const frame = (name) => new Uint8Array(readFileSync(`${GOLDEN}${name}.msgpack`));
const EXPECTED = JSON.parse(readFileSync(`${GOLDEN}expected.json`, "utf8"));

// Quantisation steps: positions 2^-10 m, quaternions 2^-11, targets 2^-11, torques 2^-4,
// k_stiff 2^-8. The golden values lie on their grids, so they must come back within half a
// step (exactly, in fact); f4 columns (props, contacts) within float32 rounding.
const STEP = {
  positions: 2 ** -10,
  quaternions: 2 ** -11,
  targets: 2 ** -11,
  torques: 2 ** -4,
  k_stiff: 2 ** -8,
  target_velocities: 2 ** -7,
};
const F32 = 1e-6;

/**
 * @param {ArrayLike<number>} got
 * @param {number[]} want flat
 * @param {number} tolerance
 * @param {string} what
 */
function close(got, want, tolerance, what) {
  assert.equal(got.length, want.length, `${what}: length`);
  for (let i = 0; i < want.length; i++) {
    assert.ok(
      Math.abs(got[i] - want[i]) <= tolerance,
      `${what}[${i}] = ${got[i]}, expected ${want[i]} (within ${tolerance})`,
    );
  }
}

/**
 * Compare a decoded message with its expected.json entry: numbers and nested arrays
 * within `tolerance`, typed arrays against nested lists, "t" of nested entries ignored.
 * @param {any} got
 * @param {any} want
 * @param {string} path
 * @param {number} tolerance
 */
function match(got, want, path, tolerance = 0) {
  if (want === null) {
    assert.equal(got, null, path);
  } else if (Array.isArray(want) && (ArrayBuffer.isView(got) || Array.isArray(want[0]))) {
    // numeric arrays: typed arrays (flat) against nested lists
    const key = path.split(".").pop() ?? "";
    const step = /** @type {Record<string, number>} */ (STEP)[key];
    close(got, want.flat(Infinity), step ? step / 2 : tolerance, path);
  } else if (Array.isArray(want)) {
    assert.ok(Array.isArray(got) || ArrayBuffer.isView(got), `${path}: a list`);
    assert.equal(got.length, want.length, `${path}: length`);
    want.forEach((w, i) => match(got[i], w, `${path}[${i}]`, tolerance));
  } else if (typeof want === "object") {
    for (const [key, value] of Object.entries(want)) {
      if (key === "t" && path.includes(".")) continue; // AvatarBodies, PropPose, ... are plain
      assert.ok(key in got, `${path}.${key} is missing`);
      match(got[key], value, `${path}.${key}`, tolerance);
    }
  } else if (typeof want === "number") {
    assert.ok(Math.abs(got - want) <= tolerance, `${path} = ${got}, expected ${want}`);
  } else {
    assert.equal(got, want, path);
  }
}

test("every single golden frame decodes to expected.json", () => {
  for (const name of ["hello", "welcome", "refuse", "ping", "pong", "error", "bye"]) {
    const msg = decode(frame(name));
    assert.equal(msg.t, EXPECTED[name].t);
    match(msg, EXPECTED[name], name);
  }
});

test("snapshot then snapshot_delta decode in one history", () => {
  const history = new SnapshotHistory();
  const first = /** @type {import("../src/protocol.js").Snapshot} */ (
    decode(frame("snapshot"), history)
  );
  match(first, EXPECTED.snapshot, "snapshot", F32);
  assert.ok(first.bodies[0].positions instanceof Float64Array);
  assert.equal(first.bodies[0].positions.length, 3 * 3);
  assert.equal(first.bodies[0].quaternions.length, 3 * 4);
  assert.deepEqual(history.players(), [7]);
  const second = decode(frame("snapshot_delta"), { snapshots: history });
  match(second, EXPECTED.snapshot_delta, "snapshot_delta", F32);
});

test("the coarse stream (mode 3, coarse avatars) decodes frame by frame to expected.json", () => {
  const history = new SnapshotHistory();
  for (let k = 0; k < 4; k++) {
    const name = `snapshot_coarse_${k}`;
    const msg = /** @type {import("../src/protocol.js").Snapshot} */ (decode(frame(name), history));
    match(msg, EXPECTED[name], name, F32);
    assert.deepEqual(msg.coarse, k < 3 ? [0, 2] : [0, 1]);
  }
  // its last frame refers to three earlier frames of player 4
  assert.throws(() => decode(frame("snapshot_coarse_3"), new SnapshotHistory()), /malformed: .*mode 3 delta/);
});

test("the masked golden snapshot decodes to expected.json", () => {
  const msg = decode(frame("snapshot_masked"), new SnapshotHistory());
  match(msg, EXPECTED.snapshot_masked, "snapshot_masked", F32);
});

test("masked blocks round-trip, are never longer than plain, and refuse bad masks", () => {
  let seed = 7;
  const rand = () => ((seed = (seed * 1103515245 + 12345) % 2 ** 31) / 2 ** 31);
  for (let trial = 0; trial < 200; trial++) {
    const rows = 1 + Math.floor(rand() * 10);
    const k = 1 + Math.floor(rand() * 40);
    const still = Array.from({ length: k }, () => rand() < 0.7);
    const values = Array.from({ length: rows * k }, (_, i) => (still[i % k] ? 0 : Math.floor(rand() * 9)));
    const sizes = [k, (rows - 1) * k];
    const block = maskedEncode(values, sizes, columns(rows, k), k);
    assert.ok(block.length <= riceEncode(values, sizes).length);
    assert.deepEqual(maskedDecode(block, sizes, columns(rows, k), k, "x"), values);
  }
  const units = columns(2, 7);
  assert.throws(() => maskedDecode(new Uint8Array([0xff]), [14], units, 7, "x"), /truncated unit mask/);
  assert.throws(() => maskedDecode(new Uint8Array([0xff, 0x01, 0x00]), [14], units, 7, "x"), /bad padding/);
  assert.throws(() => maskedDecode(new Uint8Array([0xff, 0x80]), [14], units, 7, "x"), /truncated Rice/);
});

test("snapshot_delta without its history is malformed", () => {
  assert.throws(() => decode(frame("snapshot_delta")), { name: "ProtocolError", code: "malformed" });
  assert.throws(() => decode(frame("snapshot_delta"), new SnapshotHistory()), /malformed: .*delta/);
});

test("a frame that fails leaves the history as it was", () => {
  const history = new SnapshotHistory();
  decode(frame("snapshot"), history);
  const bad = frame("snapshot_delta").slice(0, -1);
  assert.throws(() => decode(bad, history), ProtocolError);
  decode(frame("snapshot_delta"), history); // still decodes
});

test("a full snapshot resets the history; left players are forgotten", () => {
  const history = new SnapshotHistory();
  decode(frame("snapshot"), history);
  decode(frame("snapshot_delta"), history);
  decode(frame("snapshot"), history);
  const again = decode(frame("snapshot_delta"), history);
  match(again, EXPECTED.snapshot_delta, "snapshot_delta", F32);
  history.commit({ position_bits: 10, quaternion_bits: 11 }, false, new Map(), [7]);
  assert.deepEqual(history.players(), []);
  assert.throws(() => decode(frame("snapshot_delta"), history), { code: "malformed" });
});

test("upstream then upstream_delta decode in one history", () => {
  const history = new UpstreamHistory();
  const first = decode(frame("upstream"), { upstream: history });
  match(first, EXPECTED.upstream, "upstream");
  const second = decode(frame("upstream_delta"), { upstream: history });
  match(second, EXPECTED.upstream_delta, "upstream_delta");
  assert.throws(() => decode(frame("upstream_delta")), { code: "malformed" });
  // Decoding the delta twice: the second one does not continue the stream any more.
  assert.throws(() => decode(frame("upstream_delta"), { upstream: history }), { code: "malformed" });
});

test("encodeHello and encodePing write the golden bytes", () => {
  const h = EXPECTED.hello;
  const hello = encodeHello({
    player_name: h.player_name,
    avatar: h.avatar,
    token: h.token,
    mode: h.mode,
    method: h.method,
  });
  assert.deepEqual(Buffer.from(hello), Buffer.from(frame("hello")));
  assert.deepEqual(Buffer.from(encodePing(12.25)), Buffer.from(frame("ping")));
  assert.deepEqual(Buffer.from(encodeBye("leaving")), Buffer.from(frame("bye")));
});

test("a spectator's Hello round-trips", () => {
  const msg = decode(encodeHello({ player_name: "watcher", mode: "spectator" }));
  assert.deepEqual(msg, {
    t: "Hello",
    protocol_version: PROTOCOL_VERSION,
    player_name: "watcher",
    avatar: null,
    avatar_hash: null,
    token: null,
    mode: "spectator",
    method: "PLIANT",
    resume_id: null,
  });
  assert.deepEqual(decode(encodePing(3)), { t: "Ping", client_time: 3 });
  assert.deepEqual(decode(encodePing(1234.5678)), { t: "Ping", client_time: 1234.5678 });
});

test("encoders refuse invalid messages", () => {
  assert.throws(() => encodeHello({ player_name: "", mode: "spectator" }), { code: "out_of_range" });
  assert.throws(() => encodeHello({ player_name: "a\nb", mode: "spectator" }), { code: "out_of_range" });
  assert.throws(() => encodeHello({ player_name: "x", mode: "full" }), { code: "malformed" });
  assert.throws(
    () => encodeHello({ player_name: "x", mode: "spectator", avatar_hash: "0".repeat(64) }),
    { code: "malformed" },
  );
  assert.throws(() => encodePing(NaN), { code: "not_finite" });
});

test("a truncated frame throws a clear Error", () => {
  for (const name of ["snapshot", "welcome", "hello", "ping"]) {
    const data = frame(name);
    for (const cut of [1, 5, Math.floor(data.length / 2), data.length - 1]) {
      assert.throws(
        () => decode(data.slice(0, cut), new SnapshotHistory()),
        (err) =>
          err instanceof Error &&
          err instanceof ProtocolError &&
          err.code === "malformed" &&
          /^malformed: not a msgpack frame/.test(err.message),
        `${name} cut at ${cut}`,
      );
    }
  }
  assert.throws(() => decode(new Uint8Array(0)), { code: "malformed" });
});

test("frame-level errors carry the protocol's codes", () => {
  const ping = frame("ping");
  assert.throws(() => decode(new Uint8Array([0x91, 0x01])), { code: "malformed" }); // a list
  assert.throws(() => decode(new Uint8Array([...ping, 0x00])), { code: "malformed" }); // extra
  assert.throws(() => decode(new Uint8Array(300 * 1024)), { code: "too_large" });
  // {"t": "Nope", "v": 3}
  const nope = new Uint8Array([0x82, 0xa1, 0x74, 0xa4, 0x4e, 0x6f, 0x70, 0x65, 0xa1, 0x76, 0x03]);
  assert.throws(() => decode(nope), { code: "bad_type" });
  // {"t": "Bye", "v": 2, "reason": ""}: version 3 changed the Upstream batch
  const v2 = new Uint8Array([
    0x83, 0xa1, 0x74, 0xa3, 0x42, 0x79, 0x65, 0xa1, 0x76, 0x02, 0xa6, 0x72, 0x65, 0x61, 0x73,
    0x6f, 0x6e, 0xa0,
  ]);
  assert.throws(() => decode(v2), { code: "version_mismatch" });
  // {"t": "Bye", "v": 3, "reason": "", "x": 0}
  const extra = new Uint8Array([
    0x84, 0xa1, 0x74, 0xa3, 0x42, 0x79, 0x65, 0xa1, 0x76, 0x03, 0xa6, 0x72, 0x65, 0x61, 0x73,
    0x6f, 0x6e, 0xa0, 0xa1, 0x78, 0x00,
  ]);
  assert.throws(() => decode(extra), /malformed: Bye has unknown fields \["x"\]/);
  // {"t": "Bye", "v": 3}
  const missing = new Uint8Array([0x82, 0xa1, 0x74, 0xa3, 0x42, 0x79, 0x65, 0xa1, 0x76, 0x03]);
  assert.throws(() => decode(missing), /malformed: Bye.reason is missing/);
});

test("Rice blocks round-trip and match the worked example", () => {
  // docs/protocol.md section 8: the golden upstream's torques.
  const block = new Uint8Array([0x05, 0x00, 0x00, 0xb3, 0x21, 0x03, 0x88]);
  const values = riceDecode(block, [3, 3, 3], "torques");
  assert.deepEqual(values, [48, 71, 2, 2, 0, 1, 0, 0, 0]);
  assert.deepEqual(values.map(unzigzag), [24, -36, 1, 1, 0, -1, 0, 0, 0]);
  assert.deepEqual([...riceEncode(values, [3, 3, 3])], [...block]);
  let seed = 1;
  const rand = () => ((seed = (seed * 1103515245 + 12345) % 2 ** 31) / 2 ** 31);
  for (let trial = 0; trial < 200; trial++) {
    const sizes = [1 + Math.floor(rand() * 5), Math.floor(rand() * 20), 1 + Math.floor(rand() * 30)];
    const scale = 2 ** Math.floor(rand() * 20);
    const n = sizes.reduce((a, b) => a + b, 0);
    const r = Array.from({ length: n }, () => Math.floor((rand() - 0.5) * scale));
    const z = r.map(zigzag);
    const data = riceEncode(z, sizes);
    assert.deepEqual(riceDecode(data, sizes, "x").map(unzigzag), r);
  }
  assert.throws(() => riceDecode(new Uint8Array([27]), [1], "x"), /Rice parameter above 26/);
  assert.throws(() => riceDecode(new Uint8Array([0, 0x00, 0x00]), [1], "x"), /bad padding/);
  assert.throws(() => riceDecode(new Uint8Array([0, 0x01]), [1], "x"), /bad padding/);
  assert.deepEqual(riceDecode(new Uint8Array([0, 0x00]), [1], "x"), [0]);
  assert.throws(() => riceDecode(new Uint8Array([0]), [1], "x"), /truncated/);
});
