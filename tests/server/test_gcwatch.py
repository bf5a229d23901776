"""The garbage collector as the physics threads see it: every collection timed."""

from __future__ import annotations

import gc
from collections.abc import Iterator

import pytest

from pliant.server.gcwatch import GcPauses


@pytest.fixture
def pauses() -> Iterator[GcPauses]:
    p = GcPauses()
    p.install()
    yield p
    p.uninstall()


def test_every_collection_is_timed(pauses: GcPauses) -> None:
    before = pauses.seconds.n
    gc.collect()
    assert pauses.seconds.n == before + 1
    assert pauses.longest_s > 0.0
    assert pauses.seconds.total >= pauses.longest_s


def test_a_collection_takes_what_the_clock_says() -> None:
    times = iter([10.0, 10.003])
    p = GcPauses(clock=lambda: next(times))
    p("start", {"generation": 2})
    p("stop", {"generation": 2, "collected": 0, "uncollectable": 0})
    assert p.seconds.n == 1 and p.longest_s == pytest.approx(0.003)
    assert p.seconds.quantile(1.0) == 0.004  # its bucket


def test_installing_twice_times_each_collection_once(pauses: GcPauses) -> None:
    pauses.install()
    before = pauses.seconds.n
    gc.collect()
    assert pauses.seconds.n == before + 1
    pauses.uninstall()
    gc.collect()
    assert pauses.seconds.n == before + 1  # no longer called
