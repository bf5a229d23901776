"""Two VRM avatars on the spectator page, hugging: skinned (three-vrm), posed by the
simulation, in headless Chromium against a real server with two real bots."""

from __future__ import annotations

import asyncio
import hashlib
import os
import re
import threading
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from pliant.bench.avatars import DEFAULT_FILES
from pliant.bench.serverproc import ServerProcess
from pliant.client.bot import make_bots, run_bots
from pliant.client.scenarios import scenario
from pliant.client.vrm_upload import vrm_avatar
from pliant.shared.avatar import build_avatar
from pliant.shared.vrm import MAX_VRM_BYTES
from pliant.shared.vrm.gltf import load_glb
from pliant.shared.vrm.humanoid import read_humanoid
from pliant.shared.vrm.mesh import rest_mesh
from pliant.shared.vrm.reader import read_vrm

# a whole loop of the paper's scenes must pass on a loaded machine: more than the default
pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(1200)]

STATIC = Path(__file__).resolve().parents[2] / "server" / "static" / "app.js"
FILES = DEFAULT_FILES
#: where to keep a screenshot of the loop's hug too (the README's picture), if set
SAVE = os.environ.get("PLIANT_VRM_SCREENSHOT")
#: the hug of the paper loop: some avatar has both forearms bent (more than 74 degrees)
HUG = """() => [...window.pliant.view.vrms.players.values()].some((e) => e.vrm &&
  ['leftLowerArm', 'rightLowerArm'].every((b) =>
    Math.abs(e.vrm.humanoid.getNormalizedBoneNode(b).quaternion.w) < 0.8))"""
WAIT_MS = 600_000  # events on a loaded 2-core machine: generous, never a fixed sleep

BONES = """() => [...window.pliant.view.vrms.players.entries()].map(([pid, e]) => ({
  pid, loaded: !!e.vrm, error: e.error, vrm0: e.vrm0,
  holder: [e.holder.position.x, e.holder.position.y, e.holder.position.z],
  arm: e.vrm ? Math.abs(e.vrm.humanoid.getNormalizedBoneNode("leftUpperArm").quaternion.w) : null,
}))"""


@pytest.fixture(scope="module")
def hugging() -> Iterator[ServerProcess]:
    if not STATIC.is_file():
        pytest.fail("the page is not built: run `make web`")
    with ServerProcess(timeout=300.0) as srv:  # a start-up, not an event: a loaded machine
        spawns = [(p.x, p.y, p.yaw) for p in scenario("paper-loop", build_avatar()).spawns]
        srv.create_room("vrmhug", "empty", spawns=spawns)
        descs = [vrm_avatar(f, srv.ws) for f in FILES]  # uploads both files
        # the paper's scenes in a loop (a single hug plays once, maybe before the page is up)
        bots = make_bots(f"{srv.ws}/ws/vrmhug", "paper-loop", 2, descriptions=descs)
        t = threading.Thread(
            target=lambda: asyncio.run(run_bots(bots, 900.0, stagger_s=0.2)), daemon=True
        )
        t.start()
        yield srv
        for b in bots:
            b.stop()
        t.join(timeout=30)


#: For each VRM on the page: the largest angle [rad] between a normalized humanoid bone's
#: world rotation (taken relative to the model's rest frame, the normalized root's) and the
#: world rotation of the simulated body it was posed from (the snapshot's, the Python
#: side's frame): what web/src/vrm.js's frame change must keep equal, bone by bone.
POSE_ERROR = """() => [...window.pliant.view.vrms.players.entries()].map(([pid, e]) => {
  if (!e.vrm || !e.posed) return { pid, bones: 0, worst: null, unframed: null };
  const Quaternion = e.holder.quaternion.constructor; // three.js's, from the page
  const root = new Quaternion();
  e.vrm.humanoid.normalizedHumanBonesRoot.getWorldQuaternion(root);
  const rootInv = root.clone().invert();
  const q = e.posed.quaternions;
  let worst = 0, bones = 0, unframed = 0;
  for (const [name, i] of e.posed.index) {
    const node = e.vrm.humanoid.getNormalizedBoneNode(name);
    if (!node) continue;
    const got = new Quaternion();
    node.getWorldQuaternion(got);
    got.multiply(rootInv);
    const want = new Quaternion(q[4 * i + 1], q[4 * i + 2], q[4 * i + 3], q[4 * i]).normalize();
    worst = Math.max(worst, got.angleTo(want));
    // the control: the same check without the frame change fails by the holder's turn
    node.getWorldQuaternion(got);
    unframed = Math.max(unframed, got.angleTo(want));
    bones++;
  }
  return { pid, bones, worst, unframed };
})"""

#: For each VRM on the page: the furthest [m] any mapped humanoid bone is drawn (its raw
#: node, which carries the meshes) from the simulated body it was posed from. A scale or a
#: node transform not applied, a rest pose read otherwise than the reader reads it, or the
#: model not put where the simulated hips are: each moves the joints off their bodies.
JOINT_ERROR = """() => [...window.pliant.view.vrms.players.entries()].map(([pid, e]) => {
  if (!e.vrm || !e.posed) return { pid, bones: 0, worst: null };
  const Vector3 = e.holder.position.constructor; // three.js's, from the page
  const p = e.posed.positions;
  let worst = 0, bones = 0;
  for (const [name, i] of e.posed.index) {
    const node = e.vrm.humanoid.getRawBoneNode(name);
    if (!node) continue;
    const at = new Vector3();
    node.getWorldPosition(at);
    worst = Math.max(worst, at.distanceTo(new Vector3(p[3 * i], p[3 * i + 1], p[3 * i + 2])));
    bones++;
  }
  return { pid, bones, worst };
})"""

#: For each VRM on the page: the extent [m] (x, y, z in Pliant's frame, z up) of every
#: vertex it draws (skinning applied), with the model put in its rest pose for the
#: measure (the humanoid's normalized pose and the spring bones reset) and then given its
#: pose back.
REST_EXTENT = """() => [...window.pliant.view.vrms.players.entries()].map(([pid, e]) => {
  if (!e.vrm) return { pid, extent: null };
  const Vector3 = e.holder.position.constructor;
  const h = e.vrm.humanoid;
  const saved = []; // every node's pose, given back after the measure
  e.vrm.scene.traverse((o) => saved.push([o, o.quaternion.clone(), o.position.clone()]));
  for (const name of Object.keys(h.humanBones)) {
    const node = h.getNormalizedBoneNode(name);
    if (node) saved.push([node, node.quaternion.clone(), node.position.clone()]);
  }
  h.resetNormalizedPose();
  h.update();
  e.holder.updateMatrixWorld(true);
  e.vrm.springBoneManager?.reset(); // the hair and skirt at rest too
  e.holder.updateMatrixWorld(true);
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  const v = new Vector3();
  let vertices = 0;
  e.vrm.scene.traverse((o) => {
    if (!o.isMesh || !o.visible) return;
    const n = o.geometry.getAttribute("position").count;
    for (let i = 0; i < n; i++) {
      o.getVertexPosition(i, v); // skinned: the bones' transforms applied
      v.applyMatrix4(o.matrixWorld);
      [v.x, v.y, v.z].forEach((c, k) => {
        lo[k] = Math.min(lo[k], c);
        hi[k] = Math.max(hi[k], c);
      });
    }
    vertices += n;
  });
  for (const [node, q, x] of saved) { node.quaternion.copy(q); node.position.copy(x); }
  h.update();
  e.holder.updateMatrixWorld(true);
  return { pid, vrm0: e.vrm0, vertices, extent: hi.map((x, k) => x - lo[k]) };
})"""

FRAMES = "() => window.pliant.state.frames"


def file_extent(path: Path) -> list[float]:
    """[m] the extent (x, y, z in Pliant's frame) of every mesh in the file at rest, read
    here from the glTF itself (skinned meshes through their skin, the others through their
    nodes' transforms): what the page must draw, whatever the meshes are."""
    import numpy as np

    glb = load_glb(path.read_bytes(), path.name)
    hum = read_humanoid(glb)
    skinned = rest_mesh(glb, hum.to_pliant, {n: b for b, n in hum.nodes.items()}, ["hips"])
    parts = [skinned.vertices] if skinned is not None else []
    for i, node in enumerate(glb.doc.nodes):
        if node.mesh is None or node.skin is not None:
            continue
        for prim in glb.doc.meshes[node.mesh].primitives:
            v = glb.read(prim.attributes.POSITION).astype(np.float64)
            world = (glb.world[i] @ np.c_[v, np.ones(len(v))].T).T[:, :3]
            parts.append(world @ hum.to_pliant.T)
    pts = np.concatenate(parts)
    return [float(x) for x in pts.max(axis=0) - pts.min(axis=0)]


def differing_share(a: Path, b: Path) -> float:
    """The share of pixels that differ by more than 24 (of 255) in some channel."""
    import numpy as np
    from PIL import Image

    one = np.asarray(Image.open(a).convert("RGB"), dtype=np.int16)
    two = np.asarray(Image.open(b).convert("RGB"), dtype=np.int16)
    return float((np.abs(one - two).max(axis=2) > 24).mean())


def test_two_vrm_avatars_are_drawn_skinned_and_posed(
    hugging: ServerProcess, tmp_path: Path, chromium_page
) -> None:
    with chromium_page({"width": 1000, "height": 700}) as (page, errors):
        page.goto(f"{hugging.url}/?room=vrmhug", timeout=120_000)  # a loaded machine
        page.wait_for_function(
            "() => window.pliant && window.pliant.state.snapshots > 30"
            " && (window.pliant.view.vrms.loaded == 2 || window.pliant.view.vrms.errors.length)",
            timeout=WAIT_MS,
        )
        assert page.evaluate("() => window.pliant.view.vrms.errors") == []
        first = page.evaluate(BONES)
        # the arms move: wait for an upper arm swung forward about the vertical (the model's
        # y; the stance's arms down are about its z), as the loop's hit, slap and hug do
        page.wait_for_function(
            "() => [...window.pliant.view.vrms.players.values()].some((e) => e.vrm &&"
            " ['leftUpperArm', 'rightUpperArm'].some((b) =>"
            " Math.abs(e.vrm.humanoid.getNormalizedBoneNode(b).quaternion.y) > 0.45))",
            timeout=WAIT_MS,  # the bots play the loop slowly on a loaded machine
        )
        pose = page.evaluate(POSE_ERROR)
        joints = page.evaluate(JOINT_ERROR)
        rest = page.evaluate(REST_EXTENT)
        page.evaluate(
            "() => { const v = window.pliant.view; v.camera.position.set(1.6, -1.9, 1.5);"
            " v.controls.target.set(0.2, 0, 0.9); v.controls.update(); }"
        )
        frames = page.evaluate(FRAMES)
        page.wait_for_function(f"() => window.pliant.state.frames > {frames + 3}")
        later = page.evaluate(BONES)
        counts = page.evaluate("() => window.pliant.view.counts()")
        shot = tmp_path / "vrm_hug.png"
        page.screenshot(path=str(shot))
        # the same room drawn as capsule mannequins: the skinned picture is another one
        page.evaluate("() => { window.pliant.view.vrms.enabled = false; }")
        frames = page.evaluate(FRAMES)
        page.wait_for_function(f"() => window.pliant.state.frames > {frames + 3}")
        capsules = tmp_path / "capsules.png"
        page.screenshot(path=str(capsules))
        if SAVE:  # the README's picture: the two skinned, from the side, at the hug
            page.evaluate(
                "() => { const v = window.pliant.view; v.vrms.enabled = true;"
                " v.camera.position.set(-0.6, -3.4, 1.6); v.controls.target.set(0.45, 0, 0.95);"
                " v.controls.update(); }"
            )
            page.wait_for_function(HUG, timeout=WAIT_MS, polling=50)
            frames = page.evaluate(FRAMES)
            page.wait_for_function(f"() => window.pliant.state.frames > {frames + 2}")
            page.screenshot(path=SAVE, clip={"x": 215, "y": 40, "width": 635, "height": 640})
    assert not errors, errors
    assert sorted(e["vrm0"] for e in first) == [False, True]  # Godette 0.x, robot 1.0
    assert all(e["loaded"] and e["error"] is None for e in later)
    # every mapped humanoid bone turned as its simulated body, in both VRM versions' frames
    assert len(pose) == 2 and all(p["bones"] >= 15 for p in pose), pose
    assert max(p["worst"] for p in pose) < 1e-3, pose
    assert min(p["unframed"] for p in pose) > 0.5, pose  # the check tells frames apart
    # every mapped bone drawn where its simulated body is
    assert len(joints) == 2 and all(j["bones"] >= 15 for j in joints), joints
    assert max(j["worst"] for j in joints) < 0.01, joints
    # each model drawn at its file's size: at rest, the extent of what the page draws is
    # the extent of the file's meshes, within 1 %, and Godette (skinned: her mesh is her
    # body) is as tall as her skeleton. debug_robot's mesh is not a body but an axis
    # gizmo of 0.25 m bars on each bone, eyes and toes included: 2.23 m from the foot
    # gizmos (below the floor) to the eye gizmos, over a 1.74 m skeleton; so it is drawn.
    by_version = {r["vrm0"]: r for r in rest}
    for path, vrm0 in zip(FILES, (True, False), strict=True):
        drawn, want = by_version[vrm0]["extent"], file_extent(path)
        assert by_version[vrm0]["vertices"] > 0
        for k in range(3):
            assert abs(drawn[k] - want[k]) <= 0.01 * want[k], (path.name, drawn, want)
    godette = read_vrm(str(FILES[0])).skeleton.height
    assert abs(by_version[True]["extent"][2] - godette) <= 0.1 * godette, (rest, godette)
    assert counts["players"] == sorted(e["pid"] for e in later)
    for e in later:  # the model stands where its simulated hips are (the floor is z = 0)
        assert -3.0 < e["holder"][0] < 3.0 and abs(e["holder"][2]) < 0.5
    assert shot.stat().st_size > 10_000
    assert differing_share(shot, capsules) > 0.01  # skins, not capsules


ENTRIES = """() => Object.fromEntries([...window.pliant.view.vrms.players.entries()].map(
  ([pid, e]) => [pid, { loaded: !!e.vrm, error: e.error }]))"""


def test_bad_vrm_files_are_refused_on_the_page_which_keeps_drawing(
    hugging: ServerProcess, chromium_page, vrm_files: ModuleType
) -> None:
    """The room's listing is given five more players, whose files are the issue's bad
    ones (served in place of the server's, which stores only good files): each is refused
    with a message naming the file and what is wrong, the page throws nothing and goes on
    drawing, and the two real players stay skinned."""
    files = vrm_files
    godette, robot = FILES
    bad: dict[str, tuple[bytes, str]] = {
        "truncated": (files.truncated(robot), "truncated"),
        "no-vrm": (files.without_vrm(godette), "without a VRM extension"),
        "no-bone": (files.without_bone(robot, "leftHand"), "lacks required bones: leftHand"),
        "dense": (files.with_vertices(robot, 1_000_000), "1000072 vertices; at most 500000"),
        # a 1 GB file is refused by its length the same way, before a byte is read
        "huge": (b"glTF" + bytes(MAX_VRM_BYTES), f"{MAX_VRM_BYTES + 4} bytes; at most"),
    }
    by_sha = {hashlib.sha256(data).hexdigest(): data for data, _ in bad.values()}
    fake = {
        str(9001 + k): hashlib.sha256(data).hexdigest() for k, (data, _) in enumerate(bad.values())
    }

    def listing(route: Any) -> None:
        real = route.fetch()
        route.fulfill(response=real, json={**real.json(), **fake})

    def serve(route: Any) -> None:
        sha = route.request.url.rsplit("/", 1)[-1]
        if sha in by_sha:
            route.fulfill(body=by_sha[sha], content_type="model/gltf-binary")
        else:
            route.continue_()

    with chromium_page({"width": 800, "height": 600}) as (page, errors):
        page.route(re.compile(r"/rooms/vrmhug/vrm$"), listing)
        page.route(re.compile(r"/vrm/[0-9a-f]{64}$"), serve)
        page.goto(f"{hugging.url}/?room=vrmhug", timeout=120_000)
        page.wait_for_function(
            "() => window.pliant && window.pliant.view.vrms.loaded == 2"
            f" && window.pliant.view.vrms.errors.length >= {len(bad)}",
            timeout=WAIT_MS,
        )
        frames = page.evaluate(FRAMES)
        page.wait_for_function(f"() => window.pliant.state.frames > {frames + 3}")
        entries = page.evaluate(ENTRIES)
    assert not errors, errors
    for pid, (kind, (_, fragment)) in zip(fake, bad.items(), strict=True):
        error = entries[pid]["error"]
        assert not entries[pid]["loaded"] and error is not None, (kind, entries[pid])
        assert error.startswith(f"VRM file {fake[pid][:12]}:") and fragment in error, (kind, error)
    real = [e for pid, e in entries.items() if pid not in fake]
    assert len(real) == 2 and all(e["loaded"] and e["error"] is None for e in real), entries
