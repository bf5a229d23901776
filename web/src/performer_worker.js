// The performer off the page's main thread (a module Web Worker, built to
// /static/performer_worker.js): the room's WebSocket (connection.js), MuJoCo's
// WebAssembly, the three-point IK (ik.js), the tracking simulation (tracker.js) and the
// stream of Upstream records (performer.js). The main thread reads the devices and draws
// the room. Why here: on a slow renderer (headless Chromium's software GL, a busy headset)
// the main thread's frames can take all its time; the socket is then still read and
// answered here (the server's keep-alive pings, the snapshots), the records still go out
// in real time, and the IK and tracker steps cost the frame nothing.
//
//   page -> worker
//     {t: "load", wasm}                 load MuJoCo (wasm false: the page has none: thin)
//     {t: "join", url, hello}           connect; `hello` the Hello's player fields (name,
//                                       avatar, method, token): mode and resume_id added
//     {t: "sample", sample, kStiff}     the devices now (ik.js ThreePointSample)
//     {t: "drop"}                       drop the socket without a Bye (it reconnects and
//                                       resumes: what a network glitch does)
//     {t: "leave"}                      say Bye, close for good, stop streaming
//     {t: "rtf", mjcf, kp, kv, steps}   time the tracker here (the browser benchmark)
//     {t: "start", welcome, full}       stream for a Welcome without a socket (the benchmark)
//   worker -> page
//     {t: "loaded", ok, reason}
//     {t: "net", state, detail}         the connection's state (connection.js onState)
//     {t: "msg", msg, at}               a decoded server message; `at` [s] its arrival,
//                                       performance.timeOrigin-based
//     {t: "started", mode, reason, measuredRtf, bodyNames, standingSample, headBody}
//     {t: "status", batches, bytes, kStiff, rtf, step, received, ikMs}
//     {t: "frame", bytes}               (the benchmark: an Upstream frame's size)
//     {t: "rtf", rtf}

import loadMujoco from "@mujoco/mujoco";

import { Connection } from "./connection.js";
import { ThreePointIK, palmOffsets } from "./ik.js";
import { Performer, RTF_MIN } from "./performer.js";
import { CODE_TEXTS, breaksStream } from "./refusals.js";
import { BrowserTracker, portableMjcf } from "./tracker.js";

const PUMP_MS = 5;
const STATUS_MS = 100;
const MEASURE_STEPS = 250;
const MEASURE_WARMUP = 300; // steps that let the WebAssembly engine compile its fast tier
const MEASURE_SLICE = 25; // steps between two looks at the socket

/** @type {any} */
let mujoco = null;
let wasmReason = "";
/** @type {ThreePointIK | null} */
let ik = null;
let ikMjcf = "";
/** @type {Performer | null} */
let performer = null;
/** @type {Connection | null} */
let connection = null;
/** @type {((frame: Uint8Array) => void)} */
let send = () => {};
/** @type {import("./ik.js").ThreePointSample | null} */
let sample = null;
let fresh = false;
let kStiff = 1;
/** @type {Float64Array | null} */
let lastQ = null;
let lastT = 0;
let lastStatus = 0;
let forceThin = false;
let thinReason = "";
/** @type {number | null} */
let measuredRtf = null;
/** @type {string | null} */
let resumeId = null;
/** @type {any} the Hello's avatar description (where the palms sit on the hands) */
let avatar = null;
let nextStep = 0;
let received = 0; // server messages
let ikMs = 0; // the last IK solve's wall time
let generation = 0; // one per connection: a start that outlived its connection is dropped
let batchesBefore = 0; // of the performers before this one (the counts go on across resumes)
let bytesBefore = 0;

const now = () => (performance.timeOrigin + performance.now()) / 1000;
const post = (/** @type {any} */ msg) => postMessage(msg);

/** @param {{t: string, [k: string]: any}} msg */
async function receive(msg) {
  switch (msg.t) {
    case "load":
      await load(msg.wasm);
      post({ t: "loaded", ok: mujoco !== null, reason: wasmReason });
      return;
    case "join":
      join(msg.url, msg.hello);
      return;
    case "sample":
      sample = msg.sample;
      kStiff = msg.kStiff;
      fresh = true;
      return;
    case "drop":
      connection?.ws?.close(4000, "dropped by the page");
      return;
    case "leave":
      connection?.stop();
      stopStreaming();
      return;
    case "rtf": {
      const t = new BrowserTracker(mujoco, portableMjcf(msg.mjcf), msg.kp, msg.kv);
      const rtf = t.measureRtf(msg.steps);
      t.delete();
      post({ t: "rtf", rtf });
      return;
    }
    case "start":
      send = (f) => post({ t: "frame", bytes: f.length });
      await start(msg.welcome, msg.full, false);
      return;
    default:
      return;
  }
}

/** @param {boolean} wasm whether the page has WebAssembly */
async function load(wasm) {
  if (!wasm || typeof WebAssembly !== "object") {
    wasmReason = "WebAssembly is not available in this browser";
    return;
  }
  try {
    mujoco = await loadMujoco({ locateFile: (/** @type {string} */ f) => `/static/${f}` });
  } catch (err) {
    wasmReason = `MuJoCo's WebAssembly did not load (${err instanceof Error ? err.message : err})`;
  }
}

/**
 * @param {string} url
 * @param {any} hello the Hello's player fields
 */
function join(url, hello) {
  connection?.stop();
  avatar = hello.avatar ?? null;
  send = (f) => connection?.send(f);
  connection = new Connection(url, {
    hello: () => ({ ...hello, mode: mujoco && !forceThin ? "full" : "thin", resume_id: resumeId }),
    handlers: {
      onState: (state, detail) => {
        if (state === "closed") generation++;
        if (state === "closed" && performer) {
          nextStep = performer.step;
          stopStreaming();
        }
        post({ t: "net", state, detail });
      },
      onMessage: (m) => {
        received++;
        post({ t: "msg", msg: m, at: now() });
        if (m.t === "Welcome") {
          resumeId = m.resume_id;
          start(m, mujoco !== null && !forceThin, true).catch((err) => console.error("pliant worker:", err));
        } else if (m.t === "Error" && breaksStream(m)) {
          performer?.history.reset(); // the server dropped frames: the next batch is key-coded
        } else if (m.t === "Refuse") {
          if (m.code === "bad_resume") {
            resumeId = null; // the avatar is gone: join afresh
            nextStep = 0;
          } else if (!CODE_TEXTS[m.code]?.retry) {
            connection?.stop();
          }
        }
      },
      onError: (err) => console.warn("pliant:", err.message),
    },
  });
  connection.start();
}

/** @param {string} why rejoin in thin mode, resuming the avatar */
function goThin(why) {
  forceThin = true;
  thinReason = why;
  connection?.reconnect();
}

/**
 * The tracker's real-time factor here, as BrowserTracker.measureRtf, in slices between
 * which the socket is read (a slow device must not stop reading the room for seconds);
 * only the steps' own time counts. The tracker is put back at `begin`.
 * @param {BrowserTracker} tracker
 * @param {Float64Array} begin
 */
async function measureRtf(tracker, begin) {
  tracker.reset(begin);
  const target = Float64Array.from(begin);
  const last = target.length - 1;
  let wall = 0;
  for (let i = 0; i < MEASURE_WARMUP + MEASURE_STEPS; i += MEASURE_SLICE) {
    const t0 = performance.now();
    for (let k = i; k < i + MEASURE_SLICE; k++) {
      target[last] = begin[last] + 0.2 * Math.sin(0.01 * k);
      tracker.step(target, 1);
    }
    if (i >= MEASURE_WARMUP) wall += (performance.now() - t0) / 1000;
    await new Promise((r) => setTimeout(r, 0));
  }
  tracker.reset(begin);
  return (MEASURE_STEPS * tracker.h) / Math.max(wall, 1e-9);
}

/**
 * Start streaming for a Welcome; false if the tracker cannot hold real time here (the page
 * then rejoins thin).
 * @param {import("./protocol.js").Welcome} w
 * @param {boolean} full
 * @param {boolean} measure time the tracker first (once)
 */
async function start(w, full, measure) {
  const mjcf = portableMjcf(w.avatar_mjcf);
  if (mujoco && (!ik || ikMjcf !== mjcf)) {
    ik?.delete();
    ik = new ThreePointIK(mujoco, mjcf, w.joint_names, { palms: palmOffsets(avatar) });
    ikMjcf = mjcf;
  }
  const begin = ik ? ik.q : new Float64Array(w.joint_names.length);
  const tracker = full && mujoco ? new BrowserTracker(mujoco, mjcf, w.gains.kp, w.gains.kv) : null;
  const mine = generation;
  if (tracker && measure && measuredRtf === null) {
    measuredRtf = await measureRtf(tracker, begin);
    if (measuredRtf < RTF_MIN) {
      tracker.delete();
      goThin(`the tracking simulation ran at ${measuredRtf.toFixed(2)}x real time on this device (${RTF_MIN}x needed)`);
      return false;
    }
  }
  if (mine !== generation) {
    tracker?.delete();
    return false;
  }
  stopStreaming();
  performer = new Performer({
    mode: tracker ? "full" : "thin",
    tracker,
    nq: w.joint_names.length,
    timestep: w.timestep,
    send: (f) => send(f),
    now,
    start: begin,
    firstStep: measure ? nextStep : 0,
  });
  lastQ = Float64Array.from(begin);
  lastT = now();
  post({
    t: "started",
    mode: performer.mode,
    reason: tracker ? "" : thinReason || wasmReason,
    measuredRtf,
    bodyNames: ik ? ik.bodyNames() : [],
    standingSample: ik ? ik.standingSample : null,
    headBody: ik ? ik.bodies.head : -1,
  });
  return true;
}

function stopStreaming() {
  if (!performer) return;
  batchesBefore += performer.batches;
  bytesBefore += performer.bytes;
  performer.tracker?.delete();
  performer = null;
}

/** The newest sample through the IK (once per sample), then the records that are due. */
function pump() {
  if (!performer) return;
  const t = now();
  if (fresh && sample && ik) {
    fresh = false;
    const dt = Math.max(1e-3, t - lastT);
    const t0 = performance.now();
    const q = ik.solve(sample);
    ikMs = performance.now() - t0;
    const prev = /** @type {Float64Array} */ (lastQ);
    const v = q.map((x, i) => (x - prev[i]) / dt);
    performer.setTarget(q, v);
    lastQ = q;
    lastT = t;
  }
  performer.setKStiff(kStiff);
  performer.pump();
  if (!forceThin && performer.cannotHoldRealTime()) {
    goThin(`the tracking simulation fell to ${performer.rtf.toFixed(2)}x real time on this device`);
    return;
  }
  if (t * 1000 - lastStatus >= STATUS_MS) {
    lastStatus = t * 1000;
    post({
      t: "status",
      batches: batchesBefore + performer.batches,
      bytes: bytesBefore + performer.bytes,
      kStiff: performer.lastUpstream?.k_stiff ?? null,
      rtf: Number.isFinite(performer.rtf) ? performer.rtf : null,
      step: performer.step,
      received,
      ikMs,
    });
  }
}

onmessage = (e) => {
  receive(e.data).catch((err) => console.error("pliant worker:", err));
};
setInterval(pump, PUMP_MS);
