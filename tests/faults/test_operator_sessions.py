"""Issue 13, item 3: revoking or expiring an operator session reaches the open socket.

Through the real app on a real port (``tests.live_server``): a revoked operator's sockets are
closed within a second with code 4401 and the loop gets no input from it afterwards, whether or
not it sends frames; a session that expires while connected is closed at expiry and can neither
steer nor start an episode; an expired token cannot connect. Before the fix a revoked operator
kept steering for every later tick and an expired one started an episode and steered.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from server.core.episode_reader import read_episode
from server.core.protocol import (
    Ack,
    ErrorCode,
    ErrorMessage,
    OperatorAction,
    OperatorCommand,
    OperatorInput,
    StateSnapshot,
)
from server.lab.auth import AuthService, SessionState
from server.lab.db import Database, OperatorSession, default_database_url, utc_now
from server.station.operator_session import ClientInfo, InputOutcome, OperatorSessions
from server.station.settings import OperatorConfig
from tests.live_server import LiveApp, OperatorClient

SESSION_ENDED = 4401
POLICY_VIOLATION = 1008
PUSH = (-0.9, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture
def live(tmp_path: Path) -> Iterator[LiveApp]:
    with LiveApp(tmp_path) as app:
        yield app


def _claim(client: OperatorClient) -> None:
    client.send(OperatorCommand(OperatorAction.CLAIM))
    client.wait_for(Ack, detail="lease claimed")


def _human_present(live: LiveApp, episode_id: str) -> npt.NDArray[np.bool_]:
    live.station.sync_recorder()
    columns = read_episode(live.station.recorder.path_for(episode_id)).columns
    present: npt.NDArray[np.bool_] = columns["human_present"]
    return present


def _seconds_until(expires_at: str) -> float:
    return (datetime.fromisoformat(expires_at) - utc_now()).total_seconds()


def test_revoked_session_is_closed_within_a_second_and_stops_steering(live: LiveApp) -> None:
    alice = live.create_session(ttl_s=600)
    bob = live.create_session(ttl_s=600, label="bob")
    started = live.http.post("/api/station/episode/start", json={"episode_id": "revoke"}, headers=live.staff)
    assert started.status_code == 200
    steering = OperatorClient(live.ws_url(alice["token"]))
    watching = OperatorClient(live.ws_url(alice["token"]))  # same session, sends nothing
    other = OperatorClient(live.ws_url(bob["token"]))  # another session: not affected
    try:
        _claim(steering)
        steering.stream(PUSH)
        steering.wait_for(StateSnapshot, you_control=True, intervening=(True, False, False))
        revoked_at_s = time.monotonic()
        live.revoke(alice["id"])
        tick_at_revoke = live.station.snapshot().episode_tick
        assert steering.wait_closed(1.0), "the steering socket stayed open after revocation"
        assert watching.wait_closed(1.0), "the silent socket of the same session stayed open"
        for client in (steering, watching):
            assert client.close_code == SESSION_ENDED, (client.close_code, client.close_reason)
            assert "revoked" in client.close_reason
            assert client.closed_at_s is not None and client.closed_at_s - revoked_at_s < 1.0
        assert live.station.sessions.controller_id() is None
        time.sleep(0.5)  # ticks after the revocation
        assert not other.wait_closed(0.0) and other.send(OperatorCommand(OperatorAction.PING))
        stopped = live.http.post("/api/station/episode/stop", json={}, headers=live.staff)
        assert stopped.status_code == 200
    finally:
        for client in (steering, watching, other):
            client.close()
    present = _human_present(live, "revoke")
    assert present[:tick_at_revoke].any(), "the operator never steered: the test proves nothing"
    assert not present[tick_at_revoke + 1 :].any(), "operator input reached ticks after the revocation"
    refused = OperatorClient(live.ws_url(alice["token"]))
    assert refused.wait_closed(2.0) and refused.close_code == POLICY_VIOLATION


def test_session_expiring_while_connected_is_closed_at_expiry_and_cannot_steer(live: LiveApp) -> None:
    session = live.create_session(ttl_s=1.5)
    client = OperatorClient(live.ws_url(session["token"]))
    silent = OperatorClient(live.ws_url(session["token"]))
    try:
        _claim(client)
        client.send(OperatorCommand(OperatorAction.START_EPISODE))
        ack = client.wait_for(Ack, detail="started")
        episode_id = ack.detail.split()[1]  # type: ignore[attr-defined]
        client.stream(PUSH)
        time.sleep(max(0.0, _seconds_until(session["expires_at"])))
        expired_at_s = time.monotonic()
        tick_at_expiry = live.station.snapshot().episode_tick
        assert client.wait_closed(1.0), "the steering socket stayed open after expiry"
        assert silent.wait_closed(1.0), "the silent socket stayed open after expiry"
        for each in (client, silent):
            assert each.close_code == SESSION_ENDED and "expired" in each.close_reason
            assert each.closed_at_s is not None and each.closed_at_s - expired_at_s < 1.0
        time.sleep(0.5)
        live.http.post("/api/station/episode/stop", json={}, headers=live.staff).raise_for_status()
    finally:
        client.close()
        silent.close()
    present = _human_present(live, episode_id)
    assert present[:tick_at_expiry].any(), "the operator never steered: the test proves nothing"
    assert not present[tick_at_expiry + 1 :].any(), "an expired session steered"


def test_expired_session_cannot_start_an_episode_or_connect(live: LiveApp) -> None:
    session = live.create_session(ttl_s=1.0)
    client = OperatorClient(live.ws_url(session["token"]))
    try:
        _claim(client)
        time.sleep(max(0.0, _seconds_until(session["expires_at"])) + 0.05)
        client.send(OperatorCommand(OperatorAction.START_EPISODE))  # refused, or the socket is gone
        assert client.wait_closed(1.0), "the socket of an expired session stayed open"
        assert client.close_code == SESSION_ENDED
    finally:
        client.close()
    time.sleep(0.3)
    assert not live.station.episode_running, "an expired session started an episode"
    assert not list(live.station.config.recorder_dir.glob("op-*.episode"))
    assert not [m for m in client.frames if isinstance(m, Ack) and "started" in m.detail]
    errors = [m for m in client.frames if isinstance(m, ErrorMessage)]
    assert errors and errors[-1].code is ErrorCode.UNAUTHORIZED and errors[-1].fatal
    late = OperatorClient(live.ws_url(session["token"]))
    try:
        assert late.wait_closed(2.0) and late.close_code == POLICY_VIOLATION
        assert isinstance(late.frames[0], ErrorMessage) and late.frames[0].code is ErrorCode.UNAUTHORIZED
    finally:
        late.close()


def test_revocation_written_by_another_process_reaches_the_socket(live: LiveApp) -> None:
    """A revocation this server did not make (another server or a script on the same database)."""
    session = live.create_session(ttl_s=600)
    client = OperatorClient(live.ws_url(session["token"]))
    try:
        _claim(client)
        with live.app.state.lab.db.transaction() as db:
            db.get(OperatorSession, session["id"]).revoked_at = utc_now()
        written_s = time.monotonic()
        assert client.wait_closed(4.0), "a revocation in the database never reached the socket"
        assert client.close_code == SESSION_ENDED and "revoked" in client.close_reason
        assert client.closed_at_s is not None and client.closed_at_s - written_s < 3.0
    finally:
        client.close()
    assert live.station.sessions.controller_id() is None


# ------------------------------------------------------------------ the pieces, with fake clocks


class WallClock:
    def __init__(self, now_s: float = 1_000.0) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def test_station_refuses_an_expired_controller_from_the_tick_of_expiry() -> None:
    clock = WallClock()
    sessions = OperatorSessions(OperatorConfig(deadman_s=10.0), wall_clock=clock)
    sessions.connect(ClientInfo("a", "alice", "operator", expires_unix_s=1_001.0))
    sessions.connect(ClientInfo("staff", "staff", "staff"))
    assert sessions.claim("a")
    assert sessions.submit("a", OperatorInput(seq=0, twist=PUSH), now_s=0.0) is InputOutcome.ACCEPTED
    assert sessions.latest_input(0.01).value is not None
    clock.now_s = 1_001.0  # expiry: the mailbox's input no longer steers, the lease is gone
    view = sessions.latest_input(0.02)
    assert view.value is None and view.controller == "" and sessions.controller_id() is None
    assert sessions.submit("a", OperatorInput(seq=1, twist=PUSH), now_s=0.03) is InputOutcome.SESSION_ENDED
    assert not sessions.claim("a")
    assert sessions.claim("staff")  # staff never expire


def test_ended_client_loses_the_lease_and_cannot_take_it_back() -> None:
    sessions = OperatorSessions(OperatorConfig())
    sessions.connect(ClientInfo("a", "alice", "operator"))
    assert sessions.claim("a")
    sessions.submit("a", OperatorInput(seq=0, twist=PUSH), now_s=0.0)
    sessions.end("a")
    assert sessions.controller_id() is None and sessions.latest_input(0.01).value is None
    assert not sessions.claim("a")
    assert sessions.submit("a", OperatorInput(seq=1, twist=PUSH), now_s=0.02) is InputOutcome.SESSION_ENDED
    sessions.disconnect("a")
    assert sessions.n_clients == 0


def test_auth_index_answers_without_the_database_and_tells_watchers(tmp_path: Path) -> None:
    db = Database(default_database_url(tmp_path))
    db.create_all()
    now = [datetime(2026, 1, 1, tzinfo=UTC)]
    auth = AuthService("staff-token-0123456789abcdef", db, clock=lambda: now[0])
    created = auth.create_operator_session("station-1", ttl_s=60)
    assert auth.operator_session_state(created.session_id) is SessionState.ACTIVE
    assert auth.operator_session_state("never-issued") is SessionState.UNKNOWN
    heard: list[tuple[str, SessionState]] = []
    unwatch = auth.watch_operator_session(created.session_id, lambda sid, state: heard.append((sid, state)))
    db.dispose()  # the in-memory check needs no database
    assert auth.operator_session_state(created.session_id) is SessionState.ACTIVE
    now[0] += timedelta(seconds=60)
    assert auth.operator_session_state(created.session_id) is SessionState.EXPIRED
    other = auth.create_operator_session("station-1", ttl_s=600)
    auth.watch_operator_session(other.session_id, lambda sid, state: heard.append((sid, state)))
    auth.revoke(other.session_id)
    auth.revoke(other.session_id)  # idempotent: watchers hear it once
    assert heard == [(other.session_id, SessionState.REVOKED)]
    assert auth.operator_session_state(other.session_id) is SessionState.REVOKED
    unwatch()
    third = auth.create_operator_session("station-1", ttl_s=600)
    with db.transaction() as session:  # revoked by another process: seen on refresh
        row = session.get(OperatorSession, third.session_id)
        assert row is not None
        row.revoked_at = now[0]
    assert auth.operator_session_state(third.session_id) is SessionState.ACTIVE
    assert auth.refresh_operator_session(third.session_id) is SessionState.REVOKED
