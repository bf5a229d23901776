"""Run inside a network namespace by tests/integration/test_netns.py (`ip netns exec`):

    python netns_driver.py bot URL NAME OUT.json STREAM.npz  # a bot replaying STREAM
    python netns_driver.py poll URL ROOM OUT.json  # /rooms/ROOM and /metrics, 50 Hz

Each writes OUT.json.joined once it plays (the bot: welcomed), OUT.json.progress (what
it has seen so far, replaced atomically every 0.1 s, for the test to wait on) and
OUT.json after the file OUT.json.stop appears. Times are CLOCK_MONOTONIC, which every
namespace shares.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from pliant.bench.scrape import Scrape
from pliant.client.replay import ReplayBot, UpstreamStream


def _marker(out: Path, what: str) -> Path:
    return out.with_name(out.name + what)


def _progress(out: Path, state: dict[str, Any]) -> None:
    tmp = _marker(out, ".progress.tmp")
    tmp.write_text(json.dumps(state))
    tmp.replace(_marker(out, ".progress"))


STALL_S = 0.05  # [s] a wake-up this late means the process was not running


async def _watch(stalls: list[list[float]]) -> None:
    """Record when this process's event loop did not run (a loaded machine descheduled
    it): [from, to] of each wake-up STALL_S late or more, on the monotonic clock."""
    period = 0.01
    before = time.monotonic()
    while True:
        await asyncio.sleep(period)
        now = time.monotonic()
        if now - before - period >= STALL_S:
            stalls.append([before + period, now])
        before = now


async def bot(url: str, name: str, out: Path, stream: Path) -> None:
    b = ReplayBot(url, UpstreamStream.load(stream), name)
    stalls: list[list[float]] = []
    watch = asyncio.create_task(_watch(stalls))
    task = asyncio.create_task(b.run(3600.0))
    while b.stats.joined_at is None and not task.done():
        await asyncio.sleep(0.02)
    _marker(out, ".joined").write_text(str(b.stats.player_id))
    while not _marker(out, ".stop").exists() and not task.done():
        st = b.stats
        last = st.snapshot_times[-1] if st.snapshot_times else None
        _progress(
            out,
            {
                "snapshots": st.snapshots,
                "last_snapshot": last,
                "fidelity": len(st.fidelity),
                "joined_at": st.joined_at,
            },
        )
        await asyncio.sleep(0.1)
    b.stop()
    st = await task
    watch.cancel()
    out.write_text(
        json.dumps(
            {
                "player_id": st.player_id,
                "joined_at": st.joined_at,
                "stream_s": b.stream.length * b.stream.timestep,
                "reconnects": st.reconnects,
                "errors": st.errors,
                "snapshot_times": st.snapshot_times,
                "fidelity": st.fidelity,
                "nonfinite": st.nonfinite,
                "stalls": stalls,
            }
        )
    )


def _reasons(metrics: str) -> dict[str, float]:
    """Resets by reason, from /metrics' pliant_avatar_resets_by_reason_total."""
    out: dict[str, float] = {}
    for line in metrics.splitlines():
        if line.startswith("pliant_avatar_resets_by_reason_total{"):
            labels, value = line.rsplit(" ", 1)
            out[labels.split('reason="', 1)[1].split('"', 1)[0]] = float(value)
    return out


async def poll(url: str, room: str, out: Path) -> None:
    samples: list[dict[str, Any]] = []
    async with httpx.AsyncClient(base_url=url, timeout=5.0) as c:
        while not _marker(out, ".stop").exists():
            try:
                info = (await c.get(f"/rooms/{room}")).json()
                text = (await c.get("/metrics")).text
                m = Scrape.of(time.monotonic(), text, room)
                samples.append(
                    {
                        "t": time.monotonic(),
                        "players": {p["name"]: p["playout"] for p in info["players"]},
                        "rtf": info["realtime_factor"],
                        "resets": m.resets,
                        "reasons": _reasons(text),
                    }
                )
                if len(samples) == 1:
                    _marker(out, ".joined").write_text("")
                if len(samples) % 5 == 1:
                    _progress(out, {"samples": len(samples), "last": samples[-1]})
            except (httpx.HTTPError, KeyError, ValueError):
                pass
            await asyncio.sleep(0.02)
    out.write_text(json.dumps(samples))


if __name__ == "__main__":
    mode, url, who, path = sys.argv[1:5]
    if mode == "bot":
        asyncio.run(bot(url, who, Path(path), Path(sys.argv[5])))
    else:
        asyncio.run(poll(url, who, Path(path)))
