"""`pliant demo` (what `make demo` runs): its two bots join as the two shared VRM avatars,
and the server lists each with its file, so that every page draws them skinned."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from pliant.bench.avatars import DEFAULT_FILES
from pliant.bench.serverproc import free_port

#: a start-up and two joins with their uploads on a loaded machine: a guard, not a guess
TIMEOUT_S = 600.0


def test_the_demo_bots_wear_the_two_shared_vrm_files(tmp_path: Path) -> None:
    assert all(f.is_file() for f in DEFAULT_FILES), DEFAULT_FILES
    want = sorted(hashlib.sha256(f.read_bytes()).hexdigest() for f in DEFAULT_FILES)
    port = free_port()
    log = tmp_path / "demo.log"
    with log.open("w") as out:
        demo = subprocess.Popen(
            [sys.executable, "-m", "pliant.cli.main", "demo", "--port", str(port),
             "--seconds", "600"],
            stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    try:
        listed: dict[str, str] = {}
        deadline = time.monotonic() + TIMEOUT_S
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
            while len(listed) < 2:  # the event: both bots joined with their files
                assert demo.poll() is None, log.read_text()[-2000:]
                assert time.monotonic() < deadline, (listed, log.read_text()[-2000:])
                try:
                    listed = http.get("/rooms/demo/vrm").json()
                except (httpx.TransportError, ValueError):
                    listed = {}  # not up yet
                time.sleep(0.2)
            players = http.get("/rooms/demo").json()["players"]
            files = [http.get(f"/vrm/{sha}") for sha in listed.values()]
        bots = _children(demo.pid)
    finally:  # SIGINT to the demo's own process only (a supervisor's stop, not a terminal's)
        os.kill(demo.pid, signal.SIGINT)
        try:
            demo.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
        left = _children_of_group(demo.pid)
        if left:
            os.killpg(demo.pid, signal.SIGKILL)
    assert bots, "the demo started no bot process"
    assert not left, f"the demo left its bot processes {left} running"
    assert sorted(listed.values()) == want  # Godette and debug_robot, one each
    assert sorted(int(k) for k in listed) == sorted(p["id"] for p in players)
    assert all(r.status_code == 200 and r.content[:4] == b"glTF" for r in files)


def _children(pid: int) -> list[int]:
    """The processes `pid` started, from any of its threads (Linux /proc)."""
    tasks = Path(f"/proc/{pid}/task").iterdir()
    return [int(c) for t in tasks for c in (t / "children").read_text().split()]


def _children_of_group(pgid: int) -> list[int]:
    """Live processes of the demo's process group (its session: start_new_session)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        state, group = fields[0], int(fields[2])
        if group == pgid and state != "Z":
            out.append(int(entry.name))
    return out
