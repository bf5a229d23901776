"""`pliant client`: the desktop performer client."""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("client", help="perform in a room from a motion source")
    p.add_argument("--server", default="ws://127.0.0.1:8000", help="ws://HOST:PORT")
    p.add_argument("--room", default="demo")
    p.add_argument("--name", default="performer")
    p.add_argument(
        "--input",
        default="clip:punch",
        help="clip:NAME | file:PATH.bvh|.txt | vmc:PORT | scripted:NAME | threepoint:NAME",
    )
    p.add_argument("--speed", type=float, default=1.0, help="playback speed of a file or clip")
    p.add_argument("--no-loop", action="store_true", help="play a file once")
    p.add_argument("--method", default="PLIANT")
    p.add_argument("--mode", default="full", choices=["full", "thin"])
    p.add_argument(
        "--k-stiff",
        default="pad",
        help="'pad' (HID gamepad trigger, else keyboard 1-9), 'keys', or a number in [1, 9]",
    )
    p.add_argument("--list-devices", action="store_true", help="list HID devices and exit")
    p.add_argument(
        "--vmc-out", default=None, help="HOST:PORT: send the generated pose out over VMC"
    )
    p.add_argument("--viewer", action="store_true", help="watch the room in a MuJoCo viewer window")
    p.add_argument("--token", default=None)
    p.add_argument("--avatar", default=None, help="a VRM file (0.x or 1.0) to be, uploaded once")
    p.add_argument("--mass", default=None, help="with --avatar: kg, or 'height' (50 kg x h^3)")
    p.add_argument("--seconds", type=float, default=math.inf)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pliant.client.input.gamepad import GamepadManager
    from pliant.client.input.gamepad_hid import GamepadUnavailable
    from pliant.client.input.stiffness import FixedStiffness, KeyboardStiffness
    from pliant.client.keys import read_keys
    from pliant.client.player import Player, PlayerOptions
    from pliant.client.sources import make_source
    from pliant.shared.avatar import build_avatar
    from pliant.shared.config import KStiff, Method

    if args.list_devices:
        try:
            pads = GamepadManager()
            devices = pads.list_devices()
        except GamepadUnavailable as e:
            print(e)
            return 1
        for d in devices:
            print(d)
        if not devices:
            print("no HID devices found")
        return 0
    description = None
    if args.avatar is not None:
        from pliant.cli.avatar import mass_arg
        from pliant.client.vrm_upload import UploadAuth, vrm_avatar

        auth = UploadAuth(os.environ.get("PLIANT_ADMIN_KEY"), args.room, args.name, args.token)
        description = vrm_avatar(args.avatar, args.server, mass_arg(args.mass), auth)
    avatar = build_avatar(description)
    source = make_source(args.input, avatar, speed=args.speed, loop=not args.no_loop)
    stiffness: Any
    if args.k_stiff in ("pad", "keys"):
        pad: GamepadManager | None = None
        if args.k_stiff == "pad":
            try:
                pad = GamepadManager()
                pad.poll()
                print(f"stiffness: {pad.status}")
            except GamepadUnavailable as e:
                print(f"stiffness: {e}; k_stiff stays 1", file=sys.stderr)
                pad = None
        if pad is not None and pad.device is not None:
            stiffness = pad
        else:
            keys = KeyboardStiffness()
            read_keys(keys)
            print("stiffness: type 1-9 and Enter to set k_stiff (keyboard fallback)")
            stiffness = keys
    else:
        stiffness = FixedStiffness.from_text(args.k_stiff)
    pad_for_rumble = stiffness if isinstance(stiffness, GamepadManager) else None

    def k() -> KStiff:
        if pad_for_rumble is not None:
            pad_for_rumble.poll()
        value: KStiff = stiffness.k_stiff()  # checked by its source
        return value

    def contact(events: list[Any]) -> None:
        if pad_for_rumble is not None:
            force = max(e.force for e in events)
            pad_for_rumble.rumble(min(1.0, force / 200.0), 0.1)

    url = f"{args.server.rstrip('/')}/ws/{args.room}"
    opts = PlayerOptions(
        name=args.name, method=Method.parse(args.method), mode=args.mode, token=args.token
    )
    player = Player(url, source, opts, description=description, stiffness=k, on_contact=contact)
    print(f"joining {url} as {args.name!r} with {args.input}")

    tasks: list[asyncio.Task[None]] = []

    async def main() -> None:
        if args.vmc_out:
            from pliant.client.vmc_out import forward_vmc

            host, _, port = args.vmc_out.rpartition(":")
            tasks.append(asyncio.create_task(forward_vmc(player, host or "127.0.0.1", int(port))))
        if args.viewer:
            if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
                print("--viewer needs a display and none was found", file=sys.stderr)
            else:
                from pliant.client.viewer import watch

                tasks.append(asyncio.create_task(watch(player)))
        stats = await player.run(args.seconds)
        print(
            f"done: {stats.steps} steps, {stats.snapshots} snapshots, {stats.reconnects} reconnects"
        )

    asyncio.run(main())
    return 0
