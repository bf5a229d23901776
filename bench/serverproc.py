"""A real `pliant server` in a child process, on a free loopback port.

The launcher of `pliant bench room` (the product's own benchmark: a server process and
bot clients, as a deployment has them); the integration and page tests reuse it rather
than keep a second copy, so that what they test is started the way the benchmark starts
it. It waits for the event that the server is up (its /healthz answers) or gone (the
process exited), and gives back everything it opened on every path."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """`with ServerProcess() as srv:` starts the server and waits for /healthz; srv.url, srv.ws."""

    def __init__(
        self,
        config: dict[str, Any] | None = None,
        env: dict[str, str] | None = None,
        timeout: float = 300.0,  # a guard against a hung start, not a guess at its length
    ) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws = f"ws://127.0.0.1:{self.port}"
        self._config = {"rooms": {}, **(config or {})}
        self._env = env
        self._timeout = timeout
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: BinaryIO | None = None
        self._dir = tempfile.TemporaryDirectory(prefix="pliant-server-")

    def __enter__(self) -> ServerProcess:
        try:
            self._start()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _start(self) -> None:
        cfg = Path(self._dir.name) / "server.json"
        cfg.write_text(json.dumps(self._config))
        env = {**os.environ, **(self._env or {})}
        self._log = open(Path(self._dir.name) / "server.log", "wb")  # noqa: SIM115 (closed in __exit__)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "pliant.cli.main",
                "server",
                "--port",
                str(self.port),
                "--config",
                str(cfg),
                "--log-level",
                "warning",
            ],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=env,
        )
        deadline = time.monotonic() + self._timeout
        with httpx.Client(timeout=5.0) as http:
            while time.monotonic() < deadline:
                if self.proc.poll() is not None:
                    raise RuntimeError(
                        f"the server exited with {self.proc.returncode}: {self.log()}"
                    )
                try:
                    if http.get(f"{self.url}/healthz").status_code == 200:
                        return
                except httpx.HTTPError:
                    pass
                time.sleep(0.1)
        raise RuntimeError(f"the server did not answer /healthz in {self._timeout} s: {self.log()}")

    def log(self) -> str:
        try:
            return (Path(self._dir.name) / "server.log").read_text()[-3000:]
        except OSError:
            return ""

    def create_room(
        self,
        name: str,
        scene: str = "empty",
        spawns: list[tuple[float, float, float]] | None = None,
        config: dict[str, Any] | None = None,
        admin_key: str | None = None,
    ) -> dict[str, Any]:
        headers = {"X-Admin-Key": admin_key} if admin_key else {}
        body: dict[str, Any] = {"name": name, "scene": scene, "config": config or {}}
        if spawns is not None:
            body["spawns"] = [list(s) for s in spawns]
        r = httpx.post(f"{self.url}/rooms", json=body, headers=headers, timeout=30.0)
        r.raise_for_status()
        result: dict[str, Any] = r.json()
        return result

    def metric(self, name: str) -> float:
        """One unlabelled sample of /metrics (e.g. pliant_gc_pause_seconds_count)."""
        r = httpx.get(f"{self.url}/metrics", timeout=10.0)
        r.raise_for_status()
        for line in r.text.splitlines():
            key, _, value = line.partition(" ")
            if key == name:
                return float(value)
        raise KeyError(f"/metrics has no sample {name!r}")

    def room(self, name: str) -> dict[str, Any]:
        r = httpx.get(f"{self.url}/rooms/{name}", timeout=10.0)
        r.raise_for_status()
        result: dict[str, Any] = r.json()
        return result

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._log is not None:
            self._log.close()
        self._dir.cleanup()
