"""permessage-deflate is declined (docs/protocol.md, section 1): the arrays are entropy-coded
already, and deflating every frame for every connection cost the server's loop CPU for a
few per cent of bytes (`pliant bench codec`)."""

from __future__ import annotations

from typing import Any

from websockets.asyncio.client import connect

from pliant.client.net import Link


def test_a_client_offering_deflate_gets_plain_frames(server, new_room, wire) -> None:
    new_room("deflate")

    async def scenario() -> list[Any]:
        async with connect(server.ws_url("deflate"), compression="deflate") as ws:
            return list(ws.protocol.extensions)

    assert wire.run(scenario()) == []


def test_the_python_client_does_not_offer_deflate(server, new_room, hello, wire) -> None:
    new_room("deflate-link")

    async def scenario() -> tuple[str | None, list[Any]]:
        link = Link(server.ws_url("deflate-link"), lambda: 0.0)
        try:
            await link.connect(hello("zed"), timeout=10.0)
            assert link.ws is not None
            return link.ws.request.headers.get("Sec-WebSocket-Extensions"), list(
                link.ws.protocol.extensions
            )
        finally:
            await link.close()

    assert wire.run(scenario()) == (None, [])
