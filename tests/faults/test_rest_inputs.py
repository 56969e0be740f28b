"""Malformed REST input gets a 4xx with a reason, never a 500 (issue 13, item 6).

Each case reproduces a request of the attack that got a 500 (or was accepted and then killed the
recorder): ids >= 2**63 on every route with an integer id, NaN / Infinity / 1e400 bodies on
``/api/station/*``, negative and oversized seeds, a 100,000-character episode id, extras nested
400 deep. The service is the whole app (``server.lab.app.create_app``) around a real station on
the fake adapter, so the station router, the lab routers and the app's handlers all take part.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, get_args
from urllib.parse import quote

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute, iter_route_contexts
from fastapi.testclient import TestClient

from robot_adapters.fake import FakeAdapter
from server.core.episode_reader import read_episode
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.settings import ServerSettings, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

STAFF = "staff-token-for-the-fault-tests-0123"
AUTH = {"Authorization": f"Bearer {STAFF}"}
INT64_MAX = 2**63 - 1


class Service:
    def __init__(self, client: TestClient, station: Station, var_dir: Path) -> None:
        self.client = client
        self.station = station
        self.var_dir = var_dir


def _app(var_dir: Path, holder: list[Station]) -> FastAPI:
    def factory(observer: TickObserver) -> Station:
        config = StationConfig(recorder_dir=var_dir / "episodes")
        station = Station(config, FakeAdapter(), ScriptedPolicy(), observer=observer)
        holder.append(station)
        return station

    return create_app(ServerSettings(var_dir=var_dir, staff_token=STAFF), factory)


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    holder: list[Station] = []
    app = _app(tmp_path / "var", holder)
    with TestClient(app, headers=AUTH, raise_server_exceptions=False) as client:
        yield Service(client, holder[0], tmp_path / "var")


def refused(response: Any, code: int = 422) -> Any:
    """The response is ``code`` with a JSON reason (never a 500, never an echo of the input)."""
    assert response.status_code == code, (response.status_code, response.text[:500])
    detail = response.json()["detail"]
    assert detail, response.text
    return detail


def _int_id_params() -> list[tuple[str, str, str, str]]:
    """(method, path, parameter, "path" | "query") for every integer id parameter of every route."""
    app = _app(Path("unused-var"), [])
    found = []
    for context in iter_route_contexts(app.routes):
        route = context.original_route
        if not isinstance(route, APIRoute) or context.path is None:
            continue
        for where, params in (("path", route.dependant.path_params), ("query", route.dependant.query_params)):
            for param in params:
                annotation = param.field_info.annotation
                types = get_args(annotation) or (annotation,)
                if int in types and param.name.endswith("_id"):
                    found.extend(
                        (method, context.path, param.name, where) for method in sorted(route.methods)
                    )
    return found


INT_ID_PARAMS = _int_id_params()


def test_the_route_walk_finds_the_id_routes() -> None:
    paths = {path for _, path, _, _ in INT_ID_PARAMS}
    assert len(INT_ID_PARAMS) >= 18 and "/api/jobs/{job_id}" in paths and "/api/episodes" in paths


def _participant_auth(service: Service) -> dict[str, str]:
    """A real participant's token: participant routes answer 401 to anyone else (staff included)
    before they look at their parameters, so the ids are checked as a participant sends them."""
    study = service.client.post(
        "/api/studies",
        json={
            "name": "ids",
            "task": "lift",
            "methods": ["blendagger"],
            "policies": [{"label": "base"}],
            "trials_per_set": 1,
            "consent_text": "I agree.",
            "consent_version": "v1",
        },
    )
    assert study.status_code == 201, study.text
    created = service.client.post(f"/api/studies/{study.json()['id']}/participants", json={"pseudonym": "P1"})
    assert created.status_code == 201, created.text
    return {"Authorization": f"Bearer {created.json()['token']}"}


@pytest.mark.parametrize("value", [2**63, 2**64, -1, 0])
@pytest.mark.parametrize(("method", "path", "name", "where"), INT_ID_PARAMS, ids=str)
def test_integer_ids_out_of_range_are_422_naming_the_parameter(
    service: Service, method: str, path: str, name: str, where: str, value: int
) -> None:
    url = path
    for part in path.split("{")[1:]:
        param = part.split("}")[0]
        url = url.replace(f"{{{param}}}", str(value) if (where, param) == ("path", name) else "1")
    params = {name: value} if where == "query" else None
    body = {} if method in ("POST", "PUT", "PATCH") else None
    headers = _participant_auth(service) if path.startswith("/api/participant/") else None
    response = service.client.request(method, url, params=params, json=body, headers=headers)
    detail = refused(response)
    assert any(isinstance(e, dict) and e.get("loc", [None])[-1] == name for e in detail), detail


def test_every_integer_in_the_openapi_is_bounded_to_int64(service: Service) -> None:
    """The class: no integer parameter or body field reaches SQL unbounded."""
    spec = service.client.get("/openapi.json").json()
    components = spec.get("components", {}).get("schemas", {})
    unbounded: list[str] = []

    def walk(schema: Any, where: str, seen: frozenset[str]) -> None:
        if not isinstance(schema, dict):
            return
        ref = schema.get("$ref")
        if isinstance(ref, str):
            name = ref.rsplit("/", 1)[-1]
            if name not in seen:
                walk(components[name], f"{where}->{name}", seen | {name})
            return
        if schema.get("type") == "integer":
            high = schema.get("maximum", schema.get("exclusiveMaximum"))
            low = schema.get("minimum", schema.get("exclusiveMinimum"))
            if high is None or low is None or high > INT64_MAX or low < -(2**63):
                unbounded.append(where)
        for key in ("anyOf", "oneOf", "allOf"):
            for item in schema.get(key, []):
                walk(item, where, seen)
        for name, item in schema.get("properties", {}).items():
            walk(item, f"{where}.{name}", seen)
        walk(schema.get("items"), f"{where}[]", seen)
        walk(schema.get("additionalProperties"), f"{where}{{}}", seen)

    for path, operations in spec["paths"].items():
        for method, operation in operations.items():
            for param in operation.get("parameters", []):
                walk(param.get("schema"), f"{method.upper()} {path} {param['name']}", frozenset())
            for media in operation.get("requestBody", {}).get("content", {}).values():
                walk(media.get("schema"), f"{method.upper()} {path} body", frozenset())
    assert not unbounded, unbounded


def test_offset_beyond_int64_is_422(service: Service) -> None:
    refused(service.client.get("/api/episodes", params={"offset": 2**63}))


# ------------------------------------------------------------------------- non-finite JSON

NON_FINITE_STATION_BODIES = [
    ("/api/station/episode/start", '{"seed": NaN}'),
    ("/api/station/episode/start", '{"seed": Infinity}'),
    ("/api/station/episode/start", '{"seed": -Infinity}'),
    ("/api/station/episode/start", '{"seed": 1e400}'),
    ("/api/station/episode/start", '{"metadata": {"x": NaN}}'),
    ("/api/station/episode/start", '{"metadata": {"x": [1, 1e400]}}'),
    ("/api/station/episode/start", '{"episode_id": Infinity}'),
    ("/api/station/mode", '{"mode": NaN}'),
    ("/api/station/mode", '{"mode": 1e400}'),
    ("/api/station/episode/stop", '{"reason": Infinity}'),
]


@pytest.mark.parametrize(("path", "body"), NON_FINITE_STATION_BODIES)
def test_non_finite_numbers_on_the_station_api_are_422(service: Service, path: str, body: str) -> None:
    response = service.client.post(path, content=body, headers={"content-type": "application/json"})
    detail = refused(response)
    assert "finite" in str(detail).lower() or "nan" in str(detail).lower(), detail
    assert not service.station.episode_running


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/api/sessions", '{"ttl_s": NaN}'),
        (
            "/api/experiments",
            '{"name": "e", "task": "lift", "methods": [{"mode": "teleop"}], "config": {"x": 1e400}}',
        ),
        ("/api/checkpoints", '{"path": "base", "metrics": {"loss": -Infinity}}'),
    ],
)
def test_non_finite_numbers_on_the_lab_api_are_422(service: Service, path: str, body: str) -> None:
    refused(service.client.post(path, content=body, headers={"content-type": "application/json"}))


def test_json_nested_beyond_the_parser_is_422_with_a_reason(service: Service) -> None:
    body = '{"name": "e", "config": ' + "[" * 100_000 + "]" * 100_000 + "}"
    detail = refused(
        service.client.post("/api/experiments", content=body, headers={"content-type": "application/json"})
    )
    assert "deep" in str(detail), detail


# ------------------------------------------------------------------------- seeds, ids, extras


@pytest.mark.parametrize("seed", [-1, 2**32, 2**63, 2**64])
def test_station_seed_outside_0_to_2_32_is_422(service: Service, seed: int) -> None:
    refused(service.client.post("/api/station/episode/start", json={"seed": seed}))
    assert not service.station.episode_running


def test_evaluation_seeds_must_all_fit(service: Service) -> None:
    checkpoint = service.client.post("/api/checkpoints", json={"path": "base"}).json()
    body = {"task": "lift", "n_rollouts": 10, "seed": 2**32 - 5}  # rollout 9 would use 2**32 + 4
    refused(service.client.post(f"/api/checkpoints/{checkpoint['id']}/evaluate", json=body))


@pytest.mark.parametrize(
    "episode_id",
    ["a" * 100_000, "a" * 101, "a\x00b", "a/b", "../x", ".hidden", "-lead", "", "sp ace", "é"],
    ids=["100k", "101", "nul", "slash", "dotdot", "hidden", "dash", "empty", "space", "unicode"],
)
def test_bad_episode_ids_on_the_station_api_are_422(service: Service, episode_id: str) -> None:
    refused(service.client.post("/api/station/episode/start", json={"episode_id": episode_id}))
    assert not service.station.episode_running


@pytest.mark.parametrize(
    "episode_id", ["a" * 20_000, "a\x00b", "a b", "-x"], ids=["20k", "nul", "space", "dash"]
)
def test_bad_episode_ids_in_lab_paths_are_422(service: Service, episode_id: str) -> None:
    detail = refused(service.client.get(f"/api/episodes/{quote(episode_id, safe='')}"))
    assert detail[0]["loc"] == ["path", "episode_id"], detail


def _nested(depth: int) -> dict[str, Any]:
    value: dict[str, Any] = {}
    for _ in range(depth - 1):
        value = {"a": value}
    return value


def _round(service: Service) -> int:
    experiment = service.client.post(
        "/api/experiments", json={"name": "e", "task": "lift", "methods": [{"mode": "teleop"}]}
    ).json()
    checkpoint = service.client.post("/api/checkpoints", json={"path": "base"}).json()
    lineage_id = experiment["lineages"][0]["id"]
    round_ = service.client.post(
        f"/api/lineages/{lineage_id}/rounds", json={"checkpoint_in_id": checkpoint["id"]}
    )
    assert round_.status_code == 201, round_.text
    return int(round_.json()["id"])


BAD_EXTRAS = {
    "400-deep": _nested(400),
    "18-deep": _nested(18),  # 17 maps below the top one
    "int-1e30": {"x": 10**30},
    "int-2**63": {"x": [2**63]},
    "65-KiB": {"x": "y" * 65 * 1024},
}


@pytest.mark.parametrize("extras", list(BAD_EXTRAS.values()), ids=list(BAD_EXTRAS))
def test_extras_that_msgpack_cannot_carry_are_422_everywhere(
    service: Service, extras: dict[str, Any]
) -> None:
    client = service.client
    experiment = {"name": "deep", "task": "lift", "methods": [{"mode": "teleop"}], "config": extras}
    refused(client.post("/api/experiments", json=experiment))
    refused(client.post("/api/checkpoints", json={"path": "base", "metrics": extras}))
    refused(client.post("/api/station/episode/start", json={"metadata": extras}))
    refused(client.post(f"/api/rounds/{_round(service)}/episodes", json={"metadata": extras}))
    assert not service.station.episode_running
    assert client.get("/api/experiments").status_code == 200  # nothing poisonous was stored


def test_extras_at_the_limits_are_accepted(service: Service) -> None:
    extras = {
        "deep": _nested(16),
        "big": -(2**63),
        "f": 1.5e300,
        "s": "x",
        "b": True,
        "n": None,
        "l": [1, "2"],
    }
    created = service.client.post(
        "/api/experiments",
        json={"name": "ok", "task": "lift", "methods": [{"mode": "teleop"}], "config": extras},
    )
    assert created.status_code == 201, created.text
    assert created.json()["config"] == extras


def test_recording_survives_the_malformed_requests(service: Service) -> None:
    """After every refused request above, an episode still records real ticks to its file."""
    client = service.client
    for body in (
        {"episode_id": "a\x00b"},
        {"seed": 2**64},
        {"metadata": {"x": 10**30}},
        {"metadata": _nested(400)},
    ):
        refused(client.post("/api/station/episode/start", json=body))
    started = client.post(
        "/api/station/episode/start", json={"episode_id": "valid-id_1.0", "seed": 2**32 - 1}
    )
    assert started.status_code == 200, started.text
    time.sleep(0.3)
    stopped = client.post("/api/station/episode/stop", json={"reason": "done"})
    assert stopped.status_code == 200, stopped.text
    summary = stopped.json()
    episode = read_episode(Path(summary["path"]))
    assert (
        summary["n_ticks"] > 3 and episode.n_ticks == summary["n_ticks"] and episode.header.seed == 2**32 - 1
    )


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/api/station/episode/stop", {"reason": "r" * 65}),
        ("/api/station/episode/stop", {"reason": "a\x00b"}),
        ("/api/station/episode/start", {"task": "t" * 201}),
        ("/api/station/episode/start", {"task": "lift\x00"}),
        ("/api/station/episode/start", {"unknown_field": 1}),
        ("/api/station/mode", {"mode": "m" * 100_000}),
        ("/api/experiments", {"name": "a\x00b", "task": "lift", "methods": [{"mode": "teleop"}]}),
        ("/api/sessions", {"label": "P\x0007"}),
    ],
)
def test_text_that_reaches_files_or_columns_is_bounded_and_printable(
    service: Service, path: str, body: dict[str, Any]
) -> None:
    refused(service.client.post(path, json=body))


# ------------------------------------------------------------------------- checkpoint paths


@pytest.mark.parametrize(
    "path", ["../../../../etc/passwd", "/etc/passwd", "sub/../../../outside", "/", "a\x00b"]
)
def test_checkpoint_paths_outside_the_roots_are_refused(service: Service, path: str) -> None:
    response = service.client.post("/api/checkpoints", json={"path": path})
    assert response.status_code in (400, 422), response.text
    assert "checkpoint" in response.text or "printable" in response.text, response.text
    assert service.client.get("/api/checkpoints").json() == []


def test_a_symlink_out_of_the_roots_is_refused(service: Service, tmp_path: Path) -> None:
    roots = service.var_dir / "checkpoints"
    roots.mkdir(parents=True, exist_ok=True)
    (roots / "escape").symlink_to(tmp_path)  # var/checkpoints/escape -> outside var/
    response = service.client.post("/api/checkpoints", json={"path": "escape/ckpt"})
    detail = refused(response, 400)
    assert str(tmp_path.resolve() / "ckpt") in detail and "outside" in detail


def test_relative_checkpoint_paths_resolve_against_the_first_root(service: Service) -> None:
    inside = service.client.post("/api/checkpoints", json={"path": "default-lift/ckpt"})
    assert inside.status_code == 201, inside.text
    assert inside.json()["path"] == str((service.var_dir / "checkpoints" / "default-lift" / "ckpt").resolve())
    experiment = (service.var_dir / "experiments" / "cpu-lift" / "base" / "checkpoint").resolve()
    absolute = service.client.post("/api/checkpoints", json={"path": str(experiment)})
    assert absolute.status_code == 201 and absolute.json()["path"] == str(experiment)
