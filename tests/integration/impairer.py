"""A userspace network impairer, for kernels without netem (run by test_netns.py):

    python impairer.py SRV_NS IMP_NS TUN_SRV TUN_IMP

makes a TUN device in each of the two network namespaces (/run/netns/NAME) and copies
every IP packet between them: from IMP to SRV through the impairment, from SRV to IMP
as it came. The kernel's TCP runs on both sides, so the server and the clients see
real loss, delay and retransmits. It prints "ready" once both devices exist (the caller
gives them addresses) and reads commands on stdin, one a line:

    impair DELAY_S JITTER_S LOSS REORDER   delay each packet DELAY_S +- JITTER_S
                                           (uniform), drop a LOSS fraction, send a
                                           REORDER fraction at once (past the others)
    clear                                  no impairment
    down / up                              drop everything, both ways / stop that

the same as netem's `delay D J`, `loss P`, `delay D reorder P` on the impaired side's
egress, and `ip link set down`. Seeded (random.Random(0)) for repeatable runs.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import heapq
import os
import random
import selectors
import struct
import sys
import time

TUNSETIFF = 0x400454CA
IFF_TUN, IFF_NO_PI = 0x0001, 0x1000
CLONE_NEWNET = 0x40000000
MTU = 65536


def _enter(ns: str) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/run/netns/{ns}", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into {ns}")
    finally:
        os.close(fd)


def _tun(ns: str, name: str) -> int:
    """A TUN device `name` in namespace `ns` -> its file descriptor (non-blocking)."""
    _enter(ns)
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    return fd


def _send(fd: int, packet: bytes) -> None:
    with contextlib.suppress(OSError):  # a full or vanishing device drops it, as a link would
        os.write(fd, packet)


class Impairment:
    def __init__(self) -> None:
        self.delay = self.jitter = self.loss = self.reorder = 0.0
        self.down = False
        self.rng = random.Random(0)

    def command(self, line: str) -> None:
        words = line.split()
        if not words:
            return
        if words[0] == "impair":
            self.delay, self.jitter, self.loss, self.reorder = map(float, words[1:5])
        elif words[0] == "clear":
            self.delay = self.jitter = self.loss = self.reorder = 0.0
        elif words[0] in ("down", "up"):
            self.down = words[0] == "down"
        else:
            raise ValueError(f"unknown command {line!r}")

    def hold(self) -> float | None:
        """How long to hold the next impaired packet [s]; None: drop it."""
        if self.down or (self.loss and self.rng.random() < self.loss):
            return None
        if self.reorder and self.rng.random() < self.reorder:
            return 0.0
        lo = max(0.0, self.delay - self.jitter)
        return self.rng.uniform(lo, self.delay + self.jitter) if self.jitter else self.delay


def main(srv_ns: str, imp_ns: str, tun_srv: str, tun_imp: str) -> None:
    here = os.open("/proc/self/ns/net", os.O_RDONLY)
    fd_srv = _tun(srv_ns, tun_srv)
    fd_imp = _tun(imp_ns, tun_imp)
    libc = ctypes.CDLL(None, use_errno=True)
    libc.setns(here, CLONE_NEWNET)
    os.close(here)
    imp = Impairment()
    queue: list[tuple[float, int, bytes]] = []  # (release time, sequence, packet)
    seq = 0
    sel = selectors.DefaultSelector()
    sel.register(fd_srv, selectors.EVENT_READ, "srv")
    sel.register(fd_imp, selectors.EVENT_READ, "imp")
    sel.register(sys.stdin.fileno(), selectors.EVENT_READ, "stdin")
    print("ready", flush=True)
    while True:
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            packet = heapq.heappop(queue)[2]
            if not imp.down:
                _send(fd_srv, packet)
        timeout = max(0.0, queue[0][0] - now) if queue else None
        for key, _ in sel.select(timeout):
            if key.data == "stdin":
                line = sys.stdin.readline()
                if not line:
                    return  # the test is done
                imp.command(line)
                print("ok", flush=True)
                continue
            try:
                packet = os.read(key.fd, MTU)
            except BlockingIOError:
                continue
            if key.data == "srv":  # to the impaired side: as it came, unless down
                if not imp.down:
                    _send(fd_imp, packet)
                continue
            held = imp.hold()
            if held is None:
                continue
            if held == 0.0:  # at once: past the packets held
                _send(fd_srv, packet)
                continue
            seq += 1
            heapq.heappush(queue, (time.monotonic() + held, seq, packet))


if __name__ == "__main__":
    main(*sys.argv[1:5])
