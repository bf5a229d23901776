"""Server configuration: file, environment, overrides, and the ranges each setting has."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pliant.server.config import RoomConfig, ServerConfig
from pliant.shared.errors import ConfigError


def test_the_admin_key_comes_from_the_environment() -> None:
    assert ServerConfig.load(environ={}).admin_key is None
    assert ServerConfig.load(environ={"PLIANT_ADMIN_KEY": ""}).admin_key is None
    cfg = ServerConfig.load(environ={"PLIANT_ADMIN_KEY": "s3cret-key"})
    assert cfg.admin_key == "s3cret-key"
    with pytest.raises(ConfigError, match="at least 8"):
        ServerConfig.load(environ={"PLIANT_ADMIN_KEY": "short"})


def test_file_then_environment_then_overrides(tmp_path: Path) -> None:
    f = tmp_path / "server.json"
    f.write_text(
        json.dumps(
            {
                "port": 9000,
                "admin_key": "from-the-file",
                "room": {"snapshot_rate": 30.0, "require_token": True},
                "rooms": {"lobby": "empty", "stage": "paper"},
            }
        )
    )
    cfg = ServerConfig.load(f, environ={"PLIANT_ADMIN_KEY": "from-the-environment"}, port=None)
    assert cfg.port == 9000  # None overrides nothing
    assert cfg.admin_key == "from-the-environment"
    assert cfg.room == RoomConfig(snapshot_rate=30.0, require_token=True)
    assert cfg.rooms == (("lobby", "empty"), ("stage", "paper"))
    assert ServerConfig.load(f, environ={}, host="0.0.0.0", port=8123).port == 8123
    assert ServerConfig.load(f, environ={}).admin_key == "from-the-file"


def test_bad_files_and_settings_are_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        ServerConfig.load(tmp_path / "missing.json", environ={})
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="cannot read"):
        ServerConfig.load(bad, environ={})
    bad.write_text(json.dumps({"prot": 1}))
    with pytest.raises(ConfigError, match="prot"):
        ServerConfig.load(bad, environ={})
    bad.write_text(json.dumps({"room": {"tick_rate": 1}}))
    with pytest.raises(ConfigError, match="tick_rate"):
        ServerConfig.load(bad, environ={})
    with pytest.raises(ConfigError, match="port"):
        ServerConfig(port=70000)
    with pytest.raises(ConfigError, match="max_rooms"):
        ServerConfig(max_rooms=0)


@pytest.mark.parametrize(
    ("setting", "value"),
    [
        ("timestep", 0.0),
        ("timestep", 0.5),
        ("timestep", float("nan")),
        ("snapshot_rate", 0.5),
        ("snapshot_rate", 1000.0),
        ("max_players", 0),
        ("max_players", 65),
        ("resume_s", -1.0),
        ("resume_s", float("inf")),
    ],
)
def test_room_settings_out_of_range(setting: str, value: float) -> None:
    with pytest.raises(ConfigError, match=setting):
        RoomConfig.from_dict({setting: value})


def test_the_snapshot_rate_cannot_exceed_the_physics_rate() -> None:
    with pytest.raises(ConfigError, match="physics rate"):
        RoomConfig(timestep=0.01, snapshot_rate=200.0)
    assert RoomConfig(timestep=0.01, snapshot_rate=100.0).snapshot_rate == 100.0
