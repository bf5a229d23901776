"""The VMC protocol (OSC over UDP), as VSeeFace, Warudo and Virtual Motion Capture speak it.

Messages used (https://protocol.vmc.info, "Marionette" specification):

- ``/VMC/Ext/Root/Pos (s)name (f)px py pz (f)qx qy qz qw [(f)sx sy sz ox oy oz]``: the
  avatar root's pose (name "root"; v2.1 appends a scale and offset for MR, ignored here);
- ``/VMC/Ext/Bone/Pos (s)name (f)px py pz (f)qx qy qz qw``: one bone's pose local to its
  parent, the name a Unity ``HumanBodyBones`` name ("Hips", "LeftUpperArm", ...);
- ``/VMC/Ext/OK (i)loaded [(i)calibration state (i)calibration mode [(i)tracking]]``;
- ``/VMC/Ext/T (f)time``: the sender's clock [s].

Frames. Unity is left-handed with +X right, +Y up, +Z forward; Pliant is right-handed with
+X forward, +Y left, +Z up (metres both). A Unity vector (x, y, z) is the Pliant vector
M (x, y, z) = (z, -x, y). M is a reflection (det M = -1), so a rotation R expressed in
Unity coordinates is R' = M R M^T in Pliant ones. For R = rotation by angle a about unit
axis u, M R M^T = rotation by a about (det M) M u = -M u (a reflection flips the sense
of rotation about its image axis). With the quaternion (w, v): Unity (qx, qy, qz, qw)
becomes Pliant (w, x, y, z) = (qw, -qz, qx, -qy), and back qx = y, qy = -z, qz = -x.
Check: +90 deg about Unity +Y (turning +Z forward towards +X right, a right turn seen
from above) becomes (cos 45, 0, 0, -sin 45): -90 deg about Pliant +Z, which turns +X
(forward) towards -Y (right).

VMC bone rotations are Unity localRotations of a normalised VRM humanoid, whose rest is a
T pose with bone frames aligned with the world, so after the change of axes they are
Pliant's local rotations (`pliant.client.motion.pose`). Pliant's pose holds the hips'
world pose: Root/Pos composed with the Hips' local pose. Other bones' local positions are
skeleton offsets, not pose, and are not read.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from pliant.client.input.vmc_parse import BONE_POS, ROOT_POS, OscError, parse_datagram
from pliant.client.motion.pose import Pose
from pliant.shared.rotations import IDENTITY, quat_mul, quat_rotate
from pliant.shared.skeleton import BONE_NAMES, Skeleton, default_skeleton

Array = npt.NDArray[np.float64]

#: The port a VMC "Marionette" (renderer) listens on by convention.
VMC_PORT = 39539

OK = "/VMC/Ext/OK"
TIME = "/VMC/Ext/T"

#: Unity HumanBodyBones name -> VRM humanoid bone name (the same words, lowerCamelCase).
UNITY_TO_VRM: Mapping[str, str] = {b[0].upper() + b[1:]: b for b in BONE_NAMES}
VRM_TO_UNITY: Mapping[str, str] = {v: k for k, v in UNITY_TO_VRM.items()}


def unity_to_pliant_position(p: Sequence[float] | Array) -> Array:
    """(x, y, z) in Unity axes (right, up, forward) -> Pliant axes (forward, left, up)."""
    return np.array([p[2], -p[0], p[1]], dtype=np.float64)


def pliant_to_unity_position(p: Sequence[float] | Array) -> Array:
    """Inverse of `unity_to_pliant_position`."""
    return np.array([-p[1], p[2], p[0]], dtype=np.float64)


def unity_to_pliant_quat(q_xyzw: Sequence[float] | Array) -> Array:
    """Unity quaternion (x, y, z, w) -> Pliant quaternion (w, x, y, z), normalised."""
    x, y, z, w = (float(v) for v in q_xyzw)
    q = np.array([w, -z, x, -y], dtype=np.float64)
    n = float(np.linalg.norm(q))
    if not (math.isfinite(n) and n > 1e-6):
        raise ValueError(f"quaternion {tuple(q_xyzw)} has no direction")
    out: Array = q / n
    return out


def pliant_to_unity_quat(q_wxyz: Sequence[float] | Array) -> tuple[float, float, float, float]:
    """Pliant quaternion (w, x, y, z) -> Unity quaternion (x, y, z, w)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return (y, -z, -x, w)


@dataclass(frozen=True)
class VmcStats:
    """Counters of a receiver since it started.

    messages: OSC messages read; bones: bone poses applied; unknown_bones: Bone/Pos
    messages naming a bone Pliant has not (fingers, eyes, jaw), ignored; malformed:
    datagrams or messages dropped for a wrong argument count or type, a non-finite value,
    or bytes that are not OSC; ignored: other addresses (blend shapes, cameras, ...);
    frames: /VMC/Ext/T messages.
    """

    messages: int = 0
    bones: int = 0
    unknown_bones: int = 0
    malformed: int = 0
    ignored: int = 0
    frames: int = 0


class _Malformed(Exception):
    pass


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _Malformed(f"expected a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise _Malformed(f"non-finite value {v!r}")
    return f


def _transforms(raw: Array) -> tuple[npt.NDArray[np.bool_], Array, Array]:
    """(n, 7) Unity px py pz qx qy qz qw rows checked and converted at once: (ok (n,) bool,
    Pliant positions (n, 3), Pliant unit quaternions (n, 4) w x y z), as
    `unity_to_pliant_position` and `unity_to_pliant_quat` convert one. A row is not ok if
    a value is not finite or its quaternion has no direction."""
    ok: npt.NDArray[np.bool_] = np.asarray(np.isfinite(raw).all(axis=1))
    raw = np.where(ok[:, None], raw, 0.0)
    pos = raw[:, [2, 0, 1]] * np.array([1.0, -1.0, 1.0])  # (z, -x, y)
    quat = raw[:, [6, 5, 3, 4]] * np.array([1.0, -1.0, 1.0, -1.0])  # (qw, -qz, qx, -qy)
    norm = np.linalg.norm(quat, axis=1)
    ok &= norm > 1e-6
    quat[ok] /= norm[ok, None]
    return ok, pos, quat


_COUNTERS = tuple(VmcStats.__dataclass_fields__)
_MAX_DATAGRAM = 65536
_MAX_PER_POLL = 512  # datagrams read per call at most (some 8 s of a 60 Hz sender)


class VmcReceiver:
    """Listens for VMC on UDP (host, port); port 0 picks a free one.

    The socket is bound on construction and read by whoever asks (`latest_pose`,
    `stats`, `wait_for_frames`, `poll`), in that caller's thread: there is no receiver
    thread. A client's loop asks at every step, so a frame is parsed between two steps
    of the loop that uses it. A receiver thread competed for the GIL with that loop: on
    the busy 2-core machine the loop's tracker step took 3 to 7 times longer with it than
    with clip input (`pliant bench client`), each GIL hand-off waiting out the other
    thread's switch interval. Messages are checked where they arrive (`handle_datagram`,
    a datagram at a time: one lock, one array conversion for all its bones), and each
    /VMC/Ext/T closes a frame: `latest_pose()` is the pose of the latest complete frame,
    made once per frame (before the first T, of the messages so far).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = VMC_PORT) -> None:
        self._lock = threading.Lock()  # the state
        self._reading = threading.Lock()  # the socket
        self._counts = dict.fromkeys(_COUNTERS, 0)
        self._root_pos: Array | None = None
        self._root_rot: Array | None = None
        self._hips_pos: Array | None = None
        self._rotations: dict[str, Array] = {}
        self._loaded: int | None = None
        self._time: float | None = None
        self._version = 0  # bumped by every Root or Bone applied
        self._frame_pose: Pose | None = None  # the pose at the latest /VMC/Ext/T
        self._pending: tuple[int, Pose] | None = None  # before any T: (version, its pose)
        family, kind, proto, _, address = socket.getaddrinfo(
            host, port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE
        )[0]
        self._sock = socket.socket(family, kind, proto)
        try:
            with contextlib.suppress(OSError):  # room for a few seconds of frames
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.bind(address)
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def start(self) -> VmcReceiver:
        """The receiver itself (it reads when asked; kept for `with` and older callers)."""
        return self

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> VmcReceiver:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def poll(self) -> int:
        """Read and apply the datagrams that have arrived; how many there were."""
        n = 0
        with self._reading:
            if self._sock.fileno() < 0:
                return 0  # closed
            while n < _MAX_PER_POLL:
                try:
                    data = self._sock.recv(_MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported on a UDP socket
                    continue
                self.handle_datagram(data)
                n += 1
        return n

    # ------------------------------------------------------------------- state

    @property
    def stats(self) -> VmcStats:
        self.poll()
        with self._lock:
            return VmcStats(**self._counts)

    @property
    def sender_time(self) -> float | None:
        """The last /VMC/Ext/T value [s], if any."""
        self.poll()
        with self._lock:
            return self._time

    @property
    def loaded(self) -> bool | None:
        """The last /VMC/Ext/OK 'loaded' flag, if any."""
        self.poll()
        with self._lock:
            return None if self._loaded is None else self._loaded != 0

    def wait_for_frames(self, count: int, timeout_s: float) -> bool:
        """Block until `count` /VMC/Ext/T messages have arrived in all, or timeout_s [s]."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            with self._lock:
                if self._counts["frames"] >= count:
                    return True
            left = deadline - time.monotonic()
            if left <= 0 or self._sock.fileno() < 0:
                return False
            select.select([self._sock], [], [], left)

    def latest_pose(self) -> Pose | None:
        """The performer's pose at the latest /VMC/Ext/T (None before any Root or Bone).

        root_position is the hips' world position, rotations["hips"] their world
        orientation (root composed with the hips' local pose); bones never received are
        absent (identity). The same object is returned until the next frame closes (or,
        before the first T, until the next message), so a consumer converts it once.
        """
        self.poll()
        with self._lock:
            if self._frame_pose is not None:
                return self._frame_pose
            if self._pending is not None and self._pending[0] == self._version:
                return self._pending[1]
            pose = self._compose()
            if pose is not None:
                self._pending = (self._version, pose)
            return pose

    def _compose(self) -> Pose | None:
        """The pose of the messages applied so far (lock held)."""
        if self._root_pos is None and self._root_rot is None and not self._rotations:
            return None
        root_rot = IDENTITY if self._root_rot is None else self._root_rot
        root_pos = np.zeros(3) if self._root_pos is None else self._root_pos
        hips_local = np.zeros(3) if self._hips_pos is None else self._hips_pos
        rotations = dict(self._rotations)
        rotations["hips"] = quat_mul(root_rot, rotations.get("hips", IDENTITY))
        # every value was checked as its message arrived: finite, unit, a Pliant bone
        return Pose.unchecked(root_pos + quat_rotate(root_rot, hips_local), rotations)

    # ---------------------------------------------------------------- messages

    def handle_datagram(self, data: bytes) -> None:
        """Apply one UDP datagram (an OSC message or bundle); bad input is counted, not raised."""
        try:
            datagram = parse_datagram(data)
        except OscError:
            with self._lock:
                self._counts["malformed"] += 1
            return
        # every transform of the datagram checked and converted at once
        fast = datagram.transforms
        slow: list[list[float]] = []  # transforms python-osc read (other argument types)
        todo: list[tuple[str, Any, int, tuple[Any, ...]]] = []  # address, name, row, args
        for address, params, is_fast in datagram.messages:
            if is_fast:
                name, row, nargs = params  # Bone/Pos has no v2.1 extra arguments
                todo.append((address, name, row if nargs == 8 or address == ROOT_POS else -1, ()))
            elif address in (BONE_POS, ROOT_POS):
                todo.append((address, None, self._slow_row(address, params, slow, len(fast)), ()))
            else:
                todo.append((address, None, -1, params))
        raw = np.vstack([fast, np.array(slow).reshape(-1, 7)]) if slow else fast
        ok, pos, quat = _transforms(raw)
        with self._lock:
            c = self._counts
            c["malformed"] += datagram.malformed
            for address, name, row, args in todo:
                c["messages"] += 1
                if address in (BONE_POS, ROOT_POS):
                    if row < 0 or not ok[row]:
                        c["malformed"] += 1
                    elif address == ROOT_POS:
                        self._root_pos, self._root_rot = pos[row], quat[row]
                        self._version += 1
                    else:
                        self._bone(name, pos[row], quat[row])
                elif address == OK:
                    if not args or isinstance(args[0], bool) or not isinstance(args[0], int):
                        c["malformed"] += 1
                    else:
                        self._loaded = args[0]
                elif address == TIME:
                    self._frame_time(list(args))
                else:
                    c["ignored"] += 1

    @staticmethod
    def _slow_row(address: str, params: tuple[Any, ...], rows: list[list[float]], base: int) -> int:
        """A transform python-osc parsed, checked as one message: its row (base + its index
        in `rows`, where its 7 floats go), or -1 if malformed."""
        if len(params) != 8 and not (address == ROOT_POS and len(params) == 14):
            return -1
        if not isinstance(params[0], str):
            return -1
        try:
            rows.append([_number(v) for v in params[1:8]])
        except _Malformed:
            return -1
        return base + len(rows) - 1

    def _bone(self, name: str, pos: Array, rot: Array) -> None:
        bone = UNITY_TO_VRM.get(name)
        if bone is None:
            self._counts["unknown_bones"] += 1
            return
        self._rotations[bone] = rot
        if bone == "hips":
            self._hips_pos = pos
        self._counts["bones"] += 1
        self._version += 1

    def _frame_time(self, args: list[Any]) -> None:
        try:
            if len(args) != 1:
                raise _Malformed("T needs one float")
            t = _number(args[0])
        except _Malformed:
            self._counts["malformed"] += 1
            return
        self._time = t
        self._counts["frames"] += 1
        self._frame_pose = self._compose() if self._version else None


def _message(address: str, *args: str | float | int) -> OscMessage:
    b = OscMessageBuilder(address=address)
    for a in args:
        if isinstance(a, str):
            b.add_arg(a, OscMessageBuilder.ARG_TYPE_STRING)
        elif isinstance(a, int) and not isinstance(a, bool):
            b.add_arg(a, OscMessageBuilder.ARG_TYPE_INT)
        else:
            b.add_arg(float(a), OscMessageBuilder.ARG_TYPE_FLOAT)
    return b.build()


def _transform_message(address: str, name: str, pos_p: Array, rot_p: Array) -> OscMessage:
    return _message(address, name, *pliant_to_unity_position(pos_p), *pliant_to_unity_quat(rot_p))


def pose_messages(pose: Pose, t: float, skeleton: Skeleton) -> list[OscMessage]:
    """One VMC frame for a pose: Root/Pos, Bone/Pos of every Pliant bone, OK, T.

    The root is the hips' ground projection (no rotation); the Hips bone carries the
    height above it and the hips' world rotation. Other bones carry their skeleton offset
    as local position (receivers that apply bone positions keep the avatar's shape) and
    their local rotation, identity for bones the pose does not drive.
    """
    hips = np.asarray(pose.root_position, dtype=np.float64)
    out = [
        _transform_message(ROOT_POS, "root", np.array([hips[0], hips[1], 0.0]), IDENTITY),
        _transform_message(BONE_POS, "Hips", np.array([0.0, 0.0, hips[2]]), pose.rotation("hips")),
    ]
    for bone in BONE_NAMES[1:]:
        offset = np.asarray(skeleton.bone(bone).offset) if bone in skeleton else np.zeros(3)
        out.append(_transform_message(BONE_POS, VRM_TO_UNITY[bone], offset, pose.rotation(bone)))
    # loaded, calibration state 3 (calibrated), mode 0 (normal), tracking 1 (good)
    out.append(_message(OK, 1, 3, 0, 1))
    out.append(_message(TIME, float(t)))
    return out


def bundle_datagrams(messages: Sequence[OscMessage], max_bytes: int = 1400) -> list[bytes]:
    """Messages packed in order into OSC bundles of at most max_bytes each (one per message
    at least), to stay under a typical network MTU."""
    out: list[bytes] = []
    batch: list[OscMessage] = []
    size = 16  # "#bundle\0" + time tag

    def flush() -> None:
        if batch:
            b = OscBundleBuilder(IMMEDIATELY)
            for m in batch:
                b.add_content(m)  # type: ignore[arg-type]
            out.append(b.build().dgram)

    for m in messages:
        if batch and size + 4 + m.size > max_bytes:
            flush()
            batch, size = [], 16
        batch.append(m)
        size += 4 + m.size
    flush()
    return out


class VmcSender:
    """Sends Pliant poses as VMC frames to (host, port), e.g. a VTuber renderer.

    skeleton: whose bone offsets go out as bone local positions (default: the default
    1.6 m skeleton).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = VMC_PORT,
        *,
        skeleton: Skeleton | None = None,
        max_datagram_bytes: int = 1400,
    ) -> None:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self._sock = socket.socket(family, kind, proto)
        self._target = address
        self._skeleton = skeleton or default_skeleton()
        self._max = max_datagram_bytes

    def send_pose(self, pose: Pose, t: float) -> None:
        """Send one frame: Root/Pos, Bone/Pos per bone, /VMC/Ext/OK and /VMC/Ext/T (t [s])."""
        for datagram in bundle_datagrams(pose_messages(pose, t, self._skeleton), self._max):
            self._sock.sendto(datagram, self._target)

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> VmcSender:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
