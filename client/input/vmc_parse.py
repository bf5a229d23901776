"""Reading a VMC datagram: OSC messages and bundles, the transforms of a frame in one array.

A VMC frame is some 26 messages, nearly all ``/VMC/Ext/Bone/Pos`` with the type tags
``,sfffffff``. python-osc's parser (`OscPacket`) builds an object and a Python float per
argument: 0.65 ms a frame on an idle core, 1.4 to 2.7 ms on the busy 2-core machine,
where it competes for the GIL with the client's loop. Here the transform messages
(``Bone/Pos`` and ``Root/Pos`` with only float arguments, the form every sender uses) are
cut out of the datagram by offset and their floats read in one `np.frombuffer`; any other
message (``/VMC/Ext/T``, ``OK``, blend shapes, a transform sent with other types) goes to
python-osc's `OscMessage`, so the library still decides what valid OSC is for those.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from pythonosc.osc_message import OscMessage

Array = npt.NDArray[np.float64]

ROOT_POS = "/VMC/Ext/Root/Pos"
BONE_POS = "/VMC/Ext/Bone/Pos"

_BUNDLE = b"#bundle\0"
# type tags of the transforms read here: name, position and quaternion (7 floats), and
# for Root/Pos v2.1 a scale and offset after them (6 floats, ignored)
_TRANSFORM_TAGS = {b",s" + b"f" * 7: 7, b",s" + b"f" * 13: 13}
_TRANSFORMS = (ROOT_POS.encode(), BONE_POS.encode())


class OscError(ValueError):
    """A datagram or bundle element that is not OSC."""


class Datagram:
    """The messages of one datagram in order, and the raw floats of its fast-read transforms.

    messages: (address, params, fast); a transform read by offset (fast) has params
        (name, row, nargs): its 7 floats (Unity px py pz qx qy qz qw) are row `row` of
        `transforms`, nargs the count of arguments it had (8 or 14); any other message
        has python-osc's params;
    malformed: elements of a bundle that were not OSC (the rest of the bundle is kept).
    """

    __slots__ = ("_chunks", "malformed", "messages")

    def __init__(self) -> None:
        self.messages: list[tuple[str, tuple[Any, ...], bool]] = []
        self.malformed = 0
        self._chunks: list[bytes] = []

    @property
    def transforms(self) -> Array:
        """(n, 7) the fast-read transforms' floats, as float64."""
        raw = np.frombuffer(b"".join(self._chunks), dtype=">f4")
        out: Array = raw.reshape(-1, 7).astype(np.float64)
        return out


def _string_end(data: bytes, start: int, end: int) -> tuple[bytes, int]:
    """The OSC string at start and the offset after its padding (a multiple of 4)."""
    stop = data.find(b"\0", start, end)
    if stop < 0:
        raise OscError("unterminated OSC string")
    return data[start:stop], start + ((stop - start) // 4 + 1) * 4


def _element(data: bytes, start: int, end: int, out: Datagram) -> None:
    if data.startswith(_BUNDLE, start):
        i = start + 16  # "#bundle\0" and the 8-byte time tag
        while i < end:
            if i + 4 > end:
                raise OscError("truncated bundle")
            size = int.from_bytes(data[i : i + 4], "big", signed=True)
            i += 4
            if size <= 0 or size % 4 or i + size > end:
                raise OscError(f"bundle element of {size} bytes")
            try:
                _element(data, i, i + size, out)
            except OscError:
                out.malformed += 1
            i += size
        return
    address, i = _string_end(data, start, end)
    if address in _TRANSFORMS and i < end:
        tags, j = _string_end(data, i, end)
        n = _TRANSFORM_TAGS.get(tags)
        if n is not None:
            name, k = _string_end(data, j, end)
            if k + 4 * n == end:
                try:
                    text = name.decode()
                except UnicodeDecodeError:
                    raise OscError("bone name is not UTF-8") from None
                out.messages.append((address.decode(), (text, len(out._chunks), n + 1), True))
                out._chunks.append(data[k : k + 28])
                return
    try:
        message = OscMessage(data[start:end])
    except Exception as e:  # python-osc raises ParseError, or worse on odd bytes
        raise OscError(str(e)) from None
    out.messages.append((message.address, tuple(message.params), False))


def parse_datagram(data: bytes) -> Datagram:
    """The messages of a datagram (a message or a bundle, nested or not).

    Raises:
        OscError: the datagram as a whole is not OSC (elements of a bundle that are not
            are counted in `Datagram.malformed` instead).
    """
    if not data.startswith((b"/", _BUNDLE)) or len(data) % 4:
        raise OscError("not an OSC message or bundle")
    out = Datagram()
    _element(data, 0, len(data), out)
    return out
