"""The cost of the wire codec per message: `pliant bench codec --out out/codec`.

What the server's event loop and a client spend per frame, through the real
`codec.encode` / `codec.decode` (msgpack framing and every check included):

- `upstream_key` / `upstream_delta`: one Upstream batch of the default avatar, 10 records
  of targets, target velocities, torques and k_stiff, as a replaying bot sends them
  (`client.replay.record_stream`: the performer's pipeline over a real clip, through
  `client/driver.py`, on its grids: `tracking_encoding`, protocol 3); key batches are
  coded alone, delta batches against the stream's history, as on a connection;
- `snapshot_full` / `snapshot_delta`: one Snapshot of 16 avatars of the protocol's
  reference dancers (`bandwidth.lively_dancers`), the first full, the rest delta-coded.

Each case runs its whole stream of frames `--rounds` times; a round's thread CPU time
over its frame count is one sample (CPU time: the machine is shared, wall time would
measure the neighbours). The JSON has the median and the best round in microseconds
per frame, and a SHA-256 of every frame's bytes, so that two commits can be checked to
write the same bytes. `--baseline FILE` (an earlier codec.json) puts its figures beside
these in the table and the plot.

The script also runs on its own (`python bench/codec.py --out DIR`) against whichever
`pliant` is importable, so that the same input can be timed on an older tree.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import statistics
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
BATCH = 10
AVATARS = 16


def stream_encoding() -> Any:
    """The encoding the client's own step puts a tracked stream on (`tracking_encoding`,
    protocol 3), or None for a tree that has one encoding for all (the default)."""
    try:
        from pliant.client.driver import tracking_encoding
    except ImportError:
        return None
    from pliant.shared.avatar import build_avatar

    return tracking_encoding(build_avatar())


def upstream_messages(stream: dict[str, Array], batches: int, encoding: Any = None) -> list[Any]:
    """`batches` consecutive Upstream batches of BATCH records, as `ReplayBot` builds them
    (in the stream's `encoding`, where the tree has one)."""
    from pliant.shared.protocol import Upstream

    n = stream["targets"].shape[0]
    extra = {} if encoding is None else {"encoding": encoding}
    out = []
    for b in range(batches):
        idx = (b * BATCH + np.arange(BATCH)) % n
        out.append(
            Upstream(
                b * BATCH,
                stream["targets"][idx],
                np.ones(BATCH),
                torques=stream["torques"][idx],
                target_velocities=stream["target_velocities"][idx],
                **extra,
            )
        )
    return out


def snapshot_messages(frames: int, full: bool = False) -> list[Any]:
    from pliant.shared.protocol import AvatarBodies, PlayerId, Snapshot
    from pliant.shared.protocol.bandwidth import lively_dancers

    pos, quat = lively_dancers(AVATARS, seconds=frames / 60.0)
    return [
        Snapshot(
            i,
            i / 60.0,
            [AvatarBodies(PlayerId(a), pos[i, a], quat[i, a]) for a in range(AVATARS)],
            full=full or i == 0,
        )
        for i in range(pos.shape[0])
    ]


def _rounds(fn: Callable[[], int], rounds: int) -> dict[str, float]:
    """fn() runs a stream and returns its frame count -> microseconds per frame."""
    samples = []
    for _ in range(rounds):
        t0 = time.thread_time()
        count = fn()
        samples.append(1e6 * (time.thread_time() - t0) / count)
    return {"median_us": statistics.median(samples), "best_us": min(samples)}


def _case(
    messages: list[Any], history: Callable[[], Any] | None, kind: str, rounds: int
) -> dict[str, Any]:
    """Encode and decode `messages` in order, each pass with fresh histories."""
    from pliant.shared.protocol.codec import decode, encode

    def kw() -> dict[str, Any]:
        return {} if history is None else {kind: history()}

    frames: list[bytes] = []

    def enc() -> int:
        h = kw()
        frames[:] = [encode(m, **h) for m in messages]
        return len(messages)

    def dec() -> int:
        h = kw()
        for f in frames:
            decode(f, **h)
        return len(frames)

    enc()
    digest = hashlib.sha256(b"".join(len(f).to_bytes(4, "big") + f for f in frames))
    return {
        "frames": len(frames),
        "mean_bytes": sum(map(len, frames)) / len(frames),
        "sha256": digest.hexdigest(),
        "encode": _rounds(enc, rounds),
        "decode": _rounds(dec, rounds),
        "deflate": deflate(frames, rounds),
    }


def deflate(frames: list[bytes], rounds: int) -> dict[str, float]:
    """What permessage-deflate (RFC 7692, as websockets negotiates it by default: 12-bit
    windows, memory level 5, context kept between messages) makes of a stream of frames:
    mean bytes, and the CPU time of compressing and decompressing one frame [us]."""
    sizes: list[int] = []
    packed: list[bytes] = []

    def compress() -> int:
        c = zlib.compressobj(zlib.Z_DEFAULT_COMPRESSION, zlib.DEFLATED, -12, 5)
        packed[:] = [(c.compress(f) + c.flush(zlib.Z_SYNC_FLUSH))[:-4] for f in frames]
        sizes[:] = [len(p) for p in packed]
        return len(frames)

    def decompress() -> int:
        d = zlib.decompressobj(-12)
        for p in packed:
            d.decompress(p + b"\x00\x00\xff\xff")
        return len(frames)

    out = {"mean_bytes": 0.0}
    out["compress_us"] = _rounds(compress, rounds)["median_us"]
    out["decompress_us"] = _rounds(decompress, rounds)["median_us"]
    out["mean_bytes"] = sum(sizes) / len(sizes)
    return out


def record(motion: str, path: Path) -> dict[str, Array]:
    """The recorded stream of `motion`, kept in `path` (.npz) to time two trees alike.
    Since protocol 3 a tree's stream is on its own grids (`stream_encoding`): give each
    tree its own file."""
    if not path.exists():
        from pliant.client.replay import record_stream

        record_stream(motion).save(path)
    with np.load(path) as z:
        return {k: np.asarray(z[k]) for k in ("targets", "target_velocities", "torques")}


def run(
    out: Path,
    rounds: int = 15,
    batches: int = 50,
    snapshots: int = 30,
    motion: str = "clip:punch",
    stream_file: Path | None = None,
    baseline: Path | None = None,
) -> dict[str, Any]:
    from pliant.shared.protocol.snapshot_encoding import SnapshotHistory
    from pliant.shared.protocol.upstream_encoding import UpstreamHistory

    out.mkdir(parents=True, exist_ok=True)
    stream = record(motion, stream_file or out / "stream.npz")
    ups = upstream_messages(stream, batches, stream_encoding())
    snaps = snapshot_messages(snapshots)
    cases = {
        "upstream_key": _case(ups, None, "upstream", rounds),
        "upstream_delta": _case(ups, UpstreamHistory, "upstream", rounds),
        "snapshot_full": _case(snapshot_messages(5, full=True), None, "snapshots", rounds),
        "snapshot_delta": _case(snaps, SnapshotHistory, "snapshots", rounds),
    }
    import pliant.shared

    report: dict[str, Any] = {
        "cases": cases,
        "rounds": rounds,
        "motion": motion,
        "records_per_batch": BATCH,
        "avatars": AVATARS,
        "code": str(Path(pliant.shared.__file__).parent.parent),
        "versions": _versions(),
    }
    if baseline is not None:
        report["baseline"] = json.loads(baseline.read_text())["cases"]
    (out / "codec.json").write_text(json.dumps(report, indent=2))
    plot(report, out / "codec.png")
    return report


def _versions() -> dict[str, str]:
    import os

    import msgpack

    v = {"python": platform.python_version(), "numpy": np.__version__}
    v["msgpack"] = ".".join(map(str, msgpack.version))
    v["load"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    return v


def table(report: dict[str, Any]) -> str:
    base = report.get("baseline")
    head = "| frame | bytes | encode [us] | decode [us] |"
    if base:
        head = "| frame | bytes | encode before / after [us] | decode before / after [us] |"
    rows = [head, "|---|---|---|---|"]
    for name, c in report["cases"].items():
        cells = []
        for op in ("encode", "decode"):
            now = c[op]["median_us"]
            if base and name in base:
                was = base[name][op]["median_us"]
                cells.append(f"{was:.0f} / {now:.0f} ({was / now:.1f}x)")
            else:
                cells.append(f"{now:.0f}")
        rows.append(f"| {name} | {c['mean_bytes']:.0f} | {cells[0]} | {cells[1]} |")
    rows += [
        "",
        "| frame | bytes | deflated bytes | compress + decompress [us] |",
        "|---|---|---|---|",
    ]
    for name, c in report["cases"].items():
        d = c["deflate"]
        rows.append(
            f"| {name} | {c['mean_bytes']:.0f} | {d['mean_bytes']:.0f} "
            f"| {d['compress_us']:.0f} + {d['decompress_us']:.0f} |"
        )
    return "\n".join(rows)


def plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["cases"])
    base = report.get("baseline") or {}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    x = np.arange(len(names))
    for ax, op in zip(axes, ("encode", "decode"), strict=True):
        now = [report["cases"][n][op]["median_us"] for n in names]
        if base:
            was = [base[n][op]["median_us"] if n in base else 0.0 for n in names]
            ax.bar(x - 0.2, was, 0.4, label="before")
            ax.bar(x + 0.2, now, 0.4, label="after")
            ax.legend()
        else:
            ax.bar(x, now, 0.6)
        ax.set_xticks(x, names, rotation=20)
        ax.set_ylabel("CPU time per frame [us]")
        ax.set_title(op)
        ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/codec"))
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--stream", type=Path, default=None, help="recorded stream (.npz)")
    p.add_argument("--baseline", type=Path, default=None, help="an earlier codec.json")
    a = p.parse_args()
    report = run(a.out, a.rounds, stream_file=a.stream, baseline=a.baseline)
    print(table(report))


if __name__ == "__main__":
    main()
