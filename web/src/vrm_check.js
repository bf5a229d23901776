// What the page asks of a VRM file before three-vrm parses it: the limits and the checks
// of the server's reader (shared/vrm/limits.py, gltf.py, humanoid.py), so that a file
// that reached the page some other way (a server of another version, a proxy, a cache)
// is refused with a message saying what is wrong, and the player keeps the capsule
// mannequin, rather than the page stalling on it or drawing a body without its bones.

import LIMITS from "./vrm_limits.json" with { type: "json" };

// The limits and bones come from the server's reader: web/src/vrm_limits.json is written
// by shared/vrm/page_limits.py, and a Python test fails when the two differ.
/** Largest VRM file accepted [bytes] (shared/vrm/limits.py MAX_VRM_BYTES). */
export const MAX_VRM_BYTES = LIMITS.max_vrm_bytes;
/** Most vertices over all meshes (shared/vrm/limits.py MAX_VERTICES). */
export const MAX_VERTICES = LIMITS.max_vertices;
/** The humanoid bones VRM 1.0 requires (shared/vrm/humanoid.py VRM_REQUIRED). */
export const VRM_REQUIRED = LIMITS.required_bones;

const GLTF_MAGIC = 0x46546c67; // "glTF"
const JSON_CHUNK = 0x4e4f534a; // "JSON"

/**
 * The humanoid bone names a VRM extension lists (either version); null if malformed.
 * @param {any} ext the glTF's `extensions`
 * @returns {string[] | null}
 */
function humanBones(ext) {
  if (ext.VRMC_vrm) {
    const bones = ext.VRMC_vrm?.humanoid?.humanBones;
    return bones && typeof bones === "object" ? Object.keys(bones) : null;
  }
  const bones = ext.VRM?.humanoid?.humanBones;
  return Array.isArray(bones) ? bones.map((b) => String(b?.bone)) : null;
}

/**
 * Why the bytes of a VRM file cannot be drawn, or null if they can be handed to three-vrm.
 * @param {ArrayBuffer} buffer
 * @returns {string | null}
 */
export function vrmProblem(buffer) {
  const size = buffer.byteLength;
  if (size > MAX_VRM_BYTES) return `${size} bytes; at most ${MAX_VRM_BYTES} are accepted`;
  const view = new DataView(buffer);
  if (size < 12 || view.getUint32(0, true) !== GLTF_MAGIC) return "not a glTF binary (GLB)";
  const declared = view.getUint32(8, true);
  if (declared > size) return `truncated: the header says ${declared} bytes, ${size} came`;
  if (size < 20) return "truncated: no JSON chunk";
  const jsonLength = view.getUint32(12, true);
  if (view.getUint32(16, true) !== JSON_CHUNK) return "the first chunk is not JSON";
  if (20 + jsonLength > size) return `truncated: the JSON chunk needs ${20 + jsonLength} bytes`;
  let doc;
  try {
    doc = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 20, jsonLength)));
  } catch {
    return "its JSON chunk does not parse";
  }
  const next = 20 + jsonLength + ((4 - (jsonLength % 4)) % 4);
  if (next + 8 <= size && next + 8 + view.getUint32(next, true) > size) {
    return "truncated: the binary chunk is cut short";
  }
  const ext = doc?.extensions ?? {};
  if (!ext.VRMC_vrm && !ext.VRM) return "a glTF file without a VRM extension (neither VRMC_vrm nor VRM)";
  const bones = humanBones(ext);
  if (!bones) return "its humanoid's humanBones are malformed";
  const missing = VRM_REQUIRED.filter((b) => !bones.includes(b));
  if (missing.length) return `the humanoid lacks required bones: ${missing.join(", ")}`;
  let vertices = 0;
  for (const mesh of doc.meshes ?? []) {
    for (const prim of mesh?.primitives ?? []) {
      const at = prim?.attributes?.POSITION;
      if (typeof at === "number") vertices += Number(doc.accessors?.[at]?.count) || 0;
    }
  }
  if (vertices > MAX_VERTICES) return `${vertices} vertices; at most ${MAX_VERTICES} are accepted`;
  return null;
}
