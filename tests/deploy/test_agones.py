"""deploy/agones/: the Fleet, FleetAutoscaler and GameServerAllocation.

Always: the manifests agree with the server they run (the List and Counter names the
server publishes, the capacities its config allows, its port and settings). Where the
Agones sources are at hand (the Go module, `go mod download agones.dev/agones@VERSION`,
in the module cache, or a checkout named by AGONES_SOURCE): the Fleet and the
FleetAutoscaler against Agones' CRD schemas (install/yaml/install.yaml), and the
allocation's fields against the allocation API's Go types.
"""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml

from pliant.server.agones import PLAYERS_COUNTER, ROOMS_LIST, AgonesSettings
from pliant.server.config import ServerConfig

AGONES = Path(__file__).resolve().parents[2] / "deploy" / "agones"


def manifests() -> dict[str, dict[str, Any]]:
    """Every object in deploy/agones/*.yaml by kind."""
    out: dict[str, dict[str, Any]] = {}
    for f in sorted(AGONES.glob("*.yaml")):
        for doc in yaml.safe_load_all(f.read_text()):
            assert doc["kind"] not in out, f"two {doc['kind']} in deploy/agones"
            out[doc["kind"]] = doc
    return out


M = manifests()
FLEET, AUTOSCALER, ALLOCATION = M["Fleet"], M["FleetAutoscaler"], M["GameServerAllocation"]


def server_config(tmp_path: Path) -> ServerConfig:
    f = tmp_path / "server.json"
    f.write_text(M["ConfigMap"]["data"]["server.json"])
    return ServerConfig.load(f, environ={})


def test_the_fleet_declares_what_the_server_publishes(tmp_path: Path) -> None:
    gs = FLEET["spec"]["template"]["spec"]
    cfg = server_config(tmp_path)
    assert cfg.rooms == ()  # the allocations place the rooms
    assert gs["lists"][ROOMS_LIST]["capacity"] == cfg.max_rooms
    assert gs["counters"][PLAYERS_COUNTER]["capacity"] == cfg.max_rooms * cfg.room.max_players
    # Health: the server pings more often than Agones' period.
    assert AgonesSettings().health_period_s < gs["health"]["periodSeconds"]


def test_the_fleet_runs_the_server_with_agones_on() -> None:
    gs = FLEET["spec"]["template"]["spec"]
    (c,) = gs["template"]["spec"]["containers"]
    assert gs["container"] == c["name"]
    env = {e["name"]: e.get("value") for e in c["env"]}
    settings = AgonesSettings.from_environ({k: v for k, v in env.items() if v is not None})
    assert settings is not None and settings.port == 9358  # the sidecar's default
    port = gs["ports"][0]["containerPort"]
    cmd = c["command"]
    assert cmd[:2] == ["pliant", "server"]
    assert int(cmd[cmd.index("--port") + 1]) == port == int(env["PLIANT_PORT"] or 0)
    assert cmd[cmd.index("--config") + 1].startswith(c["volumeMounts"][0]["mountPath"] + "/")
    assert FLEET["spec"]["template"]["metadata"]["annotations"]["prometheus.io/port"] == str(port)


def test_the_autoscaler_scales_the_fleet_on_room_slots() -> None:
    spec = AUTOSCALER["spec"]
    assert spec["fleetName"] == FLEET["metadata"]["name"]
    pol = spec["policy"]
    assert pol["type"] == "List" and pol["list"]["key"] == ROOMS_LIST
    per_server = FLEET["spec"]["template"]["spec"]["lists"][ROOMS_LIST]["capacity"]
    lst = pol["list"]
    assert 0 < lst["bufferSize"] <= lst["minCapacity"] <= lst["maxCapacity"]
    assert lst["maxCapacity"] % per_server == 0


def test_the_allocation_finds_the_room_first_then_capacity() -> None:
    spec = ALLOCATION["spec"]
    first, *rest = spec["selectors"]
    fleet = FLEET["metadata"]["name"]
    for s in spec["selectors"]:
        assert s["matchLabels"] == {"agones.dev/fleet": fleet}
    assert first["lists"] == {ROOMS_LIST: {"containsValue": "ROOM"}}
    assert first["gameServerState"] == "Allocated"
    assert rest and all(s["lists"][ROOMS_LIST]["minAvailable"] >= 1 for s in rest)
    assert rest[-1]["gameServerState"] == "Ready"  # a fresh server last
    assert spec["lists"] == {ROOMS_LIST: {"addValues": ["ROOM"]}}


def agones_source() -> Path | None:
    """An Agones module or checkout: AGONES_SOURCE, else the newest in Go's module cache."""
    candidates: list[Path] = []
    if os.environ.get("AGONES_SOURCE"):
        candidates.append(Path(os.environ["AGONES_SOURCE"]))
    go = shutil.which("go")
    if go:
        cache = subprocess.run([go, "env", "GOMODCACHE"], capture_output=True, text=True)
        root = Path(cache.stdout.strip()) / "agones.dev"
        candidates += sorted(root.glob("agones@v*"), reverse=True)
    return next((c for c in candidates if (c / "install/yaml/install.yaml").is_file()), None)


SOURCE = agones_source()
needs_agones = pytest.mark.skipif(
    SOURCE is None,
    reason="no Agones sources: `go mod download agones.dev/agones@VERSION` or AGONES_SOURCE="
    "a checkout (the Go module proxy here refuses agones.dev/agones)",
)


@functools.cache
def crd_schema(name: str) -> dict[str, Any]:
    assert SOURCE is not None
    text = (SOURCE / "install/yaml/install.yaml").read_text()
    for doc in yaml.load_all(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)):
        if (
            doc
            and doc.get("kind") == "CustomResourceDefinition"
            and doc["metadata"]["name"] == name
        ):
            (version,) = [v for v in doc["spec"]["versions"] if v["name"] == "v1"]
            schema: dict[str, Any] = version["schema"]["openAPIV3Schema"]
            return schema
    raise AssertionError(f"no CRD {name} in {SOURCE}")


#: What every Kubernetes object has, declared or not by its CRD's schema.
TOP = ("apiVersion", "kind", "metadata")


def unknown_fields(schema: dict[str, Any], obj: Any, path: str = "") -> list[str]:
    """Fields the schema does not know, as `kubectl apply --validate=strict` refuses them
    (the API server would drop them silently)."""
    if schema.get("x-kubernetes-preserve-unknown-fields"):
        return []
    out: list[str] = []
    if isinstance(obj, dict):
        props = schema.get("properties")
        extra = schema.get("additionalProperties")
        for k, v in obj.items():
            if props is not None and k in props:
                out += unknown_fields(props[k], v, f"{path}/{k}")
            elif isinstance(extra, dict):
                out += unknown_fields(extra, v, f"{path}/{k}")
            elif props is not None and path != "/metadata" and not (path == "" and k in TOP):
                out.append(f"{path}/{k}")
    elif isinstance(obj, list) and isinstance(schema.get("items"), dict):
        for i, v in enumerate(obj):
            out += unknown_fields(schema["items"], v, f"{path}/{i}")
    return out


def openapi_errors(schema: dict[str, Any], obj: dict[str, Any]) -> list[str]:
    """Errors of `obj` against an OpenAPI v3 structural schema (its JSON Schema subset,
    plus no field it does not declare)."""
    v = jsonschema.Draft7Validator(schema)
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in v.iter_errors(obj)]
    return errors + [f"{p}: unknown field" for p in unknown_fields(schema, obj)]


@needs_agones
@pytest.mark.parametrize(
    ("kind", "crd"),
    [
        ("Fleet", "fleets.agones.dev"),
        ("FleetAutoscaler", "fleetautoscalers.autoscaling.agones.dev"),
    ],
)
def test_manifests_match_the_agones_crds(kind: str, crd: str) -> None:
    obj = M[kind]
    schema = crd_schema(crd)
    assert openapi_errors(schema, obj) == []
    # The schema is real: a misspelt field or a wrong type is caught.
    broken = json.loads(json.dumps(obj))
    broken["spec"]["fleetName" if kind == "FleetAutoscaler" else "replicas"] = {"x": 1}
    assert openapi_errors(schema, broken)
    misspelt = json.loads(json.dumps(obj))
    misspelt["spec"]["polcy" if kind == "FleetAutoscaler" else "shceduling"] = "Packed"
    assert openapi_errors(schema, misspelt)


def json_tags(go_file: Path) -> set[str]:
    return set(re.findall(r'json:"([A-Za-z]+)[,"]', go_file.read_text()))


@needs_agones
def test_the_allocation_uses_fields_of_the_allocation_api() -> None:
    assert SOURCE is not None
    known = json_tags(SOURCE / "pkg/apis/allocation/v1/gameserverallocation.go")
    known |= json_tags(SOURCE / "pkg/apis/agones/v1/common.go")  # Priority
    known |= {"apiVersion", "kind", "metadata", "generateName", "matchLabels"}  # Kubernetes'

    def keys(x: Any, under: str = "") -> set[str]:
        if isinstance(x, dict):
            out = set()
            for k, v in x.items():
                # the keys of these maps are names (of labels, Lists, Counters), not fields
                if under not in ("matchLabels", "lists", "counters"):
                    out.add(k)
                out |= keys(v, k)
            return out
        if isinstance(x, list):
            return set().union(*(keys(v, under) for v in x)) if x else set()
        return set()

    assert keys(ALLOCATION) - known == set()
    assert ALLOCATION["apiVersion"] == "allocation.agones.dev/v1"
