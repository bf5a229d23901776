"""`pliant server`: the room server (FastAPI under uvicorn)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("server", help="run the room server")
    p.add_argument("--host", default=None, help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default 8000)")
    p.add_argument(
        "--health-port",
        type=int,
        default=None,
        help="also answer GET /healthz from a thread of its own on this port (off by default)",
    )
    p.add_argument("--config", type=Path, default=None, help="JSON file of ServerConfig settings")
    p.add_argument("--log-level", default="info")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pliant.server.app import create_app, uvicorn_server
    from pliant.server.config import ServerConfig

    cfg = ServerConfig.load(
        args.config, host=args.host, port=args.port, health_port=args.health_port
    )
    app = create_app(cfg)
    rooms = ", ".join(n for n, _ in cfg.rooms)
    print(f"pliant server on http://{cfg.host}:{cfg.port}/  (rooms: {rooms})")
    if cfg.health_port is not None:
        print(f"health on http://{cfg.host}:{cfg.health_port}/healthz")
    uvicorn_server(app, cfg.host, cfg.port, log_level=args.log_level).run()
    return 0
