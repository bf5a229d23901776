"""A player of a room: who they are, their avatar, and the stream of their records."""

from __future__ import annotations

import secrets
import threading
from dataclasses import dataclass, field

from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.protocol import JitterBuffer, PlayoutStatus
from pliant.shared.protocol.messages import Mode, PlayerId


@dataclass
class Player:
    """Owned by a Room. The jitter buffer is filled by the network side and drained by the tick.

    Attributes:
        mode: "full" (client sends torques) or "thin" (the room runs `tracker`).
        connected: False after the connection dropped; the avatar then waits
            `resume_s` for a Hello with `resume_id`, held by PD alone.
        placed: whether the avatar has been put on its first record yet.
        resync: its feedforward was cut off (its records starved: the body left the
            client's tracking state); the next record played puts it back there (records.py).
        generation: how many times a new connection took the player over (a resume);
            a connection's end (Bye, drop) only counts while its generation is current.
    """

    player_id: PlayerId
    name: str
    avatar: AvatarModel
    method: Method
    mode: Mode
    jitter: JitterBuffer
    resume_id: str = field(default_factory=lambda: secrets.token_urlsafe(16))
    tracker: PliantTracker | None = None
    connected: bool = True
    disconnected_at: float | None = None
    placed: bool = False
    resync: bool = False
    generation: int = 0
    status: PlayoutStatus | None = None
    applied_step: int | None = None  # the client step last played (jitter), set by the tick
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)  # guards jitter
