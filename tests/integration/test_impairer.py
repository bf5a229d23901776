"""impairer.py on its own: two namespaces joined by its TUN devices carry real TCP, with
the delay, loss and outage it is told to apply (no physics: cheap, and exact where a
loaded machine only adds time)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

IMPAIRER = Path(__file__).with_name("impairer.py")
A_IP, B_IP, PORT = "10.79.0.1", "10.79.0.2", 9911

# an echo server in namespace A; prints "listening" once it does
ECHO = f"""
import socket
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("{A_IP}", {PORT})); s.listen(); print("listening", flush=True)
while True:
    c, _ = s.accept()
    while (d := c.recv(65536)):
        c.sendall(d)
"""

# a client in namespace B: for each line on stdin, one byte there and back -> the time [s]
CLIENT = f"""
import socket, sys, time
c = socket.create_connection(("{A_IP}", {PORT}), timeout=60)
c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
print("connected", flush=True)
for line in sys.stdin:
    t = time.monotonic(); c.sendall(b"x"); c.recv(1)
    print(time.monotonic() - t, flush=True)
"""


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


@pytest.fixture
def pair() -> Iterator[dict[str, subprocess.Popen[str]]]:
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = str(os.getpid() % 100000)
    a, b = f"pl-ia-{tag}", f"pl-ib-{tag}"
    if (r := _ip("netns", "add", a)).returncode != 0:
        pytest.skip(f"the OS refused a network namespace: {r.stderr.strip()}")
    procs: dict[str, subprocess.Popen[str]] = {}

    def start(name: str, cmd: list[str], ready: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        procs[name] = p
        assert p.stdout is not None
        line = p.stdout.readline().strip()
        if line != ready:
            pytest.skip(f"{name} did not start ({line!r}): the OS refused a TUN device?")
        return p

    try:
        assert _ip("netns", "add", b).returncode == 0
        start("impairer", [sys.executable, str(IMPAIRER), a, b, f"ta{tag}", f"tb{tag}"], "ready")
        for ns, dev, me, peer in ((a, f"ta{tag}", A_IP, B_IP), (b, f"tb{tag}", B_IP, A_IP)):
            for cmd in (
                ("link", "set", "lo", "up"),
                ("addr", "add", me, "peer", peer, "dev", dev),
                ("link", "set", dev, "up"),
            ):
                r = _ip("netns", "exec", ns, "ip", *cmd)
                assert r.returncode == 0, r.stderr
        start("echo", ["ip", "netns", "exec", a, sys.executable, "-c", ECHO], "listening")
        start("client", ["ip", "netns", "exec", b, sys.executable, "-c", CLIENT], "connected")
        yield procs
    finally:
        for p in reversed(procs.values()):
            if p.stdin is not None:
                p.stdin.close()
            if p.poll() is None:
                p.terminate()
            p.wait(timeout=30)
            if p.stdout is not None:
                p.stdout.close()
        _ip("netns", "del", b)
        _ip("netns", "del", a)


def _tell(procs: dict[str, subprocess.Popen[str]], line: str) -> None:
    p = procs["impairer"]
    assert p.stdin is not None and p.stdout is not None
    p.stdin.write(line + "\n")
    p.stdin.flush()
    assert p.stdout.readline().strip() == "ok"


def _round_trips(procs: dict[str, subprocess.Popen[str]], n: int) -> list[float]:
    p = procs["client"]
    assert p.stdin is not None and p.stdout is not None
    out = []
    for _ in range(n):
        p.stdin.write("\n")
        p.stdin.flush()
        out.append(float(p.stdout.readline()))
    return out


def test_delay_loss_and_an_outage_reach_real_tcp(pair) -> None:
    assert min(_round_trips(pair, 5)) < 0.1  # unimpaired: no delay of the impairer's
    _tell(pair, "impair 0.15 0 0 0")  # B -> A delayed: every round trip takes 150 ms+
    assert min(_round_trips(pair, 5)) >= 0.15
    _tell(pair, "impair 0 0 0.5 0")  # half the packets lost: TCP retransmits, all arrive
    trips = _round_trips(pair, 20)
    assert max(trips) >= 0.2  # a retransmission timeout (200 ms at least on Linux)
    _tell(pair, "clear")
    _round_trips(pair, 1)
    _tell(pair, "down")  # nothing passes: the round trip waits for the link
    client = pair["client"]
    assert client.stdin is not None and client.stdout is not None
    client.stdin.write("\n")
    client.stdin.flush()
    t_down = time.monotonic()
    time.sleep(1.0)  # an outage of 1 s: a length the test sets, not a wait for an event
    _tell(pair, "up")
    took = float(client.stdout.readline())  # it came through once the link was up
    assert took >= 1.0 and time.monotonic() - t_down >= 1.0  # held by the outage
