"""docs/protocol.md's examples against a real server: the avatar description it shows is
the default one and joins, and the joint and body order it states is what comes back."""

from __future__ import annotations

import json
import re
from pathlib import Path

import msgpack
import numpy as np

from pliant.shared.avatar import AvatarDescription
from pliant.shared.protocol import Refuse, Snapshot, Welcome, encode

DOC = Path(__file__).parents[2] / "docs" / "protocol.md"


def doc_avatar() -> dict:
    text = DOC.read_text()
    section = text[text.index("#### The avatar description") :]
    block = re.search(r"```json\n(.*?)```", section, re.S)
    assert block, "docs/protocol.md shows no avatar description"
    return dict(json.loads(block.group(1)))


def test_the_documented_avatar_is_the_default_one() -> None:
    assert doc_avatar() == AvatarDescription().to_dict()


def test_the_documented_avatar_joins_and_comes_back_as_documented(
    server, http, new_room, hello, wire
) -> None:
    new_room("documented")
    description = doc_avatar()
    bones = [b["name"] for b in description["bones"]]

    async def scenario() -> tuple[Welcome, Snapshot, dict]:
        frame = msgpack.unpackb(encode(hello("ada", avatar=description)))
        del frame["method"]  # it has a default
        peer = await wire.Peer.open(server.ws_url("documented"))
        await peer.send(msgpack.packb(frame))
        welcome = await peer.next(Welcome, Refuse, timeout=10.0)
        assert isinstance(welcome, Welcome), welcome
        snap = await peer.next(Snapshot)
        geometry = http.get("/rooms/documented/geometry").json()
        await peer.leave()
        return welcome, snap, geometry

    welcome, snap, geometry = wire.run(scenario())
    names = list(welcome.joint_names)
    assert names[:6] == ["hips_tx", "hips_ty", "hips_tz", "hips_rz", "hips_ry", "hips_rx"]
    owners = [n.rsplit("_", 1)[0] for n in names[6:]]
    assert owners == sorted(owners, key=bones.index)  # each bone's hinges, in bone order
    [mine] = [b for b in snap.bodies if b.player_id == welcome.player_id]
    assert mine.positions.shape == (len(bones), 3)
    drawn = geometry["avatars"][str(welcome.player_id)]
    assert [b["name"] for b in drawn["bodies"]] == bones  # snapshot order is bone order
    hips = description["bones"][0]["offset"]
    assert abs(mine.positions[0, 2] - hips[2]) < 0.05  # body 0 is the hips, at T pose height
    assert np.all(np.isfinite(mine.quaternions))
