"""Auth: staff token, operator links (hashed, expiring, revocable), 401/403 on staff endpoints."""

from __future__ import annotations

import os
import stat
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from server.lab.api import LAB_ROUTERS, STAFF_ROUTERS
from server.lab.auth import STAFF_TOKEN_ENV, AuthError, AuthService, load_or_create_staff_token, token_digest
from server.lab.context import LabContext
from server.lab.db import Database, default_database_url
from tests.server.lab.conftest import STAFF_TOKEN, ok


class Clock:
    def __init__(self) -> None:
        self.now = datetime(2026, 1, 1, tzinfo=UTC)

    def __call__(self) -> datetime:
        return self.now


@pytest.fixture
def db(tmp_path: Path) -> Database:
    database = Database(default_database_url(tmp_path))
    database.create_all()
    return database


def test_staff_tokens(db: Database) -> None:
    auth = AuthService([STAFF_TOKEN, "second-staff-token-abcdef"], db)
    assert auth.verify_staff(STAFF_TOKEN) and auth.verify_staff("second-staff-token-abcdef")
    assert not auth.verify_staff(STAFF_TOKEN[:-1]) and not auth.verify_staff("")
    with pytest.raises(AuthError, match="at least 16"):
        AuthService("short", db)


def test_operator_session_lifecycle(db: Database, tmp_path: Path) -> None:
    clock = Clock()
    auth = AuthService(STAFF_TOKEN, db, clock=clock)
    created = auth.create_operator_session("station-1", ttl_s=60, label="P01")
    assert created.link == f"/?token={created.token}" and created.expires_at == clock.now + timedelta(
        seconds=60
    )
    identity = auth.verify_operator(created.token)
    assert identity is not None
    assert (identity.session_id, identity.label, identity.station) == (created.session_id, "P01", "station-1")
    assert not auth.verify_staff(created.token)
    assert auth.verify_operator("not-a-token") is None
    # only the digest is stored: the raw token appears nowhere in the database file
    raw = b"".join(p.read_bytes() for p in tmp_path.glob("blendagger.db*"))
    assert created.token.encode() not in raw and token_digest(created.token).encode() in raw
    clock.now += timedelta(seconds=59)
    assert auth.verify_operator(created.token) is not None
    clock.now += timedelta(seconds=1)
    assert auth.verify_operator(created.token) is None  # expired at expires_at
    other = auth.create_operator_session("station-1", ttl_s=600, label="P02")
    auth.revoke(other.session_id)
    auth.revoke(other.session_id)  # idempotent
    assert auth.verify_operator(other.token) is None
    for station, ttl in (("", 10.0), ("s", 0.0), ("s", -1.0), ("s", 1e9)):
        with pytest.raises(AuthError):
            auth.create_operator_session(station, ttl, "x")


def test_staff_token_from_env_or_generated_once(tmp_path: Path) -> None:
    assert load_or_create_staff_token(tmp_path, {STAFF_TOKEN_ENV: STAFF_TOKEN}) == STAFF_TOKEN
    with pytest.raises(AuthError):
        load_or_create_staff_token(tmp_path, {STAFF_TOKEN_ENV: "short"})
    generated = load_or_create_staff_token(tmp_path, {})
    assert len(generated) >= 32 and load_or_create_staff_token(tmp_path, {}) == generated
    assert stat.S_IMODE(os.stat(tmp_path / "staff_token").st_mode) == 0o600


def _staff_routes(_app: FastAPI) -> list[APIRoute]:
    routes = [r for router in STAFF_ROUTERS for r in router.routes if isinstance(r, APIRoute)]
    assert all(r.path.startswith("/api/") for r in routes)
    return routes


def test_every_lab_route_refuses_missing_and_operator_tokens(app: FastAPI, lab: LabContext) -> None:
    operator = lab.auth.create_operator_session("station-1", 60, "P01")
    expired = lab.auth.create_operator_session("station-1", 60, "P02")
    lab.auth.revoke(expired.session_id)
    routes = _staff_routes(app)
    assert len(routes) >= 25
    with TestClient(app) as anonymous:
        for route in routes:
            method = sorted(route.methods or {"GET"})[0]
            url = route.path.replace("{", "").replace("}", "")  # any id: auth comes first
            assert anonymous.request(method, url).status_code == 401, url
            response = anonymous.request(method, url, headers={"Authorization": f"Bearer {operator.token}"})
            assert response.status_code == 403, url
            for header in (
                f"Bearer {expired.token}",
                "Bearer wrong-token",
                f"Basic {STAFF_TOKEN}",
                "Bearer ",
            ):
                assert anonymous.request(method, url, headers={"Authorization": header}).status_code == 401
        denied = anonymous.get("/api/experiments")
        assert denied.headers["www-authenticate"] == "Bearer" and "staff token" in denied.json()["detail"]
        staff = anonymous.get("/api/experiments", headers={"Authorization": f"Bearer {STAFF_TOKEN}"})
        assert staff.status_code == 200


def test_openapi_documents_every_route(app: FastAPI) -> None:
    for route in _staff_routes(app):
        assert route.summary, route.path
        assert route.response_model is not None or route.response_class is not None, route.path
    schema = TestClient(app).get("/openapi.json").json()
    assert "/api/rounds/{round_id}/fine-tune" in schema["paths"]


def test_sessions_api(client: TestClient) -> None:
    created = ok(client.post("/api/sessions", json={"ttl_s": 120, "label": "P03"}), 201)
    assert created["station"] == "station-1" and created["link"].endswith(created["token"])
    listed = ok(client.get("/api/sessions"))
    assert [s["id"] for s in listed] == [created["id"]] and listed[0]["active"] and "token" not in listed[0]
    revoked = ok(client.delete(f"/api/sessions/{created['id']}"))
    assert not revoked["active"] and revoked["revoked_at"] is not None
    assert ok(client.get("/api/sessions", params={"active_only": True})) == []
    assert client.delete("/api/sessions/unknown").status_code == 404
    for body in ({"ttl_s": 0}, {"ttl_s": -5}, {"ttl_s": 1e12}, {"ttl_s": "x"}, {"label": "x" * 300}):
        assert client.post("/api/sessions", json=body).status_code == 422, body


def test_no_auth_service_is_503_not_500() -> None:
    bare = FastAPI()
    for router in LAB_ROUTERS:
        bare.include_router(router)
    with TestClient(bare) as client:
        response = client.get("/api/experiments", headers={"Authorization": f"Bearer {STAFF_TOKEN}"})
    assert response.status_code == 503 and "not configured" in response.text
