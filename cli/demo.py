"""`pliant demo`: a server with a demo room and two simulated players doing the paper's scenes.

The two bots run in a child process (`pliant bot`), as they would on other
machines; the server runs here. Open the printed URL to watch.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from typing import Any

BOTS_GRACE_S = 10.0
"""[s] the bots get to leave after the server stops, before they are killed."""


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="server + demo room + two bots playing hit, slap, stroke, hug")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--seconds", type=float, default=math.inf, help="stop after this long")
    p.add_argument("--out", default=None, help="(unused; accepted for `make demo OUT=...`)")
    p.add_argument(
        "--avatar",
        nargs="*",
        default=None,
        help="VRM files for the bots (default: the two in ../shared/avatars if there; none: "
        "the mannequin)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from pliant.client.scenarios import scenario
    from pliant.server.app import RoomSpec, create_app, uvicorn_config
    from pliant.server.config import ServerConfig
    from pliant.shared.avatar import build_avatar

    sc = scenario("paper-loop", build_avatar())
    cfg = ServerConfig(host=args.host, port=args.port, rooms=())
    app = create_app(cfg)
    server = uvicorn.Server(uvicorn_config(app, args.host, args.port))

    async def make_room() -> None:
        spawns = [(p.x, p.y, p.yaw) for p in sc.spawns]
        await app.state.server.create_room(RoomSpec(name="demo", scene="paper", spawns=spawns))

    children: list[subprocess.Popen[bytes]] = []
    stopping = threading.Event()

    def bots() -> None:
        while not server.started:
            time.sleep(0.05)
        time.sleep(0.5)
        url = f"ws://{args.host}:{args.port}"
        cmd = [
            sys.executable,
            "-m",
            "pliant.cli.main",
            "bot",
            "--server",
            url,
            "--room",
            "demo",
            "--count",
            "2",
            "--motion",
            "paper-loop",
        ]
        if math.isfinite(args.seconds):
            cmd += ["--seconds", str(args.seconds)]
        if args.avatar is None:
            from pliant.bench.avatars import DEFAULT_FILES

            args.avatar = [str(f) for f in DEFAULT_FILES if f.is_file()]
        if args.avatar:
            cmd += ["--avatar", *args.avatar]
        if stopping.is_set():
            return
        proc = subprocess.Popen(cmd, env=os.environ.copy())
        children.append(proc)
        print(f"\nPliant demo: open http://{args.host}:{args.port}/?room=demo  (Ctrl-C stops)")
        print(
            "two bots loop the paper's hit, slap, stroke and hug; "
            "REST at /docs, metrics at /metrics"
        )
        proc.wait()
        server.should_exit = True

    orig_startup = server.startup

    async def startup(sockets: Any = None) -> None:
        await orig_startup(sockets)
        await make_room()

    server.startup = startup  # type: ignore[method-assign]
    threading.Thread(target=bots, daemon=True).start()
    try:
        server.run()
    finally:  # however the server stopped (a signal to this process alone, too)
        stopping.set()
        for proc in children:
            _stop(proc)
    return 0


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM (the bots leave with Bye), then SIGKILL if they linger."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(BOTS_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
