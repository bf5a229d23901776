// The desktop fallback without a headset: the mouse drags the hands (left button: the
// right hand, shift + left button: the left hand; the wheel moves it forward and back),
// W/A/S/D move and Q/E turn the body, keys 1-9 set k_stiff. Produces the same three-point
// samples (avatar axes, ik.js) as the headset, so the protocol is the same.

import { quatMul } from "./xr_mapping.js";

const MOVE_M_S = 1.0;
const TURN_RAD_S = 1.5;
const DRAG_M_PER_PX = 0.002;
const WHEEL_M = 0.0005;

export class DesktopInput {
  /**
   * @param {HTMLElement} element where the mouse drags
   * @param {import("./ik.js").ThreePointSample} standing the avatar's standing sample
   */
  constructor(element, standing) {
    this.standing = standing;
    /** body offset in the avatar frame [m] and heading [rad] */
    this.x = 0;
    this.y = 0;
    this.yaw = 0;
    /** hand offsets in the body's frame [m]: forward, left, up */
    this.hands = { left: [0.25, 0.05, 0.3], right: [0.25, -0.05, 0.3] };
    this.kStiff = 1;
    /** @type {Set<string>} */
    this.keys = new Set();
    /** @type {{hand: "left" | "right", x: number, y: number} | null} */
    this.drag = null;
    element.addEventListener("pointerdown", (e) => {
      this.drag = { hand: e.shiftKey ? "left" : "right", x: e.clientX, y: e.clientY };
    });
    addEventListener("pointerup", () => (this.drag = null));
    addEventListener("pointermove", (e) => {
      if (!this.drag) return;
      this.moveHand(this.drag.hand, 0, -(e.clientX - this.drag.x) * DRAG_M_PER_PX, -(e.clientY - this.drag.y) * DRAG_M_PER_PX);
      this.drag.x = e.clientX;
      this.drag.y = e.clientY;
    });
    element.addEventListener("wheel", (e) => {
      this.moveHand(e.shiftKey ? "left" : "right", -e.deltaY * WHEEL_M, 0, 0);
      e.preventDefault();
    });
    addEventListener("keydown", (e) => {
      const key = e.key.toLowerCase();
      if (/^[1-9]$/.test(key)) this.kStiff = Number(key);
      this.keys.add(key);
    });
    addEventListener("keyup", (e) => this.keys.delete(e.key.toLowerCase()));
  }

  /**
   * @param {"left" | "right"} hand
   * @param {number} fwd [m]
   * @param {number} left [m]
   * @param {number} up [m]
   */
  moveHand(hand, fwd, left, up) {
    const h = this.hands[hand];
    h[0] = Math.min(0.6, Math.max(-0.2, h[0] + fwd));
    h[1] = Math.min(0.6, Math.max(-0.6, h[1] + left));
    h[2] = Math.min(0.9, Math.max(-0.3, h[2] + up));
  }

  /**
   * Advance the keys by dt and return the sample.
   * @param {number} dt [s]
   * @returns {import("./ik.js").ThreePointSample}
   */
  sample(dt) {
    const k = this.keys;
    const fwd = (k.has("w") ? 1 : 0) - (k.has("s") ? 1 : 0);
    const side = (k.has("a") ? 1 : 0) - (k.has("d") ? 1 : 0);
    this.yaw += ((k.has("q") ? 1 : 0) - (k.has("e") ? 1 : 0)) * TURN_RAD_S * dt;
    const c = Math.cos(this.yaw);
    const s = Math.sin(this.yaw);
    this.x += (c * fwd - s * side) * MOVE_M_S * dt;
    this.y += (s * fwd + c * side) * MOVE_M_S * dt;
    const st = this.standing;
    const turn = [Math.cos(this.yaw / 2), 0, 0, Math.sin(this.yaw / 2)];
    const place = (/** @type {number[]} */ local) => [
      this.x + c * local[0] - s * local[1],
      this.y + s * local[0] + c * local[1],
      local[2],
    ];
    const shoulder = st.headPos[2] - 0.3;
    const hand = (/** @type {number[]} */ h) => place([h[0], h[1] + (h[1] >= 0 ? 0.15 : -0.15), shoulder - 0.3 + h[2]]);
    return {
      headPos: place(st.headPos),
      headQuat: quatMul(turn, st.headQuat),
      leftPos: hand(this.hands.left),
      leftQuat: quatMul(turn, st.leftQuat),
      rightPos: hand(this.hands.right),
      rightQuat: quatMul(turn, st.rightQuat),
    };
  }
}
