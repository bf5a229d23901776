// The JavaScript side of the Python golden tests (tests/web/test_golden_js.py): reads one
// JSON request on stdin, writes one JSON answer on stdout.
//   {"op": "encode_upstream", "batches": [{first_step, nq, nv, targets, ...}, ...]}
//       -> {"frames": [base64, ...]}   (one UpstreamHistory across the batches)
//   {"op": "load", "mjcf": "..."} -> {"nq", "nv", "nu", "integrator", "version"} or {"error"}
//   {"op": "torque", "mjcf", "kp", "kv", "q", "v", "target", "k_stiff",
//    "target_velocity", "steps"}
//       -> {"torques": [[...], ...], "q": [[...], ...]}  (BrowserTracker from (q, v))
//   {"op": "rtf", "mjcf", "kp", "kv", "steps"} -> {"us_per_step", "rtf"}
//   {"op": "ik", "mjcf", "joint_names", "avatar", "samples": [sample | xr, ...], "solves"}
//       -> {"results": [{"q", "sample", "eye", "palms", "wrists", "shoulders"}, ...]}  (ThreePointIK, warm-started
//       across the samples, `solves` solves each; a sample is ik.js's ThreePointSample, an
//       `xr` one is WebXR poses {head, left, right: {position, orientation}}, the grips,
//       mapped as the page maps them and calibrated on the first)

import loadMujoco from "@mujoco/mujoco";

import { ThreePointIK, palmOffsets } from "../src/ik.js";
import { UpstreamHistory, encodeUpstream } from "../src/protocol.js";
import { BrowserTracker } from "../src/tracker.js";
import { sampleFromXr } from "../src/xr_input.js";

const chunks = [];
for await (const chunk of process.stdin) chunks.push(chunk);
const req = JSON.parse(Buffer.concat(chunks).toString("utf8"));

/** @param {any} r */
async function answer(r) {
  if (r.op === "encode_upstream") {
    const history = new UpstreamHistory();
    const frames = r.batches.map((/** @type {any} */ b) =>
      Buffer.from(encodeUpstream(b, history)).toString("base64"),
    );
    return { frames };
  }
  const mj = await loadMujoco();
  if (r.op === "load") {
    let m;
    try {
      m = mj.MjModel.from_xml_string(r.mjcf);
    } catch (exc) {
      return { error: String(exc instanceof Error ? exc.message : exc) };
    }
    return { nq: m.nq, nv: m.nv, nu: m.nu, integrator: m.opt.integrator, version: mj.mj_versionString() };
  }
  if (r.op === "ik") {
    const ik = new ThreePointIK(mj, r.mjcf, r.joint_names, { palms: palmOffsets(r.avatar) });
    /** @type {any} */
    let calibration = null;
    const results = r.samples.map((/** @type {any} */ s) => {
      let sample = s;
      if (s.xr) {
        const out = sampleFromXr(s.xr, calibration, ik.standingSample);
        calibration = out.calibration;
        sample = out.sample;
      }
      let q = ik.q;
      for (let i = 0; i < r.solves; i++) q = ik.solve(sample);
      const b = ik.bodies;
      const shoulders = ik.shoulders.map((/** @type {number} */ k) => ik.xpos(k));
      return { q: [...q], sample, eye: ik.eye(), palms: [ik.palm(0), ik.palm(1)], wrists: [ik.xpos(b.left), ik.xpos(b.right)], shoulders };
    });
    ik.delete();
    return { results };
  }
  const tracker = new BrowserTracker(mj, r.mjcf, r.kp, r.kv, {
    useTargetVelocity: r.target_velocity != null,
  });
  if (r.op === "torque") {
    tracker.reset(r.q, r.v);
    const torques = [];
    const qs = [];
    for (let i = 0; i < (r.steps ?? 1); i++) {
      const rec = tracker.step(r.target, r.k_stiff, r.target_velocity);
      torques.push([...rec.torque]);
      qs.push([...rec.q]);
    }
    return { torques, q: qs };
  }
  if (r.op === "rtf") {
    const target = tracker.qpos();
    for (let i = 0; i < 200; i++) tracker.step(target, 1); // warm-up
    const t0 = performance.now();
    for (let i = 0; i < r.steps; i++) {
      target[10] = 0.3 * Math.sin(i * 0.01);
      tracker.step(target, 1);
    }
    const us = ((performance.now() - t0) * 1000) / r.steps;
    return { us_per_step: us, rtf: (tracker.h * 1e6) / us };
  }
  throw new Error(`unknown op ${r.op}`);
}

process.stdout.write(JSON.stringify(await answer(req)));
