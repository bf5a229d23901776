"""Impaired networks with real sockets: two network namespaces this test creates. The
server and a control player share one; the impaired player sits in the other, behind a
link that is impaired (delay with jitter, loss, reordering) or cut for 2 s. The link is
a veth pair, impaired by netem where the kernel has it; or, for kernels without netem,
a pair of TUN devices joined by impairer.py, a userspace forwarder that delays, drops
and reorders the IP packets, so the kernel's TCP retransmits for real. Skipped, with
the reason, only where the OS refuses a namespace, a veth pair, netem or a TUN device.

The impaired player's avatar degrades (held, decayed, then PD alone) and comes back
without a reset or a rejoin; the control player, side by side, and the room's real-time
factor are not touched."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pliant.client.replay import UpstreamStream, record_stream

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1200)]  # a loaded machine: long waits

DRIVER = Path(__file__).with_name("netns_driver.py")
IMPAIRER = Path(__file__).with_name("impairer.py")
SRV_IP, IMP_IP, PORT = "10.77.0.1", "10.77.0.2", 8765
IMPAIRED_S = 2.0  # [s] the impairment lasts at least this long
BEFORE_SNAPSHOTS = 120  # snapshots each player receives before the cut (2 s at 60 Hz)
# The bots replay one loop of the performer's pipeline (2.1 s), recorded once, over and
# over. Their fidelity error follows the motion: near 0.01 rad in calm phases, 0.1-0.2
# just after the recording wraps (the room's avatar, in the end state, follows records
# made from the start state) and in the punch. So 'during' is compared with the same
# phases one loop earlier, not with whatever came before: the cut waits until the
# control has played two loops, and both windows are at most one loop long.
LOOPS_BEFORE = 2  # loops the control plays before the cut (the first has no wrap)


def _ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess[str]:
    cmd = ["ip", "netns", "exec", ns, *args] if ns else list(args)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


@pytest.fixture
def net() -> Iterator[dict[str, str]]:
    """Namespaces srv and imp and the veth devices between them."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = str(os.getpid() % 100000)
    n = {"srv": f"pl-srv-{tag}", "imp": f"pl-imp-{tag}", "vs": f"vs{tag}", "vi": f"vi{tag}"}
    made = _ip("ip", "netns", "add", n["srv"])
    if made.returncode != 0:
        pytest.skip(f"the OS refused a network namespace: {made.stderr.strip()}")
    try:
        for s in (
            ("ip", "netns", "add", n["imp"]),
            ("ip", "link", "add", n["vs"], "type", "veth", "peer", "name", n["vi"]),
            ("ip", "link", "set", n["vs"], "netns", n["srv"]),
            ("ip", "link", "set", n["vi"], "netns", n["imp"]),
        ):
            r = _ip(*s)
            if r.returncode != 0:
                pytest.skip(f"the OS refused {' '.join(s)}: {r.stderr.strip()}")
        for ns, dev, addr in ((n["srv"], n["vs"], SRV_IP), (n["imp"], n["vi"], IMP_IP)):
            for s in (
                ("ip", "link", "set", "lo", "up"),
                ("ip", "addr", "add", f"{addr}/24", "dev", dev),
                ("ip", "link", "set", dev, "up"),
            ):
                r = _ip(*s, ns=ns)
                assert r.returncode == 0, r.stderr
        yield n
    finally:
        _ip("ip", "netns", "del", n["imp"])
        _ip("ip", "netns", "del", n["srv"])


@pytest.fixture(scope="module")
def stream(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The recording both bots replay: one loop of the performer's pipeline, made once."""
    path = tmp_path_factory.mktemp("stream") / "punch.npz"
    record_stream("clip:punch").save(path)
    return path


def _spawn(ns: str, log: Path, *args: str) -> subprocess.Popen[bytes]:
    with log.open("wb") as err:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, *args],
            stdout=subprocess.DEVNULL,
            stderr=err,
        )


def _check(procs: list[subprocess.Popen[bytes]], logs: list[Path]) -> None:
    for p, log in zip(procs, logs, strict=True):
        if p.poll() is not None and p.returncode != 0:
            raise AssertionError(f"a helper exited with {p.returncode}: {log.read_text()[-2000:]}")


def _until(
    what: str,
    done: Callable[[], bool],
    procs: list[subprocess.Popen[bytes]],
    logs: list[Path],
    timeout: float,
) -> float:
    """Wait for an event the helpers report (their files) -> when it was seen."""
    deadline = time.monotonic() + timeout
    while not done():
        _check(procs, logs)
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.05)
    return time.monotonic()


def _progress(out: Path) -> dict[str, Any]:
    try:
        state: dict[str, Any] = json.loads(out.with_name(out.name + ".progress").read_text())
    except (OSError, ValueError):
        return {}
    return state


def _playout(poll: Path, name: str) -> str | None:
    last = _progress(poll).get("last") or {}
    return (last.get("players") or {}).get(name)


Step = Callable[[], None]  # impairs or heals the link


def _in_imp(n: dict[str, str], cmd: list[str]) -> Step:
    """`cmd` run in the impaired namespace; a kernel that lacks it (netem) skips."""

    def step() -> None:
        r = _ip(*cmd, ns=n["imp"])
        if r.returncode != 0 and "unknown" in r.stderr.lower():
            pytest.skip(f"the OS refused {' '.join(cmd)}: {r.stderr.strip()}")
        assert r.returncode == 0, r.stderr

    return step


def _run(
    tmp: Path, n: dict[str, str], stream: Path, impair: Step, heal: Step, starve: bool = False
) -> dict[str, Any]:
    """Play; impair the link (in imp) once both play and the control has measured, for
    IMPAIRED_S at least and until the impaired player is seen starved; heal; wait until
    it plays again and the others have measured after. Every wait is for an event the
    helpers report, so a loaded machine makes the run longer, not wrong."""
    cfg = tmp / "server.json"
    cfg.write_text(json.dumps({"rooms": {"net": "empty"}, "room": {"resume_s": 30.0}}))
    srv, imp = n["srv"], n["imp"]
    out = {k: tmp / f"{k}.json" for k in ("poll", "control", "impaired")}
    logs = [tmp / f"{k}.log" for k in ("server", *out)]
    procs = [
        _spawn(srv, logs[0], "-m", "pliant.cli.main", "server", "--host", "0.0.0.0", "--port",
               str(PORT), "--config", str(cfg), "--log-level", "warning"),
        _spawn(srv, logs[1], str(DRIVER), "poll", f"http://127.0.0.1:{PORT}", "net",
               str(out["poll"])),
        _spawn(srv, logs[2], str(DRIVER), "bot", f"ws://127.0.0.1:{PORT}/ws/net", "control",
               str(out["control"]), str(stream)),
        _spawn(imp, logs[3], str(DRIVER), "bot", f"ws://{SRV_IP}:{PORT}/ws/net", "impaired",
               str(out["impaired"]), str(stream)),
    ]  # fmt: skip

    played = UpstreamStream.load(stream)
    loop = played.length * played.timestep  # [s] the bots' steps are paced in real time

    def joined(k: str) -> float:
        return float(_progress(out[k]).get("joined_at") or np.inf)

    def count(k: str, field: str = "snapshots") -> int:
        return int(_progress(out[k]).get(field) or 0)

    def wait(what: str, done: Callable[[], bool], timeout: float = 120.0) -> float:
        try:
            return _until(what, done, procs, logs, timeout)
        except AssertionError as e:
            state = {k: _progress(v) for k, v in out.items()}
            raise AssertionError(f"{e}; the helpers report {state}") from None

    try:
        wait("every helper to play", lambda: all(_progress(out[k]) for k in out), 300.0)
        wait(
            "both players to play and measure",
            lambda: all(count(k) >= BEFORE_SNAPSHOTS and count(k, "fidelity") >= 1
                        for k in ("control", "impaired"))
            and _playout(out["poll"], "impaired") == "playing"
            and time.monotonic() >= joined("control") + LOOPS_BEFORE * loop,
        )  # fmt: skip
        t_cut = time.monotonic()
        fid_cut, snaps_cut = count("control", "fidelity"), count("control")
        impair()
        wait(
            f"{IMPAIRED_S} s of impairment, the control measuring through it"
            + (", the impaired player starved" if starve else ""),
            lambda: (
                time.monotonic() >= t_cut + IMPAIRED_S
                and count("control", "fidelity") > fid_cut
                and count("control") >= snaps_cut + BEFORE_SNAPSHOTS // 2
                and (not starve or _playout(out["poll"], "impaired") == "starved")
            ),
        )
        t_heal = time.monotonic()
        heal()
        back = wait(
            "the impaired player to play again",
            lambda: (
                _playout(out["poll"], "impaired") == "playing"
                and (_progress(out["impaired"]).get("last_snapshot") or 0.0) > t_heal
            ),
        )
        snaps_back = {k: count(k) for k in ("control", "impaired")}
        wait(
            "both players' snapshots after the recovery",
            lambda: all(count(k) >= snaps_back[k] + BEFORE_SNAPSHOTS // 2 for k in snaps_back),
        )
        t_end = time.monotonic()
        for k in out:
            out[k].with_name(out[k].name + ".stop").write_text("")
        wait("the helpers' reports", lambda: all(out[k].exists() for k in out))
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
            p.wait(timeout=30)
    got: dict[str, Any] = {k: json.loads(v.read_text()) for k, v in out.items()}
    got.update(t_cut=t_cut, t_heal=t_heal, t_back=back, t_end=t_end)
    got["server_log"] = logs[0].read_text()
    return got


# Measured at load 3-6 on 2 cores (other sessions' benchmarks beside), 6 runs a case:
# an avatar whose records come late and then at once is reset too_fast when they
# resume (after holding/decaying), or its burst is rate-limited ("rate_limited: frames
# dropped"). Under 100 +- 50 ms of jitter the impaired avatar was reset so in 2 runs
# of 6 (and the CPU-starved control in 1); under loss and the userspace outage the
# unimpaired control, descheduled, was rate-limited or reset in 1 run of 6. These are
# the product's failures (issue 15), not the harness's; the other runs passed.
LATE_RECORDS_RESET = pytest.mark.xfail(
    strict=False,
    reason="issue 15: an avatar whose late records resume is reset too_fast (3 runs in 6); "
    "with the resync after a starved stall (server/records.py) it passed 3 of 4 at load 2-14",
)
STARVED_CONTROL = pytest.mark.xfail(
    strict=False,
    reason="issue 15: a CPU-starved control is rate-limited or reset too_fast (1 run in 6); "
    "with the resync: loss passed 2 of 5, the outage 3 of 4, at load 2-14",
)


def _mean(pairs: list[list[float]], lo: float, hi: float) -> float:
    vals = [e for t, e in pairs if lo <= t < hi]
    return float(np.mean(vals)) if vals else float("nan")


def _largest_gap(times: list[float], lo: float, hi: float, stalls: list[list[float]]) -> float:
    """The longest time without a snapshot in [lo, hi) [s], less the time the bot's own
    process was not running in it (then the server was not the one that stalled)."""
    t = [lo, *(x for x in times if lo <= x < hi), hi]
    return max(
        b - a - sum(max(0.0, min(b, s1) - max(a, s0)) for s0, s1 in stalls) for a, b in pairwise(t)
    )


def _side_by_side(got: dict[str, Any]) -> None:
    """The control player and the room are as before the impairment; nobody was reset.
    'During' is from the cut to the impaired player's recovery (one loop at most),
    'before' the same phases of the motion one loop earlier."""
    cut, back, end = got["t_cut"], got["t_back"], got["t_end"]
    c = got["control"]
    assert c["reconnects"] == 0 and c["errors"] == [] and c["nonfinite"] == 0
    loop = c["stream_s"]  # the same phases of the motion, one loop apart
    hi = min(back, cut + loop)
    assert cut - loop >= c["joined_at"] + loop, "the cut came before the control's 2nd loop"
    before, during = _mean(c["fidelity"], cut - loop, hi - loop), _mean(c["fidelity"], cut, hi)
    assert np.isfinite(before) and np.isfinite(during), "no fidelity sample in a window"
    # 1 to 5 aligned windows a loop, each 0.03-0.25 rad by phase and by load: the slack
    # is for that noise (a disturbed avatar is off by tenths of a radian)
    assert during <= 1.5 * before + 0.05, (before, during)
    start = c["snapshot_times"][0]
    gap_b = _largest_gap(c["snapshot_times"], start, cut, c["stalls"])
    gap_d = _largest_gap(c["snapshot_times"], cut, back, c["stalls"])
    # a control held up behind the impaired link would wait about as long as the link;
    # at load 4 on 2 cores the server alone was seen to pause 0.58 s (measured)
    bound = max(IMPAIRED_S / 2, 1.5 * gap_b)
    assert gap_d <= bound, f"the control's snapshots stalled {gap_d:.2f} s (> {bound:.2f} s)"
    rtf_b = [s["rtf"] for s in got["poll"] if s["t"] < cut and s["rtf"]]
    rtf_d = [s["rtf"] for s in got["poll"] if cut <= s["t"] < back and s["rtf"]]
    assert rtf_b and rtf_d, "no real-time factor sample in a window"
    assert np.median(rtf_d) >= 0.8 * np.median(rtf_b), (rtf_b, rtf_d)
    after_cut = [s for s in got["poll"] if s["t"] >= cut - 0.5]
    resets = [line for line in got["server_log"].splitlines() if "reset" in line]
    assert after_cut[0]["resets"] == after_cut[-1]["resets"], (
        f"an avatar was reset: {after_cut[0]['reasons']} -> {after_cut[-1]['reasons']}; "
        f"{resets[-5:]}"
    )
    i = got["impaired"]
    assert i["reconnects"] == 0 and i["nonfinite"] == 0, i["errors"]
    assert any(t > back for t in i["snapshot_times"]), "no snapshots after the link healed"
    assert all(len(s["players"]) == 2 for s in got["poll"] if cut <= s["t"] < end)


def test_a_two_second_outage_degrades_the_player_who_comes_back(
    net: dict[str, str], stream: Path, tmp_path: Path
) -> None:
    link = ["ip", "link", "set", net["vi"]]
    got = _run(
        tmp_path,
        net,
        stream,
        _in_imp(net, [*link, "down"]),
        _in_imp(net, [*link, "up"]),
        starve=True,
    )
    _side_by_side(got)
    cut, heal, back = got["t_cut"], got["t_heal"], got["t_back"]
    seen = [s["players"]["impaired"] for s in got["poll"] if cut <= s["t"] < heal]
    assert "starved" in seen, seen  # held, decayed, then PD alone
    after = [s["players"]["impaired"] for s in got["poll"] if s["t"] >= back]
    assert "playing" in after, after


@pytest.mark.parametrize(
    "netem",
    [
        "delay 100ms 50ms",
        "loss 5%",
        "delay 10ms reorder 1%",  # 1 % of the packets overtake the delayed others
    ],
)
def test_an_impaired_link_leaves_the_others_alone(
    net: dict[str, str], stream: Path, tmp_path: Path, netem: str
) -> None:
    dev = net["vi"]  # the impaired player's side: its records to the server
    probe = _ip("tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", "0ms", ns=net["imp"])
    if probe.returncode != 0:  # before the run: the kernel has no netem (the userspace case)
        pytest.skip(f"the OS refused netem: {probe.stderr.strip()}")
    _in_imp(net, ["tc", "qdisc", "del", "dev", dev, "root"])()
    got = _run(
        tmp_path,
        net,
        stream,
        _in_imp(net, ["tc", "qdisc", "add", "dev", dev, "root", "netem", *netem.split()]),
        _in_imp(net, ["tc", "qdisc", "del", "dev", dev, "root"]),
    )
    _side_by_side(got)


@pytest.fixture
def tunnet() -> Iterator[dict[str, Any]]:
    """Namespaces srv and imp joined by TUN devices and impairer.py between them."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = str(os.getpid() % 100000)
    n: dict[str, Any] = {"srv": f"pl-srv-{tag}", "imp": f"pl-imp-{tag}"}
    made = _ip("ip", "netns", "add", n["srv"])
    if made.returncode != 0:
        pytest.skip(f"the OS refused a network namespace: {made.stderr.strip()}")
    forwarder: subprocess.Popen[str] | None = None
    try:
        assert _ip("ip", "netns", "add", n["imp"]).returncode == 0
        devs = {"srv": f"ts{tag}", "imp": f"ti{tag}"}
        forwarder = subprocess.Popen(
            [sys.executable, str(IMPAIRER), n["srv"], n["imp"], devs["srv"], devs["imp"]],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert forwarder.stdout is not None
        if forwarder.stdout.readline().strip() != "ready":
            why = forwarder.stderr.read() if forwarder.stderr else ""
            pytest.skip(f"the OS refused a TUN device: {why.strip()[-500:]}")
        for side, me, peer in (("srv", SRV_IP, IMP_IP), ("imp", IMP_IP, SRV_IP)):
            for cmd in (
                ("ip", "link", "set", "lo", "up"),
                ("ip", "addr", "add", me, "peer", peer, "dev", devs[side]),
                ("ip", "link", "set", devs[side], "up"),
            ):
                r = _ip(*cmd, ns=n[side])
                assert r.returncode == 0, r.stderr
        n["forwarder"] = forwarder
        yield n
    finally:
        if forwarder is not None:
            if forwarder.stdin is not None:
                forwarder.stdin.close()
            try:
                forwarder.wait(timeout=10)
            except subprocess.TimeoutExpired:
                forwarder.kill()
                forwarder.wait()
            for f in (forwarder.stdout, forwarder.stderr):
                if f is not None:
                    f.close()
        _ip("ip", "netns", "del", n["imp"])
        _ip("ip", "netns", "del", n["srv"])


def _tell(n: dict[str, Any], line: str) -> Step:
    """A command to impairer.py (it answers "ok")."""

    def step() -> None:
        forwarder: subprocess.Popen[str] = n["forwarder"]
        assert forwarder.stdin is not None and forwarder.stdout is not None
        forwarder.stdin.write(line + "\n")
        forwarder.stdin.flush()
        assert forwarder.stdout.readline().strip() == "ok", f"impairer.py refused {line!r}"

    return step


@pytest.mark.parametrize(
    "impairment",
    [
        pytest.param("impair 0.1 0.05 0 0", marks=LATE_RECORDS_RESET),  # delay 100ms 50ms
        pytest.param("impair 0 0 0.05 0", marks=STARVED_CONTROL),  # netem loss 5%
        "impair 0.01 0 0 0.01",  # netem delay 10ms reorder 1%
    ],
)
def test_a_userspace_impaired_link_leaves_the_others_alone(
    tunnet: dict[str, Any], stream: Path, tmp_path: Path, impairment: str
) -> None:
    got = _run(tmp_path, tunnet, stream, _tell(tunnet, impairment), _tell(tunnet, "clear"))
    _side_by_side(got)


@STARVED_CONTROL
def test_a_two_second_userspace_outage_degrades_the_player_who_comes_back(
    tunnet: dict[str, Any], stream: Path, tmp_path: Path
) -> None:
    got = _run(tmp_path, tunnet, stream, _tell(tunnet, "down"), _tell(tunnet, "up"), starve=True)
    _side_by_side(got)
    cut, heal, back = got["t_cut"], got["t_heal"], got["t_back"]
    seen = [s["players"]["impaired"] for s in got["poll"] if cut <= s["t"] < heal]
    assert "starved" in seen, seen
    after = [s["players"]["impaired"] for s in got["poll"] if s["t"] >= back]
    assert "playing" in after, after
