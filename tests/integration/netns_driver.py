"""Run inside a network namespace by tests/integration/test_netns.py (`ip netns exec`):

    python netns_driver.py bot URL NAME OUT.json   # a replaying bot
    python netns_driver.py poll URL ROOM OUT.json  # /rooms/ROOM and /metrics, 50 Hz

Each writes OUT.json.joined once it plays (the bot: welcomed) and OUT.json after the
file OUT.json.stop appears. Times are CLOCK_MONOTONIC, which every namespace shares.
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
from pliant.client.replay import ReplayBot, record_stream


def _marker(out: Path, what: str) -> Path:
    return out.with_name(out.name + what)


async def bot(url: str, name: str, out: Path) -> None:
    b = ReplayBot(url, record_stream("clip:punch"), name)
    task = asyncio.create_task(b.run(3600.0))
    while b.stats.joined_at is None and not task.done():
        await asyncio.sleep(0.02)
    _marker(out, ".joined").write_text(str(b.stats.player_id))
    while not _marker(out, ".stop").exists() and not task.done():
        await asyncio.sleep(0.05)
    b.stop()
    st = await task
    out.write_text(
        json.dumps(
            {
                "player_id": st.player_id,
                "reconnects": st.reconnects,
                "errors": st.errors,
                "snapshot_times": st.snapshot_times,
                "fidelity": st.fidelity,
                "nonfinite": st.nonfinite,
            }
        )
    )


async def poll(url: str, room: str, out: Path) -> None:
    samples: list[dict[str, Any]] = []
    async with httpx.AsyncClient(base_url=url, timeout=5.0) as c:
        while not _marker(out, ".stop").exists():
            try:
                info = (await c.get(f"/rooms/{room}")).json()
                m = Scrape.of(time.monotonic(), (await c.get("/metrics")).text, room)
                samples.append(
                    {
                        "t": time.monotonic(),
                        "players": {p["name"]: p["playout"] for p in info["players"]},
                        "rtf": info["realtime_factor"],
                        "resets": m.resets,
                    }
                )
                if len(samples) == 1:
                    _marker(out, ".joined").write_text("")
            except (httpx.HTTPError, KeyError, ValueError):
                pass
            await asyncio.sleep(0.02)
    out.write_text(json.dumps(samples))


if __name__ == "__main__":
    mode, url, who, path = sys.argv[1:5]
    if mode == "bot":
        asyncio.run(bot(url, who, Path(path)))
    else:
        asyncio.run(poll(url, who, Path(path)))
