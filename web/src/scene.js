// The three.js view: floor, light, avatars and props built from the room's geometry
// (GET /rooms/<room>/geometry), posed from interpolated snapshots. MuJoCo is Z-up, and so
// is this scene (camera.up = +Z); capsules and cylinders are along their local z axis.

import * as THREE from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import { VrmAvatars } from "./vrm.js";

/**
 * @typedef {object} GeomSpec
 * @property {"capsule" | "sphere" | "box" | "cylinder" | "ellipsoid"} type
 * @property {number[]} size MuJoCo sizes: capsule/cylinder [radius, half-length],
 *   box half-extents, sphere [radius], ellipsoid radii
 * @property {number[]} [pos] relative to the body, default 0
 * @property {number[]} [quat] (w, x, y, z) relative to the body, default identity
 * @property {number[]} [rgba] overrides the avatar's or prop's colour
 *
 * @typedef {{name?: string, geoms: GeomSpec[]}} BodySpec
 * @typedef {{name?: string, color?: number[], bodies: BodySpec[]}} AvatarSpec
 * @typedef {{color?: number[], geoms: GeomSpec[]}} PropSpec
 * @typedef {GeomSpec & {name?: string}} FixedSpec a fixed prop's geom, pos/quat in the world
 * @typedef {object} Geometry
 * @property {{size?: number[]}} [floor] full extents [x, y] (m), centred on the origin
 * @property {Record<string, AvatarSpec>} [avatars] by player id
 * @property {Record<string, PropSpec>} [props] by name: free props, posed by snapshots
 * @property {FixedSpec[]} [fixed] fixed props (walls, tables), never in snapshots
 *
 * @typedef {import("./interp.js").Pose} Pose
 */

const DEFAULT_AVATAR_COLOR = [0.85, 0.6, 0.4, 1];
const DEFAULT_PROP_COLOR = [0.4, 0.6, 0.8, 1];
const PLACEHOLDER_RADIUS = 0.04;
const FLASH_SECONDS = 0.35;

/**
 * A three.js geometry for one MuJoCo geom, or null for a type it does not draw.
 * @param {GeomSpec} g
 * @returns {THREE.BufferGeometry | null}
 */
export function primitive(g) {
  const s = g.size ?? [];
  const along = (/** @type {THREE.BufferGeometry} */ geo) => geo.rotateX(Math.PI / 2); // y -> z
  switch (g.type) {
    case "capsule":
      return along(new THREE.CapsuleGeometry(s[0], 2 * (s[1] ?? 0), 6, 16));
    case "cylinder":
      return along(new THREE.CylinderGeometry(s[0], s[0], 2 * (s[1] ?? 0), 20));
    case "sphere":
      return new THREE.SphereGeometry(s[0], 20, 14);
    case "ellipsoid":
      return new THREE.SphereGeometry(1, 20, 14).scale(s[0], s[1] ?? s[0], s[2] ?? s[0]);
    case "box":
      return new THREE.BoxGeometry(2 * s[0], 2 * (s[1] ?? s[0]), 2 * (s[2] ?? s[0]));
    default:
      return null;
  }
}

/**
 * @param {number[]} rgba 0..1
 * @returns {THREE.MeshStandardMaterial}
 */
function material(rgba) {
  const [r, g, b, a = 1] = rgba;
  return new THREE.MeshStandardMaterial({
    color: new THREE.Color(r, g, b),
    roughness: 0.6,
    metalness: 0.05,
    transparent: a < 1,
    opacity: a,
  });
}

/**
 * A group holding the meshes of `geoms`, placed relative to the group.
 * @param {GeomSpec[]} geoms
 * @param {number[]} color
 * @returns {{group: THREE.Group, meshes: number}}
 */
function bodyGroup(geoms, color) {
  const group = new THREE.Group();
  let meshes = 0;
  for (const g of geoms ?? []) {
    const geo = primitive(g);
    if (!geo) continue;
    const mesh = new THREE.Mesh(geo, material(g.rgba ?? color));
    const p = g.pos ?? [0, 0, 0];
    const q = g.quat ?? [1, 0, 0, 0];
    mesh.position.set(p[0], p[1], p[2]);
    mesh.quaternion.set(q[1], q[2], q[3], q[0]).normalize();
    mesh.castShadow = true;
    mesh.receiveShadow = true;
    group.add(mesh);
    meshes++;
  }
  return { group, meshes };
}

/**
 * @param {THREE.Object3D} object
 */
function dispose(object) {
  object.traverse((o) => {
    if (o instanceof THREE.Mesh) {
      o.geometry.dispose();
      /** @type {THREE.Material} */ (o.material).dispose();
    }
  });
}

/**
 * Set a group's pose from row `i` of a Pose.
 * @param {THREE.Object3D} object
 * @param {Pose} pose
 * @param {number} i
 */
function place(object, pose, i) {
  const p = pose.positions;
  const q = pose.quaternions;
  object.position.set(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
  object.quaternion.set(q[4 * i + 1], q[4 * i + 2], q[4 * i + 3], q[4 * i]);
}

/**
 * One avatar in the scene: a group per body (from the geometry, or a placeholder sphere
 * per body while the geometry does not know the player).
 */
class AvatarView {
  /**
   * @param {AvatarSpec | null} spec
   * @param {number} nb bodies in the snapshots
   */
  constructor(spec, nb) {
    this.spec = spec;
    this.root = new THREE.Group();
    /** @type {THREE.Group[]} */
    this.bodies = [];
    this.meshes = 0;
    this.placeholders = 0;
    const color = spec?.color ?? DEFAULT_AVATAR_COLOR;
    const specs = spec?.bodies ?? [];
    for (let i = 0; i < nb; i++) {
      let built;
      if (spec && i < specs.length) {
        built = bodyGroup(specs[i].geoms, color);
        this.meshes += built.meshes;
      } else {
        built = bodyGroup([{ type: "sphere", size: [PLACEHOLDER_RADIUS] }], [0.6, 0.6, 0.65, 1]);
        this.placeholders += built.meshes;
      }
      this.bodies.push(built.group);
      this.root.add(built.group);
    }
  }

  /** @param {Pose} pose */
  update(pose) {
    const nb = Math.min(this.bodies.length, pose.positions.length / 3);
    for (let i = 0; i < nb; i++) place(this.bodies[i], pose, i);
  }
}

/**
 * The room's view. `setGeometry` (re)builds avatars and props; `draw` poses them.
 */
export class RoomView {
  /** @param {HTMLElement} container */
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.shadowMap.enabled = true;
    this.renderer.shadowMap.type = THREE.PCFShadowMap;
    container.appendChild(this.renderer.domElement);

    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x9fb3c8);
    this.scene.fog = new THREE.Fog(0x9fb3c8, 12, 30);

    this.camera = new THREE.PerspectiveCamera(50, 1, 0.05, 100);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(3.2, -4.2, 2.4);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.target.set(0, 0, 0.9);
    this.controls.enableDamping = true;
    this.controls.update();

    this.scene.add(new THREE.HemisphereLight(0xeef4ff, 0x4a4238, 1.4));
    const sun = new THREE.DirectionalLight(0xffffff, 2.0);
    sun.position.set(3, -2, 6);
    sun.castShadow = true;
    sun.shadow.mapSize.set(1024, 1024);
    Object.assign(sun.shadow.camera, { left: -6, right: 6, top: 6, bottom: -6, near: 0.5, far: 20 });
    this.scene.add(sun);

    /** @type {THREE.Group} */
    this.floor = new THREE.Group();
    this.scene.add(this.floor);
    this.setFloor([10, 10]);

    /** @type {Geometry} */
    this.geometry = {};
    /** @type {Map<number, AvatarView>} */
    this.avatars = new Map();
    /** @type {Map<string, THREE.Group>} */
    this.props = new Map();
    this.avatarRoot = new THREE.Group();
    this.propRoot = new THREE.Group();
    /** fixed props, in world coordinates */
    this.fixed = new THREE.Group();
    this.scene.add(this.avatarRoot, this.propRoot, this.fixed);
    /** skinned avatars of the players who brought a VRM file (vrm.js) */
    this.vrms = new VrmAvatars(this.avatarRoot, new URLSearchParams(location.search).get("room") || "demo");

    /** @type {{mesh: THREE.Mesh, born: number}[]} */
    this.flashes = [];
    this.flashGeometry = new THREE.SphereGeometry(1, 12, 8);

    this.resize();
    window.addEventListener("resize", () => this.resize());
  }

  resize() {
    const w = this.container.clientWidth || window.innerWidth;
    const h = this.container.clientHeight || window.innerHeight;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  /** @param {number[]} size full extents [x, y] (m) */
  setFloor(size) {
    this.floor.children.slice().forEach((c) => {
      this.floor.remove(c);
      dispose(c);
    });
    const [hx, hy] = [(size[0] || 10) / 2, (size[1] || size[0] || 10) / 2];
    const plane = new THREE.Mesh(
      new THREE.PlaneGeometry(2 * hx, 2 * hy),
      new THREE.MeshStandardMaterial({ color: 0x8c9096, roughness: 0.95 }),
    );
    plane.receiveShadow = true;
    this.floor.add(plane);
    const extent = 2 * Math.max(hx, hy);
    const grid = new THREE.GridHelper(extent, Math.round(extent), 0x3c4048, 0x6a6e76);
    grid.rotation.x = Math.PI / 2; // the XZ grid into the XY plane
    grid.position.z = 0.001;
    this.floor.add(grid);
  }

  /**
   * Replace the geometry; avatars and props are rebuilt when next drawn.
   * @param {Geometry} geometry
   */
  setGeometry(geometry) {
    this.geometry = geometry ?? {};
    if (this.geometry.floor?.size) this.setFloor(this.geometry.floor.size);
    for (const view of this.avatars.values()) {
      this.avatarRoot.remove(view.root);
      dispose(view.root);
    }
    this.avatars.clear();
    for (const group of this.props.values()) {
      this.propRoot.remove(group);
      dispose(group);
    }
    this.props.clear();
    for (const [name, spec] of Object.entries(this.geometry.props ?? {})) {
      const { group } = bodyGroup(spec.geoms, spec.color ?? DEFAULT_PROP_COLOR);
      this.props.set(name, group);
      this.propRoot.add(group);
    }
    this.scene.remove(this.fixed);
    dispose(this.fixed);
    this.fixed = bodyGroup(this.geometry.fixed ?? [], DEFAULT_PROP_COLOR).group;
    this.scene.add(this.fixed);
  }

  /**
   * Pose the room: avatars not in `avatars` are removed, new ones built.
   * @param {Map<number, Pose>} avatars
   * @param {Map<string, Pose>} props
   */
  draw(avatars, props) {
    this.vrms.refresh();
    for (const [pid, view] of this.avatars) {
      if (!avatars.has(pid)) {
        this.vrms.drop(pid);
        this.avatarRoot.remove(view.root);
        dispose(view.root);
        this.avatars.delete(pid);
      }
    }
    for (const [pid, pose] of avatars) {
      const nb = pose.positions.length / 3;
      let view = this.avatars.get(pid);
      const spec = this.geometry.avatars?.[String(pid)] ?? null;
      if (view && (view.bodies.length !== nb || view.spec !== spec)) {
        this.avatarRoot.remove(view.root);
        dispose(view.root);
        view = undefined;
      }
      if (!view) {
        view = new AvatarView(spec, nb);
        this.avatars.set(pid, view);
        this.avatarRoot.add(view.root);
      }
      view.update(pose);
      view.root.visible = !this.vrms.pose(pid, pose, spec?.bodies ?? []);
    }
    for (const [name, pose] of props) {
      const group = this.props.get(name);
      if (group) place(group, pose, 0);
    }
  }

  /**
   * Flash a small sphere at each contact, sized by its force.
   * @param {import("./protocol.js").ContactEvent[]} contacts
   * @param {number} now [s]
   */
  flash(contacts, now) {
    for (const c of contacts.slice(0, 32)) {
      const mesh = new THREE.Mesh(
        this.flashGeometry,
        new THREE.MeshBasicMaterial({ color: 0xffd040, transparent: true, opacity: 0.9 }),
      );
      const r = 0.02 + Math.min(0.06, 0.004 * Math.sqrt(Math.max(0, c.force)));
      mesh.scale.setScalar(r);
      mesh.position.set(c.position[0], c.position[1], c.position[2]);
      this.scene.add(mesh);
      this.flashes.push({ mesh, born: now });
    }
    while (this.flashes.length > 128) this.expire(/** @type {any} */ (this.flashes.shift()));
  }

  /** @param {{mesh: THREE.Mesh}} f */
  expire(f) {
    this.scene.remove(f.mesh);
    /** @type {THREE.Material} */ (f.mesh.material).dispose();
  }

  /** @param {number} now [s] */
  render(now) {
    this.flashes = this.flashes.filter((f) => {
      const age = (now - f.born) / FLASH_SECONDS;
      if (age >= 1) {
        this.expire(f);
        return false;
      }
      /** @type {THREE.MeshBasicMaterial} */ (f.mesh.material).opacity = 0.9 * (1 - age);
      return true;
    });
    this.controls.update();
    this.vrms.update();
    this.renderer.render(this.scene, this.camera);
  }

  /** @returns {{meshes: number, placeholders: number, players: number[], props: string[], fixed: number}} */
  counts() {
    let meshes = 0;
    let placeholders = 0;
    for (const v of this.avatars.values()) {
      meshes += v.meshes;
      placeholders += v.placeholders;
    }
    return {
      meshes,
      placeholders,
      players: [...this.avatars.keys()].sort((a, b) => a - b),
      props: [...this.props.keys()],
      fixed: this.fixed.children.length,
    };
  }
}
