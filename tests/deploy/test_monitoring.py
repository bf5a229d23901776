"""deploy/monitoring/: the Prometheus configs and the Grafana dashboard of the room metrics.

The dashboard asks for the metrics the server really exposes (its own /metrics text),
and shows every per-room one; the Prometheus configs pass `promtool check config` and
the dashboard's queries parse as PromQL (`promtool check rules`), where promtool is
installed (Debian: prometheus).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from pliant.server.gcwatch import GcPauses
from pliant.server.metrics import RoomMetrics, render

MONITORING = Path(__file__).resolve().parents[2] / "deploy" / "monitoring"
DASHBOARD = MONITORING / "grafana" / "dashboards" / "pliant-rooms.json"
PROMTOOL = shutil.which("promtool")
needs_promtool = pytest.mark.skipif(
    PROMTOOL is None, reason="no promtool (Debian: apt-get install prometheus)"
)


def dashboard() -> dict[str, Any]:
    d: dict[str, Any] = json.loads(DASHBOARD.read_text())
    return d


def exprs() -> list[str]:
    return [t["expr"] for p in dashboard()["panels"] for t in p["targets"]]


def server_families() -> dict[str, bool]:
    """The server's metric families -> whether they are per room, from its own output."""
    text = render([("r", RoomMetrics())], GcPauses())
    fams = re.findall(r"^# TYPE (\S+) ", text, re.M)
    return {f: f'{f}{{room="r"' in text or f'{f}_bucket{{room="r"' in text for f in fams}


def queried(expr: str) -> set[str]:
    names = set(re.findall(r"\bpliant_\w+", expr))
    return {re.sub(r"_(bucket|sum|count)$", "", n) for n in names}


def test_the_dashboard_asks_for_metrics_the_server_has() -> None:
    fams = server_families()
    for e in exprs():
        assert queried(e), f"{e!r} asks for no pliant metric"
        assert queried(e) <= set(fams), f"{e!r}: the server has no {queried(e) - set(fams)}"


def test_the_dashboard_shows_every_room_metric() -> None:
    fams = server_families()
    shown = set().union(*(queried(e) for e in exprs()))
    assert {f for f, per_room in fams.items() if per_room} <= shown


def test_the_dashboard_uses_the_provisioned_data_source() -> None:
    d = dashboard()
    ds = yaml.safe_load(
        (MONITORING / "grafana/provisioning/datasources/prometheus.yaml").read_text()
    )
    uid = ds["datasources"][0]["uid"]
    ids = [p["id"] for p in d["panels"]]
    assert len(ids) == len(set(ids))
    for p in d["panels"]:
        assert p["datasource"]["uid"] == uid
        assert all(t["datasource"]["uid"] == uid for t in p["targets"])


def test_prometheus_scrapes_the_server_port() -> None:
    for name in ("prometheus.yml", "prometheus.host.yml"):
        cfg = yaml.safe_load((MONITORING / name).read_text())
        (job,) = cfg["scrape_configs"]
        assert job["metrics_path"] == "/metrics"
        (target,) = job["static_configs"][0]["targets"]
        assert target.endswith(":8000")  # the image's PLIANT_PORT


@needs_promtool
@pytest.mark.parametrize("name", ["prometheus.yml", "prometheus.host.yml"])
def test_promtool_checks_the_config(name: str) -> None:
    assert PROMTOOL is not None
    r = subprocess.run(
        [PROMTOOL, "check", "config", str(MONITORING / name)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout + r.stderr


@needs_promtool
def test_the_dashboard_queries_are_promql(tmp_path: Path) -> None:
    assert PROMTOOL is not None
    rules = {
        "groups": [
            {
                "name": "dashboard",
                "rules": [{"record": f"dashboard:q{i}", "expr": e} for i, e in enumerate(exprs())],
            }
        ]
    }
    f = tmp_path / "rules.yml"
    f.write_text(yaml.safe_dump(rules))
    r = subprocess.run([PROMTOOL, "check", "rules", str(f)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    # promtool is real: a broken query fails.
    f.write_text(yaml.safe_dump({"groups": [{"name": "x", "rules": [
        {"record": "x:y", "expr": "rate(pliant_players[1m]"}]}]}))  # fmt: skip
    assert subprocess.run([PROMTOOL, "check", "rules", str(f)], capture_output=True).returncode
