// The performer page: /perform?room=<room> (optional &name=, &method=, &token=, &ws=).
// A person enters a name and a method, joins, and then either enters VR (WebXR
// immersive-vr, local-floor: head and both controllers drive the avatar through ik.js) or
// uses the desktop fallback (desktop_input.js). The IK and the tracking simulation
// (MuJoCo's WebAssembly build, tracker.js) run in a Web Worker (performer_worker.js), which
// streams the Upstream frames this thread sends; this thread reads the devices and draws.
// The page joins in `full` mode; where WebAssembly is missing, fails to load, or the
// measured tracker cannot hold real time, it joins in `thin` mode and says so. The view is first person from the avatar's head as
// the room simulates it (so a push is felt), or, with "comfort", from the input head.
// window.pliant.state is for headless-browser tests (fields below).

import * as THREE from "three";

import { clientNow } from "./connection.js";
import DEFAULT_AVATAR from "./default_avatar.json" with { type: "json" };
import { DesktopInput } from "./desktop_input.js";
import { GeometrySource } from "./geometry.js";
import { EYE_OFFSET } from "./ik.js";
import { ServerClock, SnapshotBuffer } from "./interp.js";
import { breaksStream, describe } from "./refusals.js";
import { RoomView } from "./scene.js";
import { calibratedSample, kStiffFromTrigger, pulse, readFrame, startSession, vrSupported } from "./xr_input.js";
import { yawOf } from "./xr_mapping.js";

const params = new URLSearchParams(location.search);
const room = params.get("room") || "demo";
const scheme = location.protocol === "https:" ? "wss:" : "ws:";
const wsUrl = params.get("ws") || `${scheme}//${location.host}/ws/${encodeURIComponent(room)}`;
const HAPTIC_MS = 100;
const HAPTIC_FULL_N = 200; // contact force of a full-strength pulse (the HID client's)
const COMFORT_TAU_S = 1.0;

/** What tests read: window.pliant.state. */
const state = {
  room,
  connection: "idle",
  welcomed: false,
  connects: 0,
  playerId: /** @type {number | null} */ (null),
  resumeId: /** @type {string | null} */ (null),
  resumes: 0,
  mode: /** @type {"full" | "thin" | null} */ (null),
  modeReason: "",
  wasm: false,
  rtf: /** @type {number | null} */ (null), // while streaming
  measuredRtf: /** @type {number | null} */ (null), // before streaming, after a warm-up
  xr: false,
  calibrated: false,
  kStiff: 1, // of the last Upstream batch
  batches: 0,
  upstreamBytes: 0,
  received: 0, // server messages the worker decoded
  ikMs: 0, // the worker's last IK solve [ms]
  snapshots: 0,
  roomPlayers: /** @type {number[]} */ ([]), // the avatars in the newest snapshot
  haptics: /** @type {{hand: string, strength: number, requested: boolean}[]} */ ([]),
  myBodies: /** @type {number[] | null} */ (null), // my avatar's body positions, flat (nb * 3)
  bodyNames: /** @type {string[]} */ ([]),
  message: "",
  messageCode: /** @type {string | null} */ (null),
  frames: 0,
  frameScriptMs: /** @type {number[]} */ ([]), // the last 300 frames' script time
};

const $ = (/** @type {string} */ id) => /** @type {HTMLElement} */ (document.getElementById(id));
const form = /** @type {HTMLFormElement} */ ($("join"));
const status = $("status");
const vrButton = /** @type {HTMLButtonElement} */ ($("enter-vr"));
const comfort = /** @type {HTMLInputElement} */ ($("comfort"));
/** @type {HTMLInputElement} */ (form.elements.namedItem("name")).value = params.get("name") || "";
if (params.get("method")) /** @type {HTMLSelectElement} */ (form.elements.namedItem("method")).value = params.get("method") || "PLIANT";

/** @param {string} text @param {string | null} [code] */
function say(text, code = null) {
  state.message = text;
  state.messageCode = code;
  status.textContent = text;
}

const view = new RoomView($("view"));
view.controls.enabled = false;
view.renderer.shadowMap.enabled = false; // the frame budget of a headset: no shadow pass
view.renderer.setPixelRatio(1);
const rig = new THREE.Group(); // the XR camera's parent: XR's local-floor space in the room
view.scene.add(rig);
rig.add(view.camera);
const buffer = new SnapshotBuffer(1.0);
const clock = new ServerClock();
const geometry = new GeometrySource(`/rooms/${encodeURIComponent(room)}/geometry`, (g) => view.setGeometry(g), {
  onError: (err) => console.warn("pliant: geometry:", err.message),
});

// the worker (performer_worker.js): the socket, MuJoCo, the IK and the records
const worker = new Worker("/static/performer_worker.js", { type: "module" });
let streaming = false;
let headBody = -1;
/** @type {import("./ik.js").ThreePointSample | null} */
let standing = null;
/** @type {((ok: boolean) => void) | null} */
let onLoaded = null;
/** @type {any} */
let xrSession = null;
/** @type {import("./xr_mapping.js").Calibration | null} */
let calibration = null;
/** @type {DesktopInput | null} */
let desktop = null;
let kStiff = 1;
let lastT = 0;

/** MuJoCo loaded in the worker; false (and state.modeReason) where it cannot be. */
function loadWasm() {
  return new Promise((resolve) => {
    onLoaded = resolve;
    worker.postMessage({ t: "load", wasm: typeof WebAssembly === "object" });
  });
}

worker.onmessage = (e) => {
  const msg = e.data;
  switch (msg.t) {
    case "loaded":
      if (!msg.ok) state.modeReason = msg.reason;
      onLoaded?.(Boolean(msg.ok));
      break;
    case "net":
      onState(msg.state, msg.detail);
      break;
    case "msg":
      onMessage(msg.msg, msg.at - performance.timeOrigin / 1000);
      break;
    case "started":
      onStarted(msg);
      break;
    case "status":
      state.batches = msg.batches;
      state.upstreamBytes = msg.bytes;
      if (msg.kStiff !== null) state.kStiff = msg.kStiff;
      state.rtf = msg.rtf;
      state.received = msg.received;
      state.ikMs = msg.ikMs;
      break;
    default:
      break;
  }
};
worker.onerror = (e) => {
  console.error("pliant: the performer's worker failed:", e.message);
  say(`The page's worker failed: ${e.message}`);
};

/** @param {string} s @param {string | undefined} detail */
function onState(s, detail) {
  state.connection = s;
  if (s === "connecting") {
    state.connects++;
    buffer.clear();
    clock.reset();
  }
  if (s === "closed") {
    streaming = false;
    if (detail && !state.messageCode) say(`Connection lost (${detail}); reconnecting...`);
  }
}

/** @param {string} name */
function formValue(name) {
  return /** @type {HTMLInputElement} */ (form.elements.namedItem(name)).value;
}

/**
 * @param {import("./protocol.js").Message} msg
 * @param {number} at [s] its arrival on this page's clock
 */
function onMessage(msg, at) {
  switch (msg.t) {
    case "Welcome":
      if (state.resumeId && state.resumeId === msg.resume_id) state.resumes++;
      state.welcomed = true;
      state.playerId = msg.player_id;
      state.resumeId = msg.resume_id;
      state.messageCode = null;
      break;
    case "Snapshot":
      state.snapshots++;
      if (clock.observe(msg.server_time, at)) buffer.clear();
      buffer.push(msg);
      state.roomPlayers = [...(buffer.entries.at(-1)?.avatars.keys() ?? [])].sort((a, b) => a - b);
      geometry.check(msg);
      for (const b of msg.bodies) if (b.player_id === state.playerId) state.myBodies = Array.from(b.positions);
      feel(msg.contacts);
      break;
    case "Refuse":
      if (msg.code === "bad_resume") state.resumeId = null;
      say(describe(msg.code, msg.message), msg.code);
      break;
    case "Error":
      if (breaksStream(msg) && msg.code !== "rate_limited") {
        // dropped records (the worker starts the stream afresh): not the page's bug
        say(`The server dropped some of this page's records (${msg.message}); the stream starts afresh.`, msg.code);
      } else {
        say(describe(msg.code, msg.message), msg.code);
      }
      break;
    case "Bye":
      say(`The server said goodbye: ${msg.reason}`);
      break;
    default:
      break;
  }
}

/** The worker streams: say in which mode. */
function onStarted(/** @type {any} */ msg) {
  streaming = true;
  if (msg.measuredRtf !== null) state.measuredRtf = msg.measuredRtf;
  if (msg.reason) state.modeReason = msg.reason;
  if (msg.bodyNames.length) state.bodyNames = msg.bodyNames;
  if (msg.standingSample && !standing) {
    standing = msg.standingSample;
    headBody = msg.headBody;
    desktop = new DesktopInput($("view"), msg.standingSample);
  }
  lastT = clientNow();
  state.mode = msg.mode;
  say(
    msg.mode === "full"
      ? `In room "${room}" as player ${state.playerId}; the tracking simulation runs in this page (full mode).`
      : `In room "${room}" as player ${state.playerId}, in thin mode: ${state.modeReason || "the server tracks for you"}.`,
  );
}

/** Haptic pulses for my contacts: the hand whose arm touches someone or something. */
function feel(/** @type {import("./protocol.js").ContactEvent[]} */ contacts) {
  if (state.playerId === null) return;
  for (const c of contacts) {
    if (c.player_id !== state.playerId) continue;
    const name = state.bodyNames[c.body] ?? "";
    const hand = name.startsWith("left") ? "left" : name.startsWith("right") ? "right" : null;
    if (!hand || !/Hand|Arm|Shoulder/.test(name)) continue;
    const strength = Math.min(1, c.force / HAPTIC_FULL_N);
    const requested = xrSession ? pulse(xrSession, hand, strength, HAPTIC_MS) : false;
    state.haptics.push({ hand, strength, requested });
    if (state.haptics.length > 100) state.haptics.shift();
  }
}

/**
 * This frame's three-point sample (avatar axes), from the headset or the desktop input.
 * @param {any} frame an XRFrame, or null
 */
function currentSample(frame) {
  if (!standing) return null;
  if (frame && xrSession) {
    const r = readFrame(frame, view.renderer.xr.getReferenceSpace());
    if (!r) return null;
    let out;
    try {
      out = calibratedSample(r, calibration, standing);
    } catch (err) {
      if (!(err instanceof RangeError)) throw err;
      say(err.message); // no calibration yet from a crouching performer: said, not thrown
      return null;
    }
    calibration = out.calibration;
    state.calibrated = true;
    kStiff = kStiffFromTrigger(r.trigger);
    return out.sample;
  }
  if (!desktop) return null;
  const s = desktop.sample(Math.min(0.1, clientNow() - lastT));
  kStiff = desktop.kStiff;
  return s;
}

/** Place the camera (XR: its rig) at my avatar's head as the room simulates it. */
function placeView(/** @type {any} */ room, /** @type {import("./ik.js").ThreePointSample | null} */ input, dt) {
  const mine = state.playerId === null ? undefined : room?.avatars.get(state.playerId);
  if (!mine || headBody < 1 || !input) return;
  const h = headBody - 1; // snapshot bodies skip the world body
  const p = mine.positions;
  const q = mine.quaternions;
  const head = new THREE.Vector3(p[3 * h], p[3 * h + 1], p[3 * h + 2]);
  const rot = new THREE.Quaternion(q[4 * h + 1], q[4 * h + 2], q[4 * h + 3], q[4 * h]);
  const eye = new THREE.Vector3(...EYE_OFFSET).applyQuaternion(rot).add(head);
  if (xrSession) {
    // the rig turns XR's local-floor axes into the room's and puts the input eyes on the
    // simulated ones: rig = T(eye - R xrEye) R, R = Rz(yaw) C
    const hq = [q[4 * h], q[4 * h + 1], q[4 * h + 2], q[4 * h + 3]];
    const yaw = yawOf(hq) - yawOf(input.headQuat) - (calibration ? calibration.yaw : 0);
    const c = new THREE.Quaternion().setFromRotationMatrix(new THREE.Matrix4().set(0, 0, -1, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1));
    const r = new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 0, 1), yaw).multiply(c);
    // the eyes in XR's local-floor space: the camera's pose relative to the rig, as
    // three.js set it at the last render (a world position here fed the rig's own
    // offset back into it, and the view drifted off by metres a second)
    const xrEye = view.camera.position.clone();
    const want = eye.clone().sub(xrEye.clone().applyQuaternion(r));
    const k = comfort.checked ? Math.min(1, dt / COMFORT_TAU_S) : 1;
    rig.quaternion.copy(r);
    rig.position.lerp(want, k);
  } else {
    const fwd = new THREE.Vector3(1, 0, 0).applyQuaternion(rot);
    fwd.z = 0;
    view.camera.position.copy(eye);
    view.camera.lookAt(eye.clone().add(fwd.normalize()));
  }
}

/** One frame: the devices to the worker (IK, tracking, records there); the room drawn. */
function frame(/** @type {number} */ _t, /** @type {any} */ xrFrame) {
  const t0 = performance.now();
  const now = clientNow();
  const dt = Math.max(1e-3, now - lastT);
  const sample = currentSample(xrFrame ?? null);
  if (sample && streaming) worker.postMessage({ t: "sample", sample, kStiff });
  lastT = now;
  const serverNow = clock.serverNow(now);
  const roomNow = serverNow === null ? null : buffer.sample(serverNow - 0.1);
  if (roomNow) view.draw(roomNow.avatars, roomNow.props);
  placeView(roomNow, sample, dt);
  view.render(now);
  state.frames++;
  state.frameScriptMs.push(performance.now() - t0);
  if (state.frameScriptMs.length > 300) state.frameScriptMs.shift();
}

form.addEventListener("submit", async (e) => {
  e.preventDefault();
  if (state.connection !== "idle") return;
  state.connection = "loading";
  say("Loading the physics...");
  state.wasm = await loadWasm();
  if (!state.wasm) say(`Joining in thin mode: ${state.modeReason}.`);
  geometry.refresh();
  const hello = {
    player_name: formValue("name"),
    avatar: DEFAULT_AVATAR,
    method: formValue("method"),
    token: params.get("token"),
  };
  worker.postMessage({ t: "join", url: wsUrl, hello });
});

vrButton.addEventListener("click", async () => {
  try {
    xrSession = await startSession();
  } catch (err) {
    say(`Could not enter VR: ${err instanceof Error ? err.message : err}`);
    return;
  }
  view.renderer.xr.enabled = true;
  view.renderer.xr.setReferenceSpaceType("local-floor");
  await view.renderer.xr.setSession(xrSession);
  state.xr = true;
  calibration = null;
  xrSession.addEventListener("end", () => {
    xrSession = null;
    state.xr = false;
  });
});

$("calibrate").addEventListener("click", () => {
  calibration = null; // taken again from the next XR frame: stand up straight
  state.calibrated = false;
});

vrSupported().then((ok) => {
  vrButton.disabled = !ok;
  vrButton.title = ok ? "" : "This browser offers no immersive VR: the mouse and keys drive the avatar.";
});

view.renderer.setAnimationLoop(frame);
addEventListener("pagehide", () => worker.postMessage({ t: "leave" }));
/** For tests: the state; drop() drops the socket without a Bye (a network glitch). */
/** @type {any} */ (window).pliant = { state, view, drop: () => worker.postMessage({ t: "drop" }) };
