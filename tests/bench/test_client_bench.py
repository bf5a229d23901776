"""`pliant bench client` runs every input kind through the real client loop (a VMC sender
in its own process included) and reports each kind's steps, frames and time split."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from pliant.bench.client import BVH, KINDS, run
from pliant.shared.errors import ConfigError


@pytest.mark.slow
@pytest.mark.skipif(not BVH.is_file(), reason=f"needs {BVH} (../shared/mocap)")
def test_the_client_bench_runs_every_kind_and_says_where_the_time_went(tmp_path: Path) -> None:
    seconds = 0.2
    report = run(tmp_path, seconds, compare=True)
    written = json.loads((tmp_path / "client.json").read_text())
    assert written == json.loads(json.dumps(report))
    assert (tmp_path / "client.png").stat().st_size > 0
    assert set(written["inputs"]) == set(KINDS)
    keys = set(written["split_keys"])
    assert {"input", "pose_to_qpos", "tracker", "encode"} <= keys
    for kind, r in written["inputs"].items():
        for entry in (r, r["per_step"]):
            assert entry["steps"] == round(seconds / 0.002), kind
            assert entry["input_frames"] >= 1, kind  # the input was read, not a rest pose
            assert set(entry["split_ms_per_step"]) == keys
            assert entry["split_ms_per_step"]["tracker"] > 0, kind  # PLIANT tracked
            assert math.isfinite(entry["realtime_factor"]) and entry["realtime_factor"] > 0
            assert entry["bytes_per_s"] > 0
    # a framed input converts fewer poses than the per-step reference
    for kind in ("clip", "bvh", "threepoint"):
        r = written["inputs"][kind]
        assert r["input_frames"] < r["per_step"]["input_frames"], kind
    vmc = written["inputs"]["vmc"]
    assert vmc["vmc_frames"] >= 1 and vmc["vmc_malformed"] == 0
    assert vmc["split_ms_per_step"]["vmc_parse"] > 0


def test_a_wrong_kind_or_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown input kind 'kinect'"):
        run(tmp_path, 0.1, ("clip", "kinect"))
    with pytest.raises(ConfigError, match=r"nope\.bvh"):
        run(tmp_path, 0.1, ("bvh",), bvh=tmp_path / "nope.bvh")
