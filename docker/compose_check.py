"""What `make compose-test` checks of a running compose deployment, over its HTTP API.

    python3 docker/compose_check.py --url http://127.0.0.1:8000 --players 4

- /healthz answers 200;
- /metrics is Prometheus text with the room `demo`;
- GET /rooms/demo lists the players, every one connected and its motion arriving (the
  room has records to play for it), and they move: the room's tick advances and the
  bytes it received from them grow between two reads.

    python3 docker/compose_check.py --url http://127.0.0.1:8000 --prometheus http://127.0.0.1:9090

- Prometheus (the `monitoring` profile) scrapes the server: its /api/v1/targets shows
  the server's /metrics up, and a query finds the room's metrics.

    docker events --since S --until U --filter type=container --format '{{json .}}' \
        | python3 docker/compose_check.py --stop-times

- prints how long each container took to stop: SIGTERM sent to exited, and to removed.

Standard library only: it runs on the host, outside the project's virtual environment.
Exits 1 with what was wrong.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from typing import Any


def get(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode(errors="replace")


def metric(text: str, name: str, room: str) -> float:
    m = re.search(rf'^{name}\{{room="{room}"\}} (\S+)$', text, re.M)
    if m is None:
        raise SystemExit(f"compose-check: no {name} for room {room!r} in /metrics")
    return float(m.group(1))


def check_prometheus(prometheus: str, server: str, room: str, timeout: float) -> None:
    """Until Prometheus's targets show the server's /metrics up (scraped without error),
    then its room metrics queried back from Prometheus."""
    want = server.rstrip("/") + "/metrics"
    deadline = time.monotonic() + timeout
    seen: Any = None
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ValueError):  # not listening yet
            status, body = get(prometheus + "/api/v1/targets")
            if status == 200:
                seen = json.loads(body)["data"]["activeTargets"]
                up = [t for t in seen if t["scrapeUrl"] == want and t["health"] == "up"]
                if up:
                    job, last = up[0]["labels"]["job"], up[0]["lastScrape"]
                    print(f"compose-check: Prometheus scrapes {want}: up (job {job}, at {last})")
                    break
        time.sleep(0.5)  # the first scrape comes within one scrape_interval (5 s)
    else:
        raise SystemExit(
            f"compose-check: Prometheus did not show {want} up within {timeout} s; "
            f"its targets: {json.dumps(seen)}"
        )
    q = urllib.parse.quote(f'pliant_players{{room="{room}"}}')
    status, body = get(f"{prometheus}/api/v1/query?query={q}")
    result = json.loads(body)["data"]["result"] if status == 200 else []
    if not result:
        raise SystemExit(f"compose-check: Prometheus has no pliant_players for {room!r}: {body}")
    print(f"compose-check: Prometheus: pliant_players{{room={room!r}}} = {result[0]['value'][1]}")


def stop_times(lines: list[str]) -> None:
    """Per container, from Docker's events of `docker compose down`: the seconds from the
    first kill (SIGTERM) to `die` (exited, with its code) and to `destroy` (removed)."""
    ev: dict[str, dict[str, Any]] = {}
    for line in lines:
        e = json.loads(line)
        name = e["Actor"]["Attributes"].get("name", e["id"][:12])
        c = ev.setdefault(name, {})
        t = e["timeNano"] / 1e9
        action = e["Action"].split(":")[0]
        if action not in c:  # the first of each
            c[action] = t
        if action == "die":
            c["exit"] = e["Actor"]["Attributes"].get("exitCode")
        if action == "kill":
            c.setdefault("signals", []).append(e["Actor"]["Attributes"].get("signal"))
    if not ev:
        raise SystemExit("compose-check: no container events from `docker compose down`")
    t0 = min(min(v for k, v in c.items() if isinstance(v, float)) for c in ev.values())
    for name, c in sorted(ev.items(), key=lambda kv: kv[1].get("kill", t0)):
        start = c.get("kill", t0)

        def at(action: str, start: float = start, c: dict[str, Any] = c) -> str:
            return f"{c[action] - start:5.2f} s" if action in c else "    -  "

        print(
            f"compose-check: {name}: SIGTERM at {start - t0:5.2f} s (signals {c.get('signals')}), "
            f"exited {at('die')} later (code {c.get('exit')}), removed {at('destroy')} later"
        )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url")
    ap.add_argument("--room", default="demo")
    ap.add_argument("--players", type=int)
    ap.add_argument("--prometheus", help="check that this Prometheus scrapes --url")
    ap.add_argument("--stop-times", action="store_true", help="Docker events on stdin")
    ap.add_argument("--timeout", type=float, default=240.0, help="seconds for the joins")
    a = ap.parse_args()
    if a.stop_times:
        stop_times(sys.stdin.read().splitlines())
        return 0
    if a.url is None:
        ap.error("--url is needed")
    if a.prometheus:
        check_prometheus(a.prometheus, a.url, a.room, a.timeout)
        return 0
    if a.players is None:
        ap.error("--players is needed")

    status, body = get(a.url + "/healthz")
    if status != 200:
        raise SystemExit(f"compose-check: /healthz answered {status}: {body}")
    print(f"compose-check: /healthz {status} {body}")

    deadline = time.monotonic() + a.timeout
    info: dict[str, Any] = {}
    while time.monotonic() < deadline:
        status, body = get(f"{a.url}/rooms/{a.room}")
        info = json.loads(body) if status == 200 else {}
        players = info.get("players", [])
        # connected, and the room has their motion (playout None: no record came yet)
        playing = [p for p in players if p["connected"] and p["playout"] is not None]
        if len(playing) >= a.players:
            break
        time.sleep(0.5)  # the bots join one after another, each building its avatar
    else:
        raise SystemExit(
            f"compose-check: {a.players} players playing in {a.room!r} expected within "
            f"{a.timeout} s; the room says {json.dumps(info.get('players'))}"
        )
    names = [(p["name"], p["playout"]) for p in playing]
    print(f"compose-check: {len(playing)} players in {a.room!r} (name, playout): {names}")

    status, text = get(a.url + "/metrics")
    if status != 200 or "# TYPE pliant_players gauge" not in text:
        raise SystemExit(f"compose-check: /metrics answered {status}: {text[:300]}")
    got = metric(text, "pliant_players", a.room)
    if got < a.players:  # more: an avatar waiting for its owner to resume counts too
        raise SystemExit(f"compose-check: pliant_players {got}, expected {a.players}")
    rx0, tick0 = metric(text, "pliant_bytes_received_total", a.room), info["tick"]
    time.sleep(2.0)  # the motion over two seconds: the figures must have grown
    text = get(a.url + "/metrics")[1]
    info = json.loads(get(f"{a.url}/rooms/{a.room}")[1])
    rx1, tick1 = metric(text, "pliant_bytes_received_total", a.room), info["tick"]
    # a bot that timed out joining on a busy machine joins again: its new avatar may
    # have no record yet, so count the ones with motion
    moving = [p for p in info["players"] if p["connected"] and p["playout"] is not None]
    still = [p["name"] for p in info["players"] if p not in moving]
    if rx1 <= rx0 or tick1 <= tick0 or len(moving) < a.players:
        raise SystemExit(
            f"compose-check: the players do not move: bytes in {rx0} -> {rx1}, "
            f"tick {tick0} -> {tick1}, without motion {still}"
        )
    print(
        f"compose-check: /metrics pliant_players {got:.0f}; in 2 s the room took "
        f"{(rx1 - rx0) / 2 / 1000:.1f} kB/s from the players and ran {tick1 - tick0} ticks "
        f"(real-time factor {info['realtime_factor']:.2f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
