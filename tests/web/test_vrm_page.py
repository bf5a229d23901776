"""Two VRM avatars on the spectator page, hugging: skinned (three-vrm), posed by the
simulation, in headless Chromium against a real server with two real bots."""

from __future__ import annotations

import asyncio
import os
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from pliant.bench.serverproc import ServerProcess
from pliant.client.bot import make_bots, run_bots
from pliant.client.scenarios import scenario
from pliant.client.vrm_upload import vrm_avatar
from pliant.shared.avatar import build_avatar

# a whole loop of the paper's scenes must pass on a loaded machine: more than the default
pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(1200)]

STATIC = Path(__file__).resolve().parents[2] / "server" / "static" / "app.js"
AVATARS = Path(__file__).resolve().parents[2] / ".." / "shared" / "avatars"
FILES = (AVATARS / "godette" / "Godette_vrm_v4.vrm", AVATARS / "debug_robot" / "debug_robot.vrm")
#: where to keep the screenshot too (the README's picture), if set
SAVE = os.environ.get("PLIANT_VRM_SCREENSHOT")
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

FRAMES = "() => window.pliant.state.frames"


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
        if SAVE:
            shutil.copy(shot, SAVE)
        # the same room drawn as capsule mannequins: the skinned picture is another one
        page.evaluate("() => { window.pliant.view.vrms.enabled = false; }")
        frames = page.evaluate(FRAMES)
        page.wait_for_function(f"() => window.pliant.state.frames > {frames + 3}")
        capsules = tmp_path / "capsules.png"
        page.screenshot(path=str(capsules))
    assert not errors, errors
    assert sorted(e["vrm0"] for e in first) == [False, True]  # Godette 0.x, robot 1.0
    assert all(e["loaded"] and e["error"] is None for e in later)
    # every mapped humanoid bone turned as its simulated body, in both VRM versions' frames
    assert len(pose) == 2 and all(p["bones"] >= 15 for p in pose), pose
    assert max(p["worst"] for p in pose) < 1e-3, pose
    assert min(p["unframed"] for p in pose) > 0.5, pose  # the check tells frames apart
    assert counts["players"] == sorted(e["pid"] for e in later)
    for e in later:  # the model stands where its simulated hips are (the floor is z = 0)
        assert -3.0 < e["holder"][0] < 3.0 and abs(e["holder"][2]) < 0.5
    assert shot.stat().st_size > 10_000
    assert differing_share(shot, capsules) > 0.01  # skins, not capsules
