"""A performer's client: local tracking simulation, records upstream, snapshots downstream.

`Player.run()` joins a room, checks the avatar's hash against its own build,
then, in real time at the server's step, samples its motion source, steps
its own tracking simulation (PliantTracker), and sends the records in
batches. It keeps the latest snapshot and its own contact events. When the
server goes away it retries with exponential backoff and resumes its avatar
with the resume id the server gave it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pliant.client.driver import MethodDriver
from pliant.client.motion.pose import MotionSource
from pliant.client.net import ConnectionRefused, Link, ServerGone
from pliant.shared.avatar import TIMESTEP, AvatarDescription, AvatarModel, build_avatar
from pliant.shared.config import UNIT_K_STIFF, KStiff, Method
from pliant.shared.errors import PliantError
from pliant.shared.protocol import (
    Bye,
    ContactEvent,
    Error,
    Hello,
    Ping,
    Pong,
    Snapshot,
    Upstream,
    Welcome,
)
from pliant.shared.protocol.messages import Mode, PlayerId

Array = npt.NDArray[np.float64]
Clock = Callable[[], float]


class HashMismatch(PliantError):
    pass


@dataclass
class PlayerStats:
    """What a player measured; times are the injected clock's [s]."""

    steps: int = 0
    batches: int = 0
    snapshots: int = 0
    errors: list[str] = field(default_factory=list)
    reconnects: int = 0
    rtt: list[float] = field(default_factory=list)
    skipped_steps: int = 0  # left out to keep to the step clock (PlayerOptions.max_behind_s)
    step_wall: dict[int, float] = field(default_factory=dict)  # step -> when its record was made
    snapshot_log: list[tuple[float, Snapshot]] = field(default_factory=list)  # (arrival, snapshot)
    tracking_q: dict[int, Array] = field(default_factory=dict)  # step -> tracking qpos (if kept)


@dataclass
class PlayerOptions:
    """name, method, mode ("full" or "thin"), batch [steps per Upstream], keep_log (bench/tests)."""

    name: str = "player"
    method: Method = Method.PLIANT
    mode: Mode = "full"
    batch: int = 10
    use_target_velocity: bool = True
    keep_log: bool = False
    retries: int = 8
    backoff_s: float = 0.5
    token: str | None = None
    # [s] further behind its own step clock than this, the player leaves steps out to keep
    # to it (the browser performer's 0.25 s); None: it catches up, sending them all late
    max_behind_s: float | None = None


class Player:
    def __init__(
        self,
        url: str,
        source: MotionSource,
        options: PlayerOptions | None = None,
        *,
        description: AvatarDescription | None = None,
        stiffness: Callable[[], KStiff] | None = None,
        on_contact: Callable[[list[ContactEvent]], None] | None = None,
        clock: Clock = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        self.url = url
        self.source = source
        self.options = options or PlayerOptions()
        self.description = description or AvatarDescription()
        self.avatar: AvatarModel = build_avatar(self.description)
        self.stiffness = stiffness or (lambda: UNIT_K_STIFF)  # e.g. a StiffnessSource's k_stiff
        self.on_contact = on_contact
        self.clock = clock
        self._sleep = sleep
        self.stats = PlayerStats()
        self.welcome: Welcome | None = None
        self.latest: Snapshot | None = None
        self.link: Link | None = None
        self._stop = asyncio.Event()
        #: No more records once set (a plain flag: a signal handler sets it, between two
        #: bytecodes of whatever the loop runs); the connection stays up for a Bye.
        self.halted = False
        self.joined = asyncio.Event()  # set at the first Welcome
        self.driver: MethodDriver | None = None  # the client step, made at the first join
        self.timestep = TIMESTEP  # [s] until the Welcome says the room's

    @property
    def player_id(self) -> PlayerId | None:
        return None if self.welcome is None else self.welcome.player_id

    @property
    def step(self) -> int:
        """The client step of the next record (how many steps it has sent)."""
        return 0 if self.driver is None else self.driver.step_index

    def stop(self) -> None:
        self._stop.set()

    def prepare(self) -> None:
        """Build the client step (its tracking model: a compile) if it is not built yet;
        `run` does, before it connects. Call it for every bot of a process before any
        joins, so that no bot's compile holds the loop while others play."""
        if self.driver is None:
            self.driver = self._make_driver()

    async def _join(self) -> Link:
        link = Link(self.url, self.clock)
        resume = self.welcome.resume_id if self.welcome is not None else None
        hello = Hello(
            self.options.name,
            avatar=self.description.to_dict(),
            token=self.options.token,
            mode=self.options.mode,
            method=self.options.method,
            resume_id=resume,
        )
        welcome = await link.connect(hello)
        if welcome.avatar_hash != self.avatar.hash:
            await link.close()
            raise HashMismatch(
                f"the server built avatar {welcome.avatar_hash[:12]}, this client "
                f"{self.avatar.hash[:12]}: client and server versions differ"
            )
        if welcome.timestep != self.timestep and self.step == 0:
            self.driver = None  # built at our default step: the room's differs
        self.timestep = welcome.timestep  # the server's step is the tracking step
        self.welcome = welcome
        self.joined.set()
        return link

    async def run(self, seconds: float = math.inf) -> PlayerStats:
        """Play until stopped or `seconds` of motion have been sent; reconnect on failure."""
        attempt = 0
        start_step = 0
        # The tracking model first (a compile: seconds on a busy machine), the socket
        # after: built once welcomed, it held this loop while other bots of the process
        # had opened their sockets, and the server closed them ("no Hello within 10 s").
        self.prepare()
        while not self._stop.is_set():
            try:
                self.link = await self._join()
            except (ServerGone, OSError) as e:
                attempt += 1
                if attempt > self.options.retries:
                    raise ServerGone(f"gave up after {attempt - 1} retries: {e}") from None
                await self._sleep(self.options.backoff_s * 2 ** (attempt - 1))
                continue
            except ConnectionRefused as e:
                if e.code == "bad_resume" and self.welcome is not None:
                    self.welcome = None  # the avatar is gone: join afresh
                    continue
                raise
            attempt = 0
            try:
                done = await self._play(self.link, seconds, start_step)
            except ServerGone:
                done = False
            start_step = self.step
            if done:
                with contextlib.suppress(ServerGone):  # gone already: nobody to say it to
                    await self.link.send(Bye("done"))
                await self.link.close()
                break
            await self.link.close()
            if self._stop.is_set():
                break
            self.stats.reconnects += 1
        return self.stats

    async def _play(self, link: Link, seconds: float, start_step: int) -> bool:
        """Stream records until `seconds` of motion; False if the connection dropped."""
        h = self.timestep
        reader = asyncio.create_task(self._receive(link))
        t0 = self.clock() - start_step * h
        last_ping = -1.0
        try:
            while not self._stop.is_set() and not link.closed.is_set():
                if self.step * h >= seconds:
                    return True
                n = self.options.batch
                due = t0 + (self.step + n) * h
                wait = due - self.clock()
                most = self.options.max_behind_s
                if most is not None and -wait > most and self.driver is not None:
                    skip = int(-wait / h)  # the next batch is then due about now
                    self.driver.skip(skip)
                    self.stats.skipped_steps += skip
                    due += skip * h
                    wait = due - self.clock()
                # always yield: a client running behind must still read its snapshots
                await self._sleep(max(wait, 0.0))
                if self.halted:  # leaving: nothing more to queue ahead of the Bye
                    await self._sleep(n * h)
                    continue
                await link.send(self.batch(n))
                now = self.clock()
                if now - last_ping >= 1.0:
                    await link.send(Ping(now))
                    last_ping = now
            return False
        finally:
            reader.cancel()

    def _make_driver(self) -> MethodDriver:
        o = self.options
        return MethodDriver(
            self.avatar,
            o.method,
            self.source,
            self.timestep,
            use_target_velocity=o.use_target_velocity,
            tracks=o.mode == "full",
        )

    def batch(self, n: int) -> Upstream:
        """The next n steps of the client step (`MethodDriver.next`) as one Upstream: what
        `run` sends. The first call starts the motion and the tracking simulation (at the
        room's timestep once a Welcome has come)."""
        if self.driver is None:  # not built yet, or at another step than the room's
            self.driver = self._make_driver()
        drv = self.driver
        k = self.stiffness()
        nv = self.avatar.nv
        first = drv.step_index
        targets, vels, torques = np.empty((n, nv)), np.empty((n, nv)), np.zeros((n, nv))
        ks = np.empty(n)
        for i in range(n):
            cmd = drv.next(k)
            targets[i], vels[i], ks[i] = cmd.target, cmd.target_velocity, cmd.k_stiff
            if cmd.torque is not None:
                torques[i] = cmd.torque
            if self.options.keep_log and cmd.tracking_q is not None:
                self.stats.tracking_q[cmd.step] = cmd.tracking_q
        now = self.clock()
        if self.options.keep_log:
            for i in range(n):
                self.stats.step_wall[first + i] = now
        self.stats.steps += n
        self.stats.batches += 1
        # full mode sends torques (zeros for a method without feedforward), thin none
        send_torques = torques if self.options.mode == "full" else None
        return Upstream(
            first, targets, ks, torques=send_torques, target_velocities=vels, encoding=drv.encoding
        )

    async def _receive(self, link: Link) -> None:
        while True:
            msg = await link.inbox.get()
            now = self.clock()
            if isinstance(msg, Snapshot):
                self.latest = msg
                self.stats.snapshots += 1
                if self.options.keep_log:
                    self.stats.snapshot_log.append((now, msg))
                mine = [c for c in msg.contacts if c.player_id == self.player_id]
                if mine and self.on_contact is not None:
                    self.on_contact(mine)
            elif isinstance(msg, Pong):
                self.stats.rtt.append(now - msg.client_time)
            elif isinstance(msg, Error):
                self.stats.errors.append(f"{msg.code}: {msg.message}")
