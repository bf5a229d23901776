// The performer page: /perform?room=<room> (optional &name=, &method=, &token=, &ws=).
// A person enters a name and a method, joins, and then either enters VR (WebXR
// immersive-vr, local-floor: head and both controllers drive the avatar through ik.js) or
// uses the desktop fallback (desktop_input.js). The tracking simulation runs here in
// MuJoCo's WebAssembly build (tracker.js) and the page joins in `full` mode; where
// WebAssembly is missing, fails to load, or the measured tracker cannot hold real time,
// it joins in `thin` mode and says so. The view is first person from the avatar's head as
// the room simulates it (so a push is felt), or, with "comfort", from the input head.
// window.pliant.state is for headless-browser tests (fields below).

import loadMujoco from "@mujoco/mujoco";
import * as THREE from "three";

import { Connection, clientNow } from "./connection.js";
import DEFAULT_AVATAR from "./default_avatar.json" with { type: "json" };
import { DesktopInput } from "./desktop_input.js";
import { GeometrySource } from "./geometry.js";
import { ThreePointIK } from "./ik.js";
import { ServerClock, SnapshotBuffer } from "./interp.js";
import { Performer, RTF_MIN } from "./performer.js";
import { describe, CODE_TEXTS } from "./refusals.js";
import { RoomView } from "./scene.js";
import { BrowserTracker, portableMjcf } from "./tracker.js";
import { kStiffFromTrigger, pulse, readFrame, startSession, vrSupported } from "./xr_input.js";
import { applyCalibration, calibrate, yawOf } from "./xr_mapping.js";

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

/** @type {any} */
let mujoco = null;
/** @type {ThreePointIK | null} */
let ik = null;
/** @type {Performer | null} */
let performer = null;
/** @type {import("./protocol.js").Welcome | null} */
let welcome = null;
/** @type {any} */
let xrSession = null;
/** @type {import("./xr_mapping.js").Calibration | null} */
let calibration = null;
/** @type {DesktopInput | null} */
let desktop = null;
let forceThin = false;
let lastQ = /** @type {Float64Array | null} */ (null);
let lastT = 0;
let nextStep = 0;

async function loadWasm() {
  if (typeof WebAssembly !== "object") {
    state.modeReason = "WebAssembly is not available in this browser";
    return null;
  }
  try {
    return await loadMujoco({ locateFile: (/** @type {string} */ f) => `/static/${f}` });
  } catch (err) {
    state.modeReason = `MuJoCo's WebAssembly did not load (${err instanceof Error ? err.message : err})`;
    return null;
  }
}

const connection = new Connection(wsUrl, {
  hello: () => ({
    player_name: formValue("name"),
    avatar: DEFAULT_AVATAR,
    mode: mujoco && !forceThin ? "full" : "thin",
    method: /** @type {any} */ (formValue("method")),
    token: params.get("token"),
    resume_id: state.resumeId,
  }),
  handlers: {
    onState: (s, detail) => {
      state.connection = s;
      if (s === "connecting") {
        state.connects++;
        buffer.clear();
        clock.reset();
      }
      if (s === "closed") {
        if (performer) nextStep = performer.step;
        performer = null;
        if (detail && !state.messageCode) say(`Connection lost (${detail}); reconnecting...`);
      }
    },
    onMessage,
    onError: (err) => console.warn("pliant:", err.message),
  },
});

/** @param {string} name */
function formValue(name) {
  return /** @type {HTMLInputElement} */ (form.elements.namedItem(name)).value;
}

/** @param {import("./protocol.js").Message} msg */
function onMessage(msg) {
  switch (msg.t) {
    case "Welcome":
      onWelcome(msg);
      break;
    case "Snapshot":
      state.snapshots++;
      if (clock.observe(msg.server_time, clientNow())) buffer.clear();
      buffer.push(msg);
      state.roomPlayers = [...(buffer.entries.at(-1)?.avatars.keys() ?? [])].sort((a, b) => a - b);
      geometry.check(msg);
      for (const b of msg.bodies) if (b.player_id === state.playerId) state.myBodies = Array.from(b.positions);
      feel(msg.contacts);
      break;
    case "Refuse": {
      const known = CODE_TEXTS[msg.code];
      if (msg.code === "bad_resume") {
        state.resumeId = null; // the avatar is gone: join afresh
        nextStep = 0;
      } else if (!known || !known.retry) {
        connection.stop();
      }
      say(describe(msg.code, msg.message), msg.code);
      break;
    }
    case "Error":
      say(describe(msg.code, msg.message), msg.code);
      break;
    case "Bye":
      say(`The server said goodbye: ${msg.reason}`);
      break;
    default:
      break;
  }
}

/** @param {import("./protocol.js").Welcome} w */
function onWelcome(w) {
  if (state.resumeId && state.resumeId === w.resume_id) state.resumes++;
  welcome = w;
  state.welcomed = true;
  state.playerId = w.player_id;
  state.resumeId = w.resume_id;
  state.messageCode = null;
  const mjcf = portableMjcf(w.avatar_mjcf);
  const full = mujoco !== null && !forceThin;
  if (mujoco && !ik) {
    ik = new ThreePointIK(mujoco, mjcf, w.joint_names);
    state.bodyNames = ik.bodyNames();
    desktop = new DesktopInput($("view"), ik.standingSample);
  }
  const start = ik ? ik.q : new Float64Array(w.joint_names.length);
  const tracker = full ? new BrowserTracker(mujoco, mjcf, w.gains.kp, w.gains.kv) : null;
  if (tracker && state.measuredRtf === null) {
    tracker.reset(start);
    state.measuredRtf = tracker.measureRtf(250);
    if (state.measuredRtf < RTF_MIN) {
      tracker.delete();
      goThin(`the tracking simulation ran at ${state.measuredRtf.toFixed(2)}x real time on this device (${RTF_MIN}x needed)`);
      return;
    }
  }
  performer = new Performer({
    mode: full ? "full" : "thin",
    tracker,
    nq: w.joint_names.length,
    timestep: w.timestep,
    send: (f) => connection.send(f),
    now: clientNow,
    start,
    firstStep: nextStep,
  });
  lastQ = Float64Array.from(start);
  lastT = clientNow();
  state.mode = performer.mode;
  say(
    full
      ? `In room "${room}" as player ${w.player_id}; the tracking simulation runs in this page (full mode).`
      : `In room "${room}" as player ${w.player_id}, in thin mode: ${state.modeReason || "the server tracks for you"}.`,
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
  if (!ik) return null;
  if (frame && xrSession) {
    const r = readFrame(frame, view.renderer.xr.getReferenceSpace());
    if (!r) return null;
    if (!calibration) {
      calibration = calibrate(r.headPos, r.headQuat, ik.standingSample.headPos);
      state.calibrated = true;
    }
    if (performer) performer.setKStiff(kStiffFromTrigger(r.trigger));
    const c = calibration;
    const head = applyCalibration(c, r.headPos, r.headQuat);
    const st = ik.standingSample;
    const left = r.left ? applyCalibration(c, r.left.pos, r.left.quat) : { pos: st.leftPos, quat: st.leftQuat };
    const right = r.right ? applyCalibration(c, r.right.pos, r.right.quat) : { pos: st.rightPos, quat: st.rightQuat };
    return { headPos: head.pos, headQuat: head.quat, leftPos: left.pos, leftQuat: left.quat, rightPos: right.pos, rightQuat: right.quat };
  }
  if (!desktop) return null;
  const s = desktop.sample(Math.min(0.1, clientNow() - lastT));
  if (performer) performer.setKStiff(desktop.kStiff);
  return s;
}

/** Place the camera (XR: its rig) at my avatar's head as the room simulates it. */
function placeView(/** @type {any} */ room, /** @type {import("./ik.js").ThreePointSample | null} */ input, dt) {
  const mine = state.playerId === null ? undefined : room?.avatars.get(state.playerId);
  if (!mine || !ik || !input) return;
  const h = ik.bodies.head - 1; // snapshot bodies skip the world body
  const p = mine.positions;
  const q = mine.quaternions;
  const head = new THREE.Vector3(p[3 * h], p[3 * h + 1], p[3 * h + 2]);
  const rot = new THREE.Quaternion(q[4 * h + 1], q[4 * h + 2], q[4 * h + 3], q[4 * h]);
  const eye = new THREE.Vector3(0.08, 0, 0.1).applyQuaternion(rot).add(head);
  if (xrSession) {
    // the rig turns XR's local-floor axes into the room's and puts the input eyes on the
    // simulated ones: rig = T(eye - R xrEye) R, R = Rz(yaw) C
    const hq = [q[4 * h], q[4 * h + 1], q[4 * h + 2], q[4 * h + 3]];
    const yaw = yawOf(hq) - yawOf(input.headQuat) - (calibration ? calibration.yaw : 0);
    const c = new THREE.Quaternion().setFromRotationMatrix(new THREE.Matrix4().set(0, 0, -1, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1));
    const r = new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 0, 1), yaw).multiply(c);
    const xrEye = view.renderer.xr.getCamera().position.clone().applyMatrix4(rig.matrixWorld.clone().invert());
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

/** One frame: input -> IK -> the performer's records; the room drawn. */
function frame(/** @type {number} */ _t, /** @type {any} */ xrFrame) {
  const t0 = performance.now();
  const now = clientNow();
  const dt = Math.max(1e-3, now - lastT);
  const sample = currentSample(xrFrame ?? null);
  if (sample && ik && performer) {
    const q = ik.solve(sample);
    const v = lastQ ? q.map((x, i) => (x - /** @type {Float64Array} */ (lastQ)[i]) / dt) : new Float64Array(q.length);
    performer.setTarget(q, v);
    lastQ = q;
  }
  lastT = now;
  pump();
  const serverNow = clock.serverNow(now);
  const roomNow = serverNow === null ? null : buffer.sample(serverNow - 0.1);
  if (roomNow) view.draw(roomNow.avatars, roomNow.props);
  placeView(roomNow, sample, dt);
  view.render(now);
  state.frames++;
  state.frameScriptMs.push(performance.now() - t0);
  if (state.frameScriptMs.length > 300) state.frameScriptMs.shift();
}

/** Send the records that are due (each frame, and between frames: a slow renderer must not
 * starve the room of this avatar's records). */
function pump() {
  if (!performer) return;
  performer.pump();
  state.batches = performer.batches;
  state.upstreamBytes = performer.bytes;
  state.kStiff = performer.lastUpstream?.k_stiff ?? state.kStiff;
  state.rtf = Number.isFinite(performer.rtf) ? performer.rtf : null;
  if (performer.cannotHoldRealTime()) {
    goThin(`the tracking simulation fell to ${performer.rtf.toFixed(2)}x real time on this device`);
  }
}
setInterval(pump, 10);

/** @param {string} why */
function goThin(why) {
  forceThin = true;
  state.modeReason = why;
  say(`Rejoining in thin mode: ${why}.`);
  connection.reconnect(); // and resumes the avatar
}

form.addEventListener("submit", async (e) => {
  e.preventDefault();
  if (state.connection !== "idle") return;
  state.connection = "loading";
  say("Loading the physics...");
  mujoco = await loadWasm();
  state.wasm = mujoco !== null;
  if (!mujoco) say(`Joining in thin mode: ${state.modeReason}.`);
  geometry.refresh();
  connection.start();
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
addEventListener("pagehide", () => connection.stop());
/** @type {any} */ (window).pliant = { state, connection, view };
