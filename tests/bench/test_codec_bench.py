"""`pliant bench codec`: the codec's cost per frame, written as JSON and a plot."""

from __future__ import annotations

import json
from pathlib import Path

from pliant.bench.codec import run, table
from pliant.client.replay import record_stream


def test_codec_bench_writes_every_case_with_a_digest_of_its_bytes(tmp_path: Path) -> None:
    stream = tmp_path / "stream.npz"
    record_stream("clip:punch", seconds=0.3).save(stream)
    report = run(tmp_path / "out", rounds=1, batches=3, snapshots=3, stream_file=stream)
    saved = json.loads((tmp_path / "out" / "codec.json").read_text())
    assert saved["cases"] == report["cases"]
    assert (tmp_path / "out" / "codec.png").stat().st_size > 0
    cases = report["cases"]
    assert set(cases) == {"upstream_key", "upstream_delta", "snapshot_full", "snapshot_delta"}
    # delta batches are coded against the stream: smaller than key batches of the same records
    assert cases["upstream_delta"]["mean_bytes"] < cases["upstream_key"]["mean_bytes"]
    assert cases["upstream_key"]["sha256"] != cases["upstream_delta"]["sha256"]
    for c in cases.values():
        assert c["encode"]["median_us"] > 0 and c["decode"]["median_us"] > 0
        assert c["deflate"]["mean_bytes"] > 0
    assert "upstream_delta" in table(report)
