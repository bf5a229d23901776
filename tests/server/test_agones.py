"""The server as an Agones GameServer: Ready, Health, the room List, the player Counter and
Shutdown, over the SDK's local REST port.

Two sidecars: Agones' own `sdk-server` in local mode where a binary is at hand
(AGONES_SDK_SERVER, or `sdk-server` on PATH), and everywhere a loopback HTTP server that
answers the paths and bodies of the SDK's published REST definition (sdk.swagger.json,
beta.swagger.json) as the local sdk-server does, and records every call.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import pytest

from pliant.server.agones import PLAYERS_COUNTER, ROOMS_LIST, AgonesSettings
from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.shared.errors import ConfigError

ADMIN = {"X-Admin-Key": "admin-key-for-tests"}


class Sidecar(ThreadingHTTPServer):
    """The SDK's REST surface on loopback, with a GameServer's state like the local
    sdk-server's: state, a List `rooms` and a Counter `players` (capacities as the Fleet
    declares them), and every call in `calls` (method, path, body)."""

    daemon_threads = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.state = "Scheduled"
        self.lists: dict[str, dict[str, Any]] = {ROOMS_LIST: {"capacity": 16, "values": []}}
        self.counters: dict[str, dict[str, int]] = {PLAYERS_COUNTER: {"count": 0, "capacity": 64}}
        self.calls: list[tuple[str, str, Any]] = []
        self.changed = threading.Condition()
        self.thread = threading.Thread(target=self.serve_forever, daemon=True)
        self.thread.start()

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def wait(self, predicate: Callable[[], bool], what: str, timeout: float = 30.0) -> None:
        """Until `predicate` holds over the recorded calls and state (woken by each call)."""
        with self.changed:
            if not self.changed.wait_for(predicate, timeout):
                raise AssertionError(f"timed out waiting for {what}; calls: {self.calls[-8:]}")

    def count(self, method: str, path: str) -> int:
        return sum(1 for m, p, _ in self.calls if (m, p) == (method, path))

    def close(self) -> None:
        self.shutdown()
        self.server_close()


class _Handler(BaseHTTPRequestHandler):
    server: Sidecar

    def log_message(self, format: str, *args: Any) -> None:
        pass

    def _reply(self, status: int, body: Any) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _handle(self, method: str) -> None:
        raw = self.rfile.read(int(self.headers.get("Content-Length") or 0))
        try:
            body = json.loads(raw) if raw else None
        except json.JSONDecodeError:
            return self._reply(400, {"error": "body is not JSON"})
        gs = self.server
        with gs.changed:
            gs.calls.append((method, self.path, body))
            status, reply = self._route(method, self.path, body)
            gs.changed.notify_all()
        self._reply(status, reply)

    def _route(self, method: str, path: str, body: Any) -> tuple[int, Any]:
        gs = self.server
        simple = {"/ready": "Ready", "/shutdown": "Shutdown", "/health": None}
        if method == "POST" and path in simple:
            if body != {}:  # sdkEmpty
                return 400, {"error": f"{path} takes an empty object, got {body!r}"}
            if simple[path]:
                gs.state = simple[path]  # type: ignore[assignment]
            return 200, {}
        if method == "GET" and path == "/gameserver":
            return 200, {"status": {"state": gs.state, "lists": gs.lists, "counters": gs.counters}}
        if path.startswith("/v1beta1/counters/") and method == "PATCH":
            name = path.rsplit("/", 1)[1]
            if name not in gs.counters or not isinstance(body, dict):
                return 404, {"error": f"no counter {name!r}"}
            count = int(body["count"])  # int64: a string in JSON
            if not 0 <= count <= gs.counters[name]["capacity"]:
                return 400, {"error": "count out of range"}
            gs.counters[name]["count"] = count
            return 200, {"name": name, **gs.counters[name]}
        if path.startswith("/v1beta1/lists/") and method == "POST" and ":" in path:
            name, op = path.removeprefix("/v1beta1/lists/").split(":", 1)
            if name not in gs.lists or not isinstance(body, dict) or "value" not in body:
                return 400, {"error": f"bad list call {path} {body!r}"}
            values: list[str] = gs.lists[name]["values"]
            if op == "addValue":
                if body["value"] in values:  # Agones' own words (the gateway's code varies)
                    return 500, {"error": f"already exists. Value: {body['value']} in {name}"}
                if len(values) >= gs.lists[name]["capacity"]:
                    return 400, {"error": "list is full"}
                values.append(body["value"])
            elif op == "removeValue":
                if body["value"] not in values:
                    return 500, {"error": f"not found. Value: {body['value']} not in {name}"}
                values.remove(body["value"])
            else:
                return 404, {"error": f"no operation {op!r}"}
            return 200, {"name": name, **gs.lists[name]}
        return 404, {"error": f"no route {method} {path}"}

    def do_GET(self) -> None:
        self._handle("GET")

    def do_POST(self) -> None:
        self._handle("POST")

    def do_PATCH(self) -> None:
        self._handle("PATCH")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def sidecar() -> Iterator[Sidecar]:
    sc = Sidecar()
    yield sc
    sc.close()


def agones_server(monkeypatch: pytest.MonkeyPatch, sdk_port: int) -> BackgroundServer:
    monkeypatch.setenv("PLIANT_AGONES", "1")
    monkeypatch.setenv("AGONES_SDK_HTTP_PORT", str(sdk_port))
    port = free_port()
    cfg = ServerConfig.load(environ={"PLIANT_ADMIN_KEY": ADMIN["X-Admin-Key"]}, port=port)
    return BackgroundServer(cfg, port=port)


def test_settings_from_the_environment() -> None:
    assert AgonesSettings.from_environ({}) is None
    assert AgonesSettings.from_environ({"PLIANT_AGONES": "0"}) is None
    on = AgonesSettings.from_environ({"PLIANT_AGONES": "1"})
    assert on is not None and on.port == 9358
    s = AgonesSettings.from_environ({"PLIANT_AGONES": "true", "AGONES_SDK_HTTP_PORT": "59358"})
    assert s is not None and s.port == 59358
    with pytest.raises(ConfigError, match="AGONES_SDK_HTTP_PORT"):
        AgonesSettings.from_environ({"PLIANT_AGONES": "1", "AGONES_SDK_HTTP_PORT": "x"})
    with pytest.raises(ConfigError, match="PLIANT_AGONES"):
        AgonesSettings.from_environ({"PLIANT_AGONES": "maybe"})


def test_without_agones_no_sdk_call(
    sidecar: Sidecar, monkeypatch: pytest.MonkeyPatch, wire: SimpleNamespace
) -> None:
    monkeypatch.setenv("AGONES_SDK_HTTP_PORT", str(sidecar.port))
    monkeypatch.delenv("PLIANT_AGONES", raising=False)
    with BackgroundServer(ServerConfig()) as bg:
        assert httpx.get(bg.url + "/healthz").status_code == 200
    assert sidecar.calls == []


def test_lifecycle_against_the_rest_definition(
    sidecar: Sidecar,
    monkeypatch: pytest.MonkeyPatch,
    wire: SimpleNamespace,
    hello: Callable[..., Any],
) -> None:
    bg = agones_server(monkeypatch, sidecar.port)
    with bg:
        # Ready comes after the room list is published and the server answers.
        sidecar.wait(lambda: sidecar.state == "Ready", "Ready")
        ready_at = sidecar.calls.index(("POST", "/ready", {}))
        added = [c for c in sidecar.calls[:ready_at] if c[1] == "/v1beta1/lists/rooms:addValue"]
        assert added == [("POST", "/v1beta1/lists/rooms:addValue", {"value": "demo"})]
        assert httpx.get(bg.url + "/healthz").status_code == 200
        sidecar.wait(lambda: sidecar.count("POST", "/health") >= 2, "two health pings")

        # Rooms made and deleted through the REST API show in the list; one that the
        # allocation placed here (it adds the name to the List first) stays listed once.
        rooms = sidecar.lists[ROOMS_LIST]["values"]
        with sidecar.changed:
            rooms.append("placed")
        with httpx.Client(base_url=bg.url, timeout=30.0) as http:
            for name in ("lobby", "placed"):
                r = http.post("/rooms", json={"name": name, "scene": "empty"}, headers=ADMIN)
                assert r.status_code == 201, r.text
            add = "/v1beta1/lists/rooms:addValue"
            sidecar.wait(lambda: ("POST", add, {"value": "placed"}) in sidecar.calls, "placed")
            sidecar.wait(lambda: sorted(rooms) == ["demo", "lobby", "placed"], "lobby listed")
            assert http.delete("/rooms/placed", headers=ADMIN).status_code == 204

            # A player in a room counts.
            async def one_player() -> None:
                peer = await wire.Peer.open(bg.ws_url("lobby"))
                await peer.join(hello("ada"))
                await wire.until(
                    lambda: sidecar.counters[PLAYERS_COUNTER]["count"] == 1, 30.0, "1 player"
                )
                await peer.leave()
                await wire.until(
                    lambda: sidecar.counters[PLAYERS_COUNTER]["count"] == 0, 30.0, "0 players"
                )

            wire.run(one_player(), timeout=60.0)
            assert http.delete("/rooms/lobby", headers=ADMIN).status_code == 204
            sidecar.wait(lambda: rooms == ["demo"], "lobby unlisted")
            patches = [c for c in sidecar.calls if c[0] == "PATCH"]
            assert ("PATCH", "/v1beta1/counters/players", {"name": "players", "count": "1"}) in (
                patches
            )

        # A room whose physics stopped: no more health pings, so Agones marks it Unhealthy.
        bg.server.hubs["demo"].room.stop()
        with sidecar.changed:
            pings = sidecar.count("POST", "/health")
        period = AgonesSettings().health_period_s
        time.sleep(3 * period)  # an absence of calls: nothing to wait on but time
        assert sidecar.count("POST", "/health") <= pings + 1
    # Draining: Shutdown, and no health ping after it.
    assert sidecar.state == "Shutdown"
    after = sidecar.calls[sidecar.calls.index(("POST", "/shutdown", {})) :]
    assert ("POST", "/health", {}) not in after[1:]


def test_sidecar_down_does_not_stop_the_server(
    monkeypatch: pytest.MonkeyPatch, wire: SimpleNamespace
) -> None:
    with agones_server(monkeypatch, free_port()) as bg:
        r = httpx.get(bg.url + "/healthz", timeout=10.0)
        assert r.status_code == 200
        assert httpx.get(bg.url + "/rooms", timeout=10.0).json()[0]["name"] == "demo"


def sdk_server_binary() -> str | None:
    path = os.environ.get("AGONES_SDK_SERVER") or shutil.which("sdk-server")
    return path if path and Path(path).is_file() else None


#: The local sdk-server takes the Lists and Counters from the GameServer's status (in a
#: cluster Agones' controller copies them there from the spec, as the Fleet declares).
GAMESERVER = {
    "apiVersion": "agones.dev/v1",
    "kind": "GameServer",
    "metadata": {"name": "pliant-local"},
    "spec": {
        "lists": {ROOMS_LIST: {"capacity": 16}},
        "counters": {PLAYERS_COUNTER: {"count": 0, "capacity": 64}},
    },
    "status": {
        "state": "Scheduled",
        "lists": {ROOMS_LIST: {"capacity": 16, "values": []}},
        "counters": {PLAYERS_COUNTER: {"count": 0, "capacity": 64}},
    },
}


@pytest.mark.skipif(
    sdk_server_binary() is None,
    reason="no Agones sdk-server binary: set AGONES_SDK_SERVER to one (Agones' cmd/sdk-server)",
)
def test_lifecycle_against_agones_sdk_server(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    wire: SimpleNamespace,
    hello: Callable[..., Any],
) -> None:
    binary = sdk_server_binary()
    assert binary is not None
    gs_file = tmp_path / "gameserver.json"
    gs_file.write_text(json.dumps(GAMESERVER))
    http_port, grpc_port = free_port(), free_port()
    log = (tmp_path / "sdk-server.log").open("w")
    proc = subprocess.Popen(
        [binary, "--local", f"--file={gs_file}", "--address=127.0.0.1",
         f"--http-port={http_port}", f"--grpc-port={grpc_port}"],
        stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    sdk = f"http://127.0.0.1:{http_port}"
    try:

        def status() -> dict[str, Any]:
            s: dict[str, Any] = httpx.get(sdk + "/gameserver", timeout=10.0).json()["status"]
            return s

        def until(pred: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
            deadline = time.monotonic() + 60.0
            while True:
                with_status = None
                with contextlib.suppress(httpx.HTTPError):
                    with_status = status()
                if with_status is not None and pred(with_status):
                    return with_status
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise AssertionError(
                        f"no {what}: {with_status}; sdk-server said: "
                        + (tmp_path / "sdk-server.log").read_text()[-2000:]
                    )
                time.sleep(0.05)

        until(lambda s: True, "the sdk-server's REST gateway")
        with agones_server(monkeypatch, http_port) as bg:
            s = until(lambda s: s["state"] == "Ready", "Ready")
            assert s["lists"][ROOMS_LIST]["values"] == ["demo"]
            with httpx.Client(base_url=bg.url, timeout=30.0) as http:
                r = http.post("/rooms", json={"name": "lobby", "scene": "empty"}, headers=ADMIN)
                assert r.status_code == 201, r.text
                until(
                    lambda s: sorted(s["lists"][ROOMS_LIST]["values"]) == ["demo", "lobby"],
                    "lobby listed",
                )

                def players(s: dict[str, Any]) -> int:
                    return int(s["counters"][PLAYERS_COUNTER].get("count", 0))  # int64: text

                async def one_player() -> None:
                    peer = await wire.Peer.open(bg.ws_url("lobby"))
                    await peer.join(hello("ada"))
                    await asyncio.to_thread(until, lambda s: players(s) == 1, "1 player")
                    await peer.leave()
                    await asyncio.to_thread(until, lambda s: players(s) == 0, "0 players")

                wire.run(one_player(), timeout=120.0)
                assert http.delete("/rooms/lobby", headers=ADMIN).status_code == 204
                until(lambda s: s["lists"][ROOMS_LIST]["values"] == ["demo"], "lobby unlisted")
        until(lambda s: s["state"] == "Shutdown", "Shutdown")
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()
