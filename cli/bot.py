"""`pliant bot`: N headless simulated players."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import os
import signal
import threading
from typing import Any

#: Seconds the bots have, after SIGTERM, to leave by themselves before they are ended
#: (and the process 1 s later at most: below Docker's and Kubernetes' grace periods).
STOP_GRACE_S = 1.0


def register(sub: Any) -> None:
    p = sub.add_parser("bot", help="run simulated players against a server")
    p.add_argument("--server", default="ws://127.0.0.1:8000", help="ws://HOST:PORT")
    p.add_argument("--room", default="demo")
    p.add_argument("--count", type=int, default=1)
    p.add_argument(
        "--motion",
        default="punch",
        help="a clip (punch, walk, dance, run), a scene "
        "(paper-loop, hit, slap, stroke, hug, ...: bots alternate actor/other) or an input spec",
    )
    p.add_argument("--method", default="PLIANT", help="PLIANT, PD-WEAK, PD-STRONG or ONEWAY")
    p.add_argument("--mode", default="full", choices=["full", "thin"])
    p.add_argument(
        "--avatar",
        nargs="*",
        default=(),
        help="VRM files: bot i is the (i mod n)-th (uploaded once)",
    )
    p.add_argument("--seconds", type=float, default=math.inf)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pliant.client.bot import make_bots, run_bots
    from pliant.shared.config import Method
    from pliant.shared.errors import ConfigError
    from pliant.shared.protocol import Bye

    if not 1 <= args.count <= 64:
        raise ConfigError(f"--count {args.count} is out of range [1, 64]")
    url = f"{args.server.rstrip('/')}/ws/{args.room}"
    from pliant.client.vrm_upload import UploadAuth, vrm_avatar

    auth = UploadAuth(admin_key=os.environ.get("PLIANT_ADMIN_KEY"))  # for a keyed server
    descs = [vrm_avatar(f, args.server, auth=auth) for f in args.avatar]
    bots = make_bots(
        url,
        args.motion,
        args.count,
        method=Method.parse(args.method),
        mode=args.mode,
        descriptions=descs,
    )
    print(f"{args.count} bot(s) playing {args.motion!r} in {url}")

    async def main() -> list[Any]:
        byes: list[asyncio.Task[None]] = []
        loop = asyncio.get_running_loop()
        playing = asyncio.ensure_future(run_bots(bots, args.seconds, stagger_s=0.3))

        async def leave(b: Any) -> None:
            # Bye first, then stop at once: the server's answer to the Bye (it closes the
            # connection) cannot come in between, so the bot does not join again; a bot
            # stopped first would close its connection before the Bye went out.
            link = b.link
            with contextlib.suppress(Exception):  # a connection closing meanwhile
                await link.send(Bye("terminated"))
            b.stop()
            # The closing handshake: once the server's close frame is back, it has read
            # the Bye (the frames arrive in order), and this bot has nothing to wait for.
            with contextlib.suppress(Exception):
                await link.close()

        async def leave_all(leaving: list[Any]) -> None:
            await asyncio.gather(*(leave(b) for b in leaving), return_exceptions=True)
            playing.cancel()  # every Bye was read: end now, not when the bots' loops see it

        def terminate() -> None:  # SIGTERM (docker stop): every bot leaves with Bye
            leaving = [b for b in bots if b.link is not None and not b.link.closed.is_set()]
            for b in bots:
                if b not in leaving:
                    b.stop()
            byes.append(loop.create_task(leave_all(leaving)))
            # a bot in the middle of a join (or a backoff) does not see the stop, nor does
            # one whose Bye cannot go out: end them
            loop.call_later(STOP_GRACE_S, playing.cancel)

        def on_sigterm(signum: int, frame: Any) -> None:
            # Python runs this between two bytecodes even while a long step holds the
            # event loop (decoding a backlog of snapshots on a busy machine); if the loop
            # cannot let the bots leave in time, the process ends without them. The bots
            # queue no more records from now on (behind those the Bye would wait), and
            # their links yield between frames, so `terminate` runs soon.
            for b in bots:
                b.halted = True
            loop.call_soon_threadsafe(terminate)
            # daemon: a process whose bots left in time exits at once, not when this fires
            fallback = threading.Timer(STOP_GRACE_S + 1.0, os._exit, (0,))
            fallback.daemon = True
            fallback.start()

        signal.signal(signal.SIGTERM, on_sigterm)
        try:
            stats = await playing
        except asyncio.CancelledError:
            stats = [b.stats for b in bots]
        await asyncio.gather(*byes, return_exceptions=True)
        return stats

    stats = asyncio.run(main())
    for b, s in zip(bots, stats, strict=True):
        print(
            f"{b.options.name}: player {b.player_id}, {s.steps} steps, {s.snapshots} snapshots, "
            f"{s.reconnects} reconnects, errors {s.errors[:3]}"
        )
    return 0
