"""BVH (Biovision hierarchy) motion files: parsing, and loading as a Pliant clip.

A BVH file has a HIERARCHY section (nested ROOT / JOINT blocks with an OFFSET,
a CHANNELS list and optional End Site blocks) and a MOTION section (a frame
count, a frame time in seconds and one line of channel values per frame).
Rotation channels are Euler angles in degrees composed in the order listed
(intrinsic: "Zrotation Xrotation Yrotation" means R = Rz Rx Ry); each joint
may list its own order. Lengths are in the file's own unit, never assumed.

Every problem with a file raises `MotionError` naming the file and the
1-based line (or the joint), never a bare IndexError or ValueError.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from pliant.client.motion.bone_map import default_mapping
from pliant.client.motion.pose import Clip
from pliant.client.motion.quat_batch import qfrom_euler
from pliant.client.motion.retarget import SourceMotion, retarget
from pliant.shared.errors import MotionError
from pliant.shared.skeleton import Skeleton, default_skeleton

Array = npt.NDArray[np.float64]
Vec = tuple[float, float, float]

#: The channel names BVH allows, in their canonical spelling.
CHANNEL_NAMES: tuple[str, ...] = (
    "Xposition",
    "Yposition",
    "Zposition",
    "Xrotation",
    "Yrotation",
    "Zrotation",
)
_CANONICAL = {c.lower(): c for c in CHANNEL_NAMES}


@dataclass(frozen=True)
class BvhJoint:
    """One ROOT or JOINT block.

    Attributes:
        name: the joint's name.
        parent: index of the parent joint in `BvhFile.joints`, -1 for the root.
        offset: (3,) rest position relative to the parent joint [file units].
        channels: channel names in file order, from `CHANNEL_NAMES`.
        end_site: (3,) offset of the End Site block [file units], None if none.
    """

    name: str
    parent: int
    offset: Vec
    channels: tuple[str, ...]
    end_site: Vec | None = None


@dataclass(frozen=True, eq=False)
class BvhFile:
    """A parsed BVH file. Equality compares content, not `source`.

    Attributes:
        joints: the joints in file order (a parent always precedes its children).
        frames: (F, C) channel values, C the total channel count, columns in
            joint order then each joint's channel order [file units, degrees].
        frame_time: seconds between frames.
        source: file name, for messages.
    """

    joints: tuple[BvhJoint, ...]
    frames: Array
    frame_time: float
    source: str = "<bvh>"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BvhFile):
            return NotImplemented
        return (
            self.joints == other.joints
            and self.frame_time == other.frame_time
            and self.frames.shape == other.frames.shape
            and bool(np.array_equal(self.frames, other.frames))
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def parents(self) -> tuple[int, ...]:
        """Parent index of each joint, -1 for the root."""
        return tuple(j.parent for j in self.joints)

    @property
    def offsets(self) -> Array:
        """(J, 3) rest offsets [file units]."""
        return np.array([j.offset for j in self.joints], dtype=np.float64).reshape(-1, 3)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    def columns(self) -> list[int]:
        """Index of each joint's first channel column, (J,)."""
        out, c = [], 0
        for j in self.joints:
            out.append(c)
            c += len(j.channels)
        return out

    def local_rotations(self) -> Array:
        """(F, J, 4) local rotation quaternions (w, x, y, z) of every joint, in the file's axes."""
        f = self.n_frames
        out = np.zeros((f, len(self.joints), 4))
        out[..., 0] = 1.0
        for k, (j, c0) in enumerate(zip(self.joints, self.columns(), strict=True)):
            cols = [c0 + i for i, ch in enumerate(j.channels) if ch.endswith("rotation")]
            if cols:
                axes = "".join(j.channels[c - c0][0].lower() for c in cols)
                out[:, k] = qfrom_euler(axes, np.radians(self.frames[:, cols]))
        return out

    def root_positions(self) -> Array:
        """(F, 3) root joint position: its OFFSET plus its position channels [file units]."""
        root = self.joints[0]
        out = np.tile(np.asarray(root.offset, dtype=np.float64), (self.n_frames, 1))
        for i, ch in enumerate(root.channels):
            if ch.endswith("position"):
                out[:, "XYZ".index(ch[0])] += self.frames[:, i]
        return out

    def to_source_motion(self) -> SourceMotion:
        """The file as a retargeting source: rest offsets, local rotations, root positions."""
        tips = np.array(
            [j.end_site if j.end_site is not None else (0.0, 0.0, 0.0) for j in self.joints]
        )
        return SourceMotion(
            names=self.names,
            parents=self.parents,
            offsets=self.offsets,
            tips=tips.astype(np.float64),
            rotations=self.local_rotations(),
            root_positions=self.root_positions(),
            frame_time=self.frame_time,
            source=self.source,
        )


class _Tokens:
    """The HIERARCHY section as (token, 1-based line) pairs, up to the MOTION keyword."""

    def __init__(self, lines: list[str], source: str):
        self.source = source
        self.items: list[tuple[str, int]] = []
        self.motion_line: int | None = None  # 0-based index of the MOTION line
        for i, line in enumerate(lines):
            for tok in line.split():
                if tok == "MOTION":
                    self.motion_line = i
                    break
                self.items.append((tok, i + 1))
            if self.motion_line is not None:
                break
        self.pos = 0
        self.last_line = max(len(lines), 1)
        self.context = "HIERARCHY"

    def next(self) -> tuple[str, int]:
        if self.pos >= len(self.items):
            if self.motion_line is not None:
                raise MotionError(
                    f"MOTION section begins {self.context} (a missing '}}'?)",
                    self.source,
                    self.motion_line + 1,
                )
            raise MotionError(f"file ends {self.context} (truncated?)", self.source, self.last_line)
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.next()
        if tok != word:
            raise MotionError(f"expected {word!r}, got {tok!r}", self.source, line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next()
        try:
            v = float(tok)
        except ValueError:
            raise MotionError(f"{what}: {tok!r} is not a number", self.source, line) from None
        if not math.isfinite(v):
            raise MotionError(f"{what}: {tok!r} is not finite", self.source, line)
        return v

    def vec3(self, what: str) -> Vec:
        return (self.number(what), self.number(what), self.number(what))


#: Deepest joint nesting accepted (real skeletons nest a few dozen levels at most).
MAX_DEPTH = 256


def _parse_joint(
    t: _Tokens, name: str, parent: int, joints: list[BvhJoint], line: int, depth: int = 0
) -> None:
    """Parse one joint body `{ ... }` after its name; appends it and its descendants."""
    if depth > MAX_DEPTH:
        raise MotionError(f"joints nest deeper than {MAX_DEPTH} levels", t.source, line)
    t.context = f"inside joint {name!r} (opened at line {line})"
    t.expect("{")
    index = len(joints)
    joints.append(BvhJoint(name, parent, (0.0, 0.0, 0.0), ()))  # placeholder, replaced below
    offset: Vec | None = None
    channels: tuple[str, ...] | None = None
    end_site: Vec | None = None
    while True:
        t.context = f"inside joint {name!r} (opened at line {line})"
        tok, tline = t.next()
        if tok == "}":
            break
        if tok == "OFFSET":
            if offset is not None:
                raise MotionError(f"joint {name!r} has a second OFFSET", t.source, tline)
            offset = t.vec3(f"OFFSET of {name!r}")
        elif tok == "CHANNELS":
            if channels is not None:
                raise MotionError(f"joint {name!r} has a second CHANNELS", t.source, tline)
            n_tok, n_line = t.next()
            if not (n_tok.isascii() and n_tok.isdigit()):
                raise MotionError(
                    f"CHANNELS count {n_tok!r} is not a whole number", t.source, n_line
                )
            chans = []
            for _ in range(int(n_tok)):
                ch, ch_line = t.next()
                canon = _CANONICAL.get(ch.lower())
                if canon is None:
                    raise MotionError(
                        f"joint {name!r}: {ch!r} is not a channel name (CHANNELS says {n_tok})",
                        t.source,
                        ch_line,
                    )
                chans.append(canon)
            if len(set(chans)) != len(chans):
                raise MotionError(f"joint {name!r} lists a channel twice", t.source, tline)
            channels = tuple(chans)
        elif tok == "JOINT":
            child, cline = t.next()
            if child in {j.name for j in joints}:
                raise MotionError(f"joint name {child!r} is used twice", t.source, cline)
            _parse_joint(t, child, index, joints, cline, depth + 1)
        elif tok == "End":
            t.expect("Site")
            t.context = f"inside the End Site of {name!r} (opened at line {tline})"
            t.expect("{")
            t.expect("OFFSET")
            site = t.vec3(f"End Site OFFSET of {name!r}")
            t.expect("}")
            if end_site is not None:
                raise MotionError(f"joint {name!r} has a second End Site", t.source, tline)
            end_site = site
        else:
            raise MotionError(f"unexpected {tok!r} in joint {name!r}", t.source, tline)
    if offset is None:
        raise MotionError(f"joint {name!r} has no OFFSET", t.source, line)
    joints[index] = BvhJoint(name, parent, offset, channels or (), end_site)


def _header_value(lines: list[str], i: int, key: str, source: str) -> tuple[str, int]:
    """The text after `key` on the next non-blank line at or after index i, and that index."""
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise MotionError(f"file ends before {key!r} (truncated?)", source, max(len(lines), 1))
    text = lines[i].strip()
    if not text.lower().startswith(key.lower()):
        raise MotionError(f"expected {key!r}, got {text[:40]!r}", source, i + 1)
    return text[len(key) :].strip(), i


def _read_frames(lines: list[str], start: int, n: int, names: list[str], source: str) -> Array:
    """Parse n frame lines of len(names) values each from lines[start:]; (n, C)."""
    c = len(names)
    rows: list[list[float]] = []
    if c == 0:
        return np.zeros((n, 0))
    for i in range(start, len(lines)):
        parts = lines[i].split()
        if not parts:
            continue
        k = len(rows)
        if k == n:
            raise MotionError(
                f"more frame lines than the {n} that 'Frames:' declares", source, i + 1
            )
        if len(parts) != c:
            raise MotionError(f"frame {k} has {len(parts)} values, expected {c}", source, i + 1)
        try:
            row = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise MotionError(f"frame {k}: {bad!r} is not a number", source, i + 1) from None
        for v, ch in zip(row, names, strict=True):
            if not math.isfinite(v):
                raise MotionError(f"frame {k}: channel {ch} is {v}", source, i + 1)
        rows.append(row)
    if len(rows) < n:
        raise MotionError(
            f"file ends after {len(rows)} of {n} frames (truncated?)", source, max(len(lines), 1)
        )
    return np.array(rows, dtype=np.float64).reshape(n, c)


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def parse_bvh(text: str, source: str = "<bvh>") -> BvhFile:
    """Parse BVH text. source names the file in error messages.

    Raises:
        MotionError: a malformed or truncated file, a bad or non-finite number,
            a frame line with the wrong number of values, a missing MOTION section.
    """
    lines = text.splitlines()
    t = _Tokens(lines, source)
    t.context = "before HIERARCHY"
    t.expect("HIERARCHY")
    t.context = "in HIERARCHY, before ROOT"
    t.expect("ROOT")
    name, line = t.next()
    joints: list[BvhJoint] = []
    _parse_joint(t, name, -1, joints, line)
    if t.pos < len(t.items):
        tok, tline = t.items[t.pos]
        what = "a second ROOT (only one is supported)" if tok == "ROOT" else repr(tok)
        raise MotionError(f"expected MOTION after the hierarchy, got {what}", source, tline)
    if t.motion_line is None:
        raise MotionError("missing MOTION section", source, max(len(lines), 1))
    after = lines[t.motion_line].split("MOTION", 1)[1].strip()
    if after:
        raise MotionError(f"unexpected {after[:40]!r} after MOTION", source, t.motion_line + 1)
    value, i = _header_value(lines, t.motion_line + 1, "Frames:", source)
    if not (value.isascii() and value.isdigit()):
        raise MotionError(f"frame count {value!r} is not a whole number", source, i + 1)
    n_frames = int(value)
    value, i = _header_value(lines, i + 1, "Frame Time:", source)
    try:
        frame_time = float(value)
    except ValueError:
        raise MotionError(f"frame time {value!r} is not a number", source, i + 1) from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise MotionError(f"frame time {value!r} must be a positive number", source, i + 1)
    names = [f"{j.name} {ch}" for j in joints for ch in j.channels]
    frames = _read_frames(lines, i + 1, n_frames, names, source)
    return BvhFile(tuple(joints), frames, frame_time, source)


def read_bvh(path: str | Path) -> BvhFile:
    """Read and parse a BVH file. Raises MotionError if it cannot be read or parsed."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as e:
        raise MotionError(f"not a text file ({e.reason} at byte {e.start})", str(p)) from None
    except OSError as e:
        raise MotionError(f"cannot read: {e.strerror or e}", str(p)) from None
    return parse_bvh(text, str(p))


#: Bones whose BVH rest orientation is taken as Pliant's (no rest correction, see `retarget`).
CLAVICLES = ("leftShoulder", "rightShoulder")


def load_bvh(
    path: str | Path,
    skeleton: Skeleton | None = None,
    mapping: Mapping[str, str] | None = None,
) -> Clip:
    """Load a BVH file retargeted onto a Pliant skeleton (default: `default_skeleton()`).

    mapping: source joint name -> VRM bone name; default: `default_mapping`
    for the file's joint names (CMU cgspeed, CMU ASF-style or Mixamo names).
    Joints left out are folded into their next mapped descendant. See
    `pliant.client.motion.retarget.retarget` for axes, scale and rest pose.

    Raises:
        MotionError: the file is unusable, or mapping names a joint the file lacks.
    """
    bvh = read_bvh(path)
    if bvh.n_frames == 0:
        raise MotionError("the file has no frames", bvh.source)
    names = bvh.names
    m = dict(mapping) if mapping is not None else default_mapping(names)
    # a clavicle's rest offset is the rig's, not a direction: CMU's points 25.7 deg up
    # with the collarbone at rest, and aligning Pliant's to it raised the shoulders by
    # that much and pushed the upper arms past their range to hang down
    return retarget(bvh.to_source_motion(), skeleton or default_skeleton(), m, aligned=CLAVICLES)
