"""`pliant client --avatar FILE.vrm` and `pliant bot --avatar FILE.vrm` refuse each bad file
the issue names, before connecting, with exit status 2 and a message naming the file and
what is wrong (never a traceback). The server address is a closed port: nothing is sent."""

from __future__ import annotations

import os
from pathlib import Path
from types import ModuleType

import pytest

from pliant.bench.avatars import GODETTE, ROBOT
from pliant.cli.main import main

BAD = {
    "cut.vrm": (lambda f: f.truncated(ROBOT), "truncated"),
    "plain.glb": (lambda f: f.without_vrm(GODETTE), "without a VRM extension"),
    "lacking.vrm": (lambda f: f.without_bone(ROBOT, "leftHand"), "lacks required bones"),
    "dense.vrm": (lambda f: f.with_vertices(ROBOT, 1_000_000), "1000072 vertices"),
    "huge.vrm": (None, str(2**30)),  # 1 GiB, sparse: nothing is written or read
}
COMMANDS = {
    "client": ["client", "--server", "ws://127.0.0.1:9", "--room", "r", "--input", "clip:punch"],
    "bot": ["bot", "--server", "ws://127.0.0.1:9", "--room", "r"],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("name", sorted(BAD))
def test_a_bad_vrm_file_is_refused_naming_it(
    command: str,
    name: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    vrm_files: ModuleType,
) -> None:
    make, fragment = BAD[name]
    path = tmp_path / name
    if make is None:
        with open(path, "wb") as f:
            f.truncate(2**30)
    else:
        path.write_bytes(make(vrm_files))
    assert main([*COMMANDS[command], "--avatar", os.fspath(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pliant: {name}: ") and fragment in err, err
    assert "Traceback" not in err
