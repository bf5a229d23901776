// Skinned avatars: a player whose avatar came from a VRM file is drawn as that file
// (@pixiv/three-vrm), its humanoid bones turned as the simulated bodies are, its spring
// bones (hair, skirts) running. Which player has which file: GET /rooms/<room>/vrm
// ({player id: sha256}); the file: GET /vrm/<sha256>. Players without one, or whose file
// does not load, keep the capsule mannequin.
//
// Frames: Pliant's world is Z-up, +X the avatar's forward, +Y its left, and every bone's
// frame is the world's at rest (T pose). A VRM 1.0 model faces +Z, Y up, so its left is
// +X: a rotation's vector part (x, y, z) in Pliant is (y, z, x) in the model. VRM 0.x
// models face -Z (three-vrm turns the scene round, not the normalized bones), which
// flips x and z once more.

import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { VRMLoaderPlugin, VRMUtils } from "@pixiv/three-vrm";
import { MAX_VRM_BYTES, vrmProblem } from "./vrm_check.js";

/** Pliant's bones and their parents (shared/skeleton.py BONE_PARENTS). */
export const BONE_PARENTS = {
  hips: null,
  spine: "hips",
  chest: "spine",
  upperChest: "chest",
  neck: "upperChest",
  head: "neck",
  leftShoulder: "upperChest",
  leftUpperArm: "leftShoulder",
  leftLowerArm: "leftUpperArm",
  leftHand: "leftLowerArm",
  rightShoulder: "upperChest",
  rightUpperArm: "rightShoulder",
  rightLowerArm: "rightUpperArm",
  rightHand: "rightLowerArm",
  leftUpperLeg: "hips",
  leftLowerLeg: "leftUpperLeg",
  leftFoot: "leftLowerLeg",
  leftToes: "leftFoot",
  rightUpperLeg: "hips",
  rightLowerLeg: "rightUpperLeg",
  rightFoot: "rightLowerLeg",
  rightToes: "rightFoot",
};

const LIST_EVERY_MS = 2000;

/** The model-space (+Z facing, Y up) -> Pliant (Z up, +X facing) rotation. */
const MODEL_TO_PLIANT = new THREE.Quaternion().setFromRotationMatrix(
  new THREE.Matrix4().set(0, 0, 1, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1),
);

/**
 * A rotation given in Pliant's frame, (w, x, y, z), as the same rotation in a VRM's
 * normalized-bone frame.
 * @param {number} w
 * @param {number} x
 * @param {number} y
 * @param {number} z
 * @param {boolean} vrm0 a VRM 0.x model (faces -Z)
 * @param {THREE.Quaternion} out
 * @returns {THREE.Quaternion}
 */
export function toModel(w, x, y, z, vrm0, out) {
  return vrm0 ? out.set(-y, z, -x, w) : out.set(y, z, x, w);
}

/**
 * @typedef {object} Entry
 * @property {string} sha
 * @property {THREE.Group} holder
 * @property {any} vrm the three-vrm VRM, null while loading
 * @property {boolean} vrm0
 * @property {THREE.Vector3} hips0 the hips' rest position in the holder
 * @property {string | null} error
 * @property {{quaternions: Float64Array, positions: Float64Array, index: Map<string, number>} | null} posed
 *   the simulated bodies' world rotations and positions it was last posed from, by bone
 *   name (for tests)
 */

export class VrmAvatars {
  /**
   * @param {THREE.Object3D} parent where the models go
   * @param {string} room
   */
  constructor(parent, room) {
    this.parent = parent;
    this.room = room;
    /** @type {Map<number, Entry>} */
    this.players = new Map();
    /** @type {Map<string, Promise<ArrayBuffer>>} */
    this.files = new Map();
    this.listedAt = -Infinity;
    this.listing = false;
    this.loaded = 0;
    /** @type {string[]} */
    this.errors = [];
    this.lastDraw = performance.now();
    this.q = new THREE.Quaternion();
    this.v = new THREE.Vector3();
    /** false: every avatar is drawn as its capsule mannequin (a comparison, for tests) */
    this.enabled = true;
  }

  /** Ask the server which players have VRM files (every LIST_EVERY_MS at most). */
  refresh() {
    const now = performance.now();
    if (this.listing || now - this.listedAt < LIST_EVERY_MS) return;
    this.listing = true;
    this.listedAt = now;
    fetch(`/rooms/${encodeURIComponent(this.room)}/vrm`)
      .then((r) => (r.ok ? r.json() : {}))
      .then((/** @type {Record<string, string>} */ map) => this.assign(map))
      .catch((/** @type {Error} */ e) => this.errors.push(`list: ${e.message}`))
      .finally(() => {
        this.listing = false;
      });
  }

  /** @param {Record<string, string>} map player id -> sha256 */
  assign(map) {
    for (const [pid, entry] of this.players) {
      if (map[String(pid)] !== entry.sha) this.drop(pid);
    }
    for (const [key, sha] of Object.entries(map)) {
      const pid = Number(key);
      if (!this.players.has(pid) && /^[0-9a-f]{64}$/.test(sha)) this.load(pid, sha);
    }
  }

  /**
   * @param {number} pid
   * @param {string} sha
   */
  load(pid, sha) {
    /** @type {Entry} */
    const entry = {
      sha,
      holder: new THREE.Group(),
      vrm: null,
      vrm0: false,
      hips0: new THREE.Vector3(),
      error: null,
      posed: null,
    };
    this.players.set(pid, entry);
    const name = `VRM file ${sha.slice(0, 12)}`; // how errors name it
    let file = this.files.get(sha);
    if (!file) {
      file = fetch(`/vrm/${sha}`).then((r) => {
        if (!r.ok) throw new Error(`${name}: GET /vrm/${sha.slice(0, 12)}: HTTP ${r.status}`);
        const declared = Number(r.headers.get("content-length"));
        if (declared > MAX_VRM_BYTES) {
          r.body?.cancel();
          throw new Error(`${name}: ${declared} bytes; at most ${MAX_VRM_BYTES} are accepted`);
        }
        return r.arrayBuffer();
      });
      this.files.set(sha, file);
    }
    const loader = new GLTFLoader();
    loader.register((parser) => new VRMLoaderPlugin(parser));
    file
      .then((buffer) => {
        const problem = vrmProblem(buffer);
        if (problem) throw new Error(`${name}: ${problem}`);
        return loader.parseAsync(buffer, "").catch((/** @type {Error} */ e) => {
          throw new Error(`${name}: three-vrm cannot read it: ${e.message}`);
        });
      })
      .then((gltf) => {
        const vrm = gltf.userData.vrm;
        if (!vrm?.humanoid) throw new Error(`${name}: no VRM humanoid in the file`);
        if (this.players.get(pid) !== entry) return; // dropped meanwhile
        entry.vrm0 = vrm.meta?.metaVersion === "0";
        VRMUtils.rotateVRM0(vrm);
        vrm.scene.traverse((/** @type {any} */ o) => {
          o.frustumCulled = false;
          if (o.isMesh) o.castShadow = true;
        });
        entry.holder.add(vrm.scene);
        entry.holder.updateMatrixWorld(true);
        vrm.humanoid.getRawBoneNode("hips").getWorldPosition(entry.hips0);
        entry.holder.quaternion.copy(MODEL_TO_PLIANT);
        entry.vrm = vrm;
        this.parent.add(entry.holder);
        this.loaded++;
      })
      .catch((/** @type {Error} */ e) => {
        entry.error = e.message;
        this.errors.push(`player ${pid}: ${e.message}`);
      });
  }

  /** @param {number} pid */
  drop(pid) {
    const entry = this.players.get(pid);
    if (!entry) return;
    this.players.delete(pid);
    if (entry.vrm) {
      this.parent.remove(entry.holder);
      VRMUtils.deepDispose(entry.vrm.scene);
      this.loaded--;
    }
  }

  /**
   * Pose player `pid`'s model from its bodies; false if it has none (draw the mannequin).
   * @param {number} pid
   * @param {import("./interp.js").Pose} pose bodies in the avatar's model order
   * @param {{name?: string}[]} bodies the geometry's bodies (their names are bone names)
   * @returns {boolean}
   */
  pose(pid, pose, bodies) {
    const entry = this.players.get(pid);
    const vrm = entry?.vrm;
    if (entry) entry.holder.visible = this.enabled;
    if (!entry || !vrm || !this.enabled) return false;
    const q = pose.quaternions;
    const p = pose.positions;
    /** @type {Map<string, number>} */
    const index = new Map();
    bodies.forEach((b, i) => {
      if (b.name) index.set(b.name, i);
    });
    const hips = index.get("hips");
    if (hips === undefined) return false;
    const world = (/** @type {number} */ i) =>
      new THREE.Quaternion(q[4 * i + 1], q[4 * i + 2], q[4 * i + 3], q[4 * i]);
    for (const [name, i] of index) {
      const node = vrm.humanoid.getNormalizedBoneNode(name);
      if (!node) continue;
      let parent = /** @type {Record<string, string | null>} */ (BONE_PARENTS)[name] ?? null;
      while (parent && !(index.has(parent) && vrm.humanoid.getNormalizedBoneNode(parent))) {
        parent = /** @type {Record<string, string | null>} */ (BONE_PARENTS)[parent] ?? null;
      }
      const local = world(i);
      if (parent) local.premultiply(world(/** @type {number} */ (index.get(parent))).invert());
      node.quaternion.copy(toModel(local.w, local.x, local.y, local.z, entry.vrm0, this.q));
    }
    entry.posed = { quaternions: q, positions: p, index };
    // the holder puts the model's resting hips where the simulated hips are
    this.v.copy(entry.hips0).applyQuaternion(entry.holder.quaternion);
    entry.holder.position.set(p[3 * hips] - this.v.x, p[3 * hips + 1] - this.v.y, p[3 * hips + 2] - this.v.z);
    return true;
  }

  /** Advance the spring bones and copy the normalized bones to the skin. */
  update() {
    const now = performance.now();
    const dt = Math.min(0.05, Math.max(0, (now - this.lastDraw) / 1000));
    this.lastDraw = now;
    for (const entry of this.players.values()) entry.vrm?.update(dt);
  }
}
