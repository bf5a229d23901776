"""The server's VRM files: checked once, kept by their SHA-256, within a byte budget.

A file is refused before it is kept: over `MAX_VRM_BYTES` (32 MiB), or one the VRM
reader cannot use (`VrmError`, the reader's message saying what is wrong). The store
holds at most `max_files` files and `max_total_bytes` bytes together (256 MiB by
default): to make room for a new file it drops the least recently used files that no
player in a room wears; when the files in use leave no room, the new one is refused
(`StoreFull`, saying how much is held and in use). The HTTP routes are vrm_routes.py.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Set

from pliant.shared.errors import PliantError
from pliant.shared.vrm import MAX_VRM_BYTES, VrmError, read_vrm_bytes

DEFAULT_MAX_FILES = 64
DEFAULT_MAX_TOTAL_BYTES = 256 * 1024 * 1024


class StoreFull(PliantError):
    """The store cannot take a file without dropping one a player wears (HTTP 507)."""


class VrmStore:
    """Checked VRM files by hex SHA-256 (thread-safe). `in_use()` gives the hashes the
    players in the rooms wear now: those are never dropped to make room."""

    def __init__(
        self,
        max_files: int = DEFAULT_MAX_FILES,
        max_bytes: int = MAX_VRM_BYTES,
        max_total_bytes: int = DEFAULT_MAX_TOTAL_BYTES,
        in_use: Callable[[], Set[str]] = frozenset,
    ):
        if not 0 < max_bytes <= max_total_bytes:
            raise ValueError(
                f"need 0 < max_bytes ({max_bytes}) <= max_total_bytes ({max_total_bytes})"
            )
        self.max_files = max_files
        self.max_bytes = max_bytes
        self.max_total_bytes = max_total_bytes
        self.in_use = in_use
        self._files: OrderedDict[str, bytes] = OrderedDict()
        self._total = 0
        self._lock = threading.Lock()

    def __contains__(self, sha: object) -> bool:
        with self._lock:
            return sha in self._files

    def __len__(self) -> int:
        with self._lock:
            return len(self._files)

    @property
    def total_bytes(self) -> int:
        """The bytes of the files held now."""
        with self._lock:
            return self._total

    def get(self, sha: str) -> bytes | None:
        with self._lock:
            data = self._files.get(sha)
            if data is not None:
                self._files.move_to_end(sha)
            return data

    def put(self, data: bytes, name: str = "upload.vrm") -> tuple[str, bool]:
        """Check and keep a file; (its sha256, whether it is new). VrmError if unusable,
        StoreFull if the files in use leave no room for it."""
        if len(data) > self.max_bytes:
            raise VrmError(name, f"{len(data)} bytes; at most {self.max_bytes} are accepted")
        sha = hashlib.sha256(data).hexdigest()
        if self.get(sha) is not None:
            return sha, False
        try:
            read_vrm_bytes(data, name)  # raises VrmError saying what is wrong
        except VrmError:
            raise
        except Exception as e:  # a fault the reader did not foresee: still the file's
            raise VrmError(name, f"unreadable: {type(e).__name__}: {e}") from None
        worn = self.in_use()
        with self._lock:
            if sha in self._files:  # kept by a concurrent upload meanwhile
                return sha, False
            self._make_room(len(data), worn, name)
            self._files[sha] = data
            self._total += len(data)
        return sha, True

    def _make_room(self, size: int, worn: Set[str], name: str) -> None:
        """Drop unworn files, least recently used first, until `size` more bytes and one
        more file fit (under the lock); StoreFull if they cannot."""

        def fits() -> bool:
            return self._total + size <= self.max_total_bytes and len(self._files) < self.max_files

        for sha in [s for s in self._files if s not in worn]:  # oldest use first
            if fits():
                return
            self._total -= len(self._files.pop(sha))
        if not fits():
            held = sum(len(d) for s, d in self._files.items() if s in worn)
            raise StoreFull(
                f"{name}: the server's VRM store is full: {len(self._files)} files, "
                f"{self._total} of {self.max_total_bytes} bytes (at most {self.max_files} "
                f"files), {held} bytes of them worn by players now; try again when some leave"
            )
