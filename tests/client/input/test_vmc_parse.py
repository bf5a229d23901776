"""The VMC datagram reader gives what python-osc's own parser gives, message for message."""

from __future__ import annotations

import numpy as np
import pytest
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_packet import OscPacket

from pliant.client.input.vmc_parse import OscError, parse_datagram


def msg(address: str, *args: str | int | float) -> OscMessage:
    b = OscMessageBuilder(address=address)
    for a in args:
        b.add_arg(a)
    return b.build()


def bundle(*contents: object) -> bytes:
    b = OscBundleBuilder(IMMEDIATELY)
    for c in contents:
        b.add_content(c)  # type: ignore[arg-type]
    return b.build().dgram


def as_python_osc_reads(data: bytes) -> list[tuple[str, list[object]]]:
    return [(m.message.address, list(m.message.params)) for m in OscPacket(data).messages]


def as_read_here(data: bytes) -> list[tuple[str, list[object]]]:
    d = parse_datagram(data)
    rows = d.transforms
    out: list[tuple[str, list[object]]] = []
    for address, params, fast in d.messages:
        if fast:
            name, row, nargs = params
            assert nargs in (8, 14)
            out.append((address, [name, *rows[row].tolist()]))
        else:
            out.append((address, list(params)))
    return out


def test_a_vmc_frame_reads_as_python_osc_reads_it() -> None:
    rng = np.random.default_rng(5)

    def floats(n: int) -> list[float]:
        return [float(v) for v in rng.normal(size=n).astype(np.float32)]

    inner = OscBundleBuilder(IMMEDIATELY)
    inner.add_content(msg("/VMC/Ext/Bone/Pos", "Head", *floats(7)))  # type: ignore[arg-type]
    data = bundle(
        msg("/VMC/Ext/Root/Pos", "root", *floats(7)),
        *(msg("/VMC/Ext/Bone/Pos", n, *floats(7)) for n in ("Hips", "Spine", "LeftHand")),
        inner.build(),  # a nested bundle
        msg("/VMC/Ext/Blend/Val", "A", 0.5),
        msg("/VMC/Ext/Bone/Pos", "Neck", 1, 2, 3, 0, 0, 0, 1),  # ints: python-osc reads it
        msg("/VMC/Ext/OK", 1, 3, 0, 1),
        msg("/VMC/Ext/T", 12.5),
    )
    assert as_read_here(data) == as_python_osc_reads(data)  # float32 read exactly both ways
    fast = [m for m in parse_datagram(data).messages if m[2]]
    assert len(fast) == 5  # the root and the four float bones; the int bone went to python-osc


def test_a_v2_1_root_with_scale_and_offset_keeps_its_pose() -> None:
    args = [0.1, 0.9, 0.2, 0.0, 0.7071067690849304, 0.0, 0.7071067690849304]
    data = msg("/VMC/Ext/Root/Pos", "root", *args, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0).dgram
    (address, params, fast), *_ = parse_datagram(data).messages
    assert fast and address == "/VMC/Ext/Root/Pos" and params[2] == 14
    assert parse_datagram(data).transforms[0].tolist() == pytest.approx(args)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"hello world!",
        b"/VMC",
        b"#bundle\0" + bytes(8) + (4096).to_bytes(4, "big") + b"/x\0\0",
    ],
)
def test_what_is_not_osc_is_refused(data: bytes) -> None:
    with pytest.raises(OscError):
        parse_datagram(data)


def test_a_bad_element_in_a_bundle_is_counted_and_the_rest_kept() -> None:
    good = msg("/VMC/Ext/T", 1.0).dgram
    bad = b"/VMC/Ext/Bone/Pos\0\0\0,sfffffff\0\0\0Hips\0\0\0\0" + bytes(8)  # 2 floats of 7
    data = bundle(msg("/VMC/Ext/OK", 1)) + len(bad).to_bytes(4, "big") + bad
    data += len(good).to_bytes(4, "big") + good
    d = parse_datagram(data)
    assert d.malformed == 1
    assert [a for a, _, _ in d.messages] == ["/VMC/Ext/OK", "/VMC/Ext/T"]
