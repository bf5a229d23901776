"""`pliant avatar show`: a VRM file's bones, mass, colliders and their picture."""

from __future__ import annotations

from pathlib import Path

import pytest

from pliant.bench.avatars import GODETTE, ROBOT
from pliant.cli.main import main


def test_show_writes_the_picture_of_colliders_over_the_mesh(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = GODETTE
    assert main(["avatar", "show", str(path), "--out", str(tmp_path), "--mass", "height"]) == 0
    out = capsys.readouterr().out
    assert "VRM 0.x" in out and "fitted to the skin" in out and "leftToes" in out
    png = tmp_path / "Godette_vrm_v4_colliders.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_show_refuses_a_broken_file_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "broken.vrm"
    bad.write_bytes(GODETTE.read_bytes()[:1000])
    assert main(["avatar", "show", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "broken.vrm: truncated" in err
    assert not list(tmp_path.glob("*.png"))


def test_show_refuses_a_bad_mass(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = ROBOT
    assert main(["avatar", "show", str(path), "--out", str(tmp_path), "--mass", "heavy"]) == 2
    assert "--mass 'heavy'" in capsys.readouterr().err
