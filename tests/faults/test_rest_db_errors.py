"""The app's exception handlers (``server.lab.api.errors``): database refusals are a 4xx or 503 with
the database's reason, validation errors never echo the input. A real SQLite database."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import BaseModel
from sqlalchemy import text

from server.lab.api.errors import install_error_handlers
from server.lab.db import Database, OperatorSession, utc_now


class Body(BaseModel):
    count: int


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    db = Database(f"sqlite:///{tmp_path / 'lab.db'}")
    db.create_all()
    app = FastAPI()
    install_error_handlers(app)

    def session_row(session_id: str) -> OperatorSession:
        expires = utc_now() + timedelta(hours=1)
        return OperatorSession(id=session_id, token_sha256="same-digest", station="s", expires_at=expires)

    @app.post("/sessions-with-one-token")
    def duplicate_token() -> None:
        with db.transaction() as session:
            session.add_all([session_row("a"), session_row("b")])

    @app.get("/missing-table")
    def missing_table() -> None:
        with db.session() as session:
            session.execute(text("SELECT * FROM no_such_table"))

    @app.post("/plain")
    def plain(body: Body) -> int:
        return body.count

    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client
    db.dispose()


def test_a_violated_constraint_is_409_with_the_reason(client: TestClient) -> None:
    response = client.post("/sessions-with-one-token")
    assert response.status_code == 409, response.text
    assert "UNIQUE constraint failed: operator_sessions.token_sha256" in response.json()["detail"]


def test_an_unavailable_database_is_503_with_retry_after(client: TestClient) -> None:
    response = client.get("/missing-table")
    assert response.status_code == 503, response.text
    assert "no such table" in response.json()["detail"] and response.headers["retry-after"] == "5"


def test_validation_errors_of_any_route_do_not_echo_the_input(client: TestClient) -> None:
    secret = "x" * 5000
    response = client.post("/plain", json={"count": secret})
    assert response.status_code == 422
    detail = response.json()["detail"]
    assert detail[0]["loc"] == ["body", "count"] and "input" not in detail[0] and secret not in response.text
