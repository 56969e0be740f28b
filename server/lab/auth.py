"""Roles: lab staff (a staff token, for the REST API) and operators (a per-session link token).

Tokens are random URL-safe strings; only their SHA-256 digests are stored (the database never
holds a usable token) and every comparison is constant-time (``hmac.compare_digest``). An
operator token allows controlling one station until it expires or is revoked; it is refused on
staff endpoints (403), and a request without a valid token gets 401.

The staff token comes from ``BLENDAGGER_STAFF_TOKEN`` or is generated once and kept in
``<var_dir>/staff_token`` (mode 0600), so ``blendagger up`` can print it.

Open connections are checked continuously, so the service keeps an in-memory index of the
operator sessions it has issued or verified (expiry, revocation): :meth:`AuthService.operator_session_state`
answers without a database query, :meth:`AuthService.revoke` updates it and calls the listeners
registered with :meth:`AuthService.watch_operator_session` before it returns, and
:meth:`AuthService.refresh_operator_session` re-reads one row (a revocation written by another
process sharing the database).
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import logging
import os
import secrets
import threading
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Final

from fastapi import HTTPException, Request, status
from sqlalchemy import select

from server.lab.db import Database, LabError, NotFound, OperatorSession, utc_now
from server.lab.env_secrets import SecretFileError, env_or_file

log = logging.getLogger(__name__)

STAFF_TOKEN_ENV: Final = "BLENDAGGER_STAFF_TOKEN"
STAFF_TOKEN_FILE: Final = "staff_token"
MIN_TOKEN_CHARS: Final = 16
MAX_OPERATOR_TTL_S: Final = 30 * 24 * 3600.0


class AuthError(LabError):
    """A token or session request the auth service refuses."""


@dataclass(frozen=True)
class OperatorSessionToken:
    """What staff hand to an operator. ``token`` is shown once; only its digest is stored."""

    session_id: str
    token: str
    station: str
    label: str
    expires_at: datetime
    link: str  # path of the operator page with the token, e.g. "/?token=..."


@dataclass(frozen=True)
class OperatorIdentity:
    session_id: str
    label: str
    station: str
    expires_at: datetime


class SessionState(enum.Enum):
    """Whether an operator session still allows control; the value is the reason when not."""

    ACTIVE = "active"
    REVOKED = "revoked"
    EXPIRED = "expired"
    UNKNOWN = "unknown"  # never issued or verified by this service, or deleted


SessionListener = Callable[[str, SessionState], None]  # (session id, why it ended)


@dataclass(frozen=True)
class _SessionEntry:
    expires_at: datetime
    revoked: bool


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def load_or_create_staff_token(var_dir: Path, environ: Mapping[str, str] = os.environ) -> str:
    """The staff token from the environment, else from ``var_dir``, else a new one saved there."""
    try:
        token = env_or_file(STAFF_TOKEN_ENV, environ)  # or the file $BLENDAGGER_STAFF_TOKEN_FILE
    except SecretFileError as exc:
        raise AuthError(str(exc)) from exc
    if token:
        if len(token) < MIN_TOKEN_CHARS:
            raise AuthError(f"{STAFF_TOKEN_ENV} must have at least {MIN_TOKEN_CHARS} characters")
        return token
    path = var_dir / STAFF_TOKEN_FILE
    if path.exists():
        token = path.read_text(encoding="utf-8").strip()
        if len(token) >= MIN_TOKEN_CHARS:
            return token
    var_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as file:
        file.write(token + "\n")
    return token


class AuthService:
    """Verifies staff tokens and issues, checks and revokes operator session tokens."""

    def __init__(
        self,
        staff_tokens: str | Sequence[str],
        db: Database,
        *,
        clock: Callable[[], datetime] = utc_now,
    ) -> None:
        tokens = [staff_tokens] if isinstance(staff_tokens, str) else list(staff_tokens)
        if not tokens or any(len(t) < MIN_TOKEN_CHARS for t in tokens):
            raise AuthError(f"staff tokens must be given and have at least {MIN_TOKEN_CHARS} characters")
        self._staff_digests = tuple(token_digest(t) for t in tokens)
        self._db = db
        self._clock = clock
        self._lock = threading.Lock()
        self._sessions: dict[str, _SessionEntry] = {}
        self._listeners: dict[str, list[SessionListener]] = {}

    def verify_staff(self, token: str) -> bool:
        digest = token_digest(token)
        matched = False
        for expected in self._staff_digests:  # no early exit: same time whichever matches
            matched |= hmac.compare_digest(digest, expected)
        return matched

    def create_operator_session(self, station: str, ttl_s: float, label: str = "") -> OperatorSessionToken:
        if not station:
            raise AuthError("station must be named")
        if not 0 < ttl_s <= MAX_OPERATOR_TTL_S:
            raise AuthError(f"ttl_s must be in (0, {MAX_OPERATOR_TTL_S:.0f}] seconds, got {ttl_s}")
        token = secrets.token_urlsafe(32)
        session_id = uuid.uuid4().hex
        expires_at = self._clock() + timedelta(seconds=ttl_s)
        with self._db.transaction() as session:
            session.add(
                OperatorSession(
                    id=session_id,
                    token_sha256=token_digest(token),
                    label=label,
                    station=station,
                    expires_at=expires_at,
                    created_at=self._clock(),
                )
            )
        self._remember(session_id, expires_at, revoked=False)
        return OperatorSessionToken(session_id, token, station, label, expires_at, f"/?token={token}")

    def verify_operator(self, token: str) -> OperatorIdentity | None:
        """The identity behind an operator token, or None if unknown, expired or revoked."""
        digest = token_digest(token)
        with self._db.session() as session:
            row = session.scalars(
                select(OperatorSession).where(OperatorSession.token_sha256 == digest)
            ).first()
            if row is None or not hmac.compare_digest(row.token_sha256, digest):
                return None
            self._remember(row.id, row.expires_at, revoked=row.revoked_at is not None)
            if row.revoked_at is not None or row.expires_at <= self._clock():
                return None
            return OperatorIdentity(row.id, row.label, row.station, row.expires_at)

    def revoke(self, session_id: str) -> OperatorSession:
        """Revoke a session now (idempotent); raises :class:`NotFound` for an unknown id.

        Before it returns, the index says revoked and every watcher of the session was told."""
        with self._db.transaction() as session:
            row = session.get(OperatorSession, session_id)
            if row is None:
                raise NotFound(f"no operator session with id {session_id!r}")
            if row.revoked_at is None:
                row.revoked_at = self._clock()
        self._remember(row.id, row.expires_at, revoked=True)
        return row

    def operator_session_state(self, session_id: str) -> SessionState:
        """Whether the session allows control now, from the in-memory index (no database query)."""
        with self._lock:
            entry = self._sessions.get(session_id)
        if entry is None:
            return SessionState.UNKNOWN
        if entry.revoked:
            return SessionState.REVOKED
        return SessionState.ACTIVE if entry.expires_at > self._clock() else SessionState.EXPIRED

    def refresh_operator_session(self, session_id: str) -> SessionState:
        """Re-read the session's row (one indexed query), update the index, then its state.

        Catches revocations written by another process; a deleted row counts as revoked."""
        with self._db.session() as session:
            row = session.get(OperatorSession, session_id)
            if row is None:
                with self._lock:
                    known = self._sessions.get(session_id)
                if known is not None:
                    self._remember(session_id, known.expires_at, revoked=True)
            else:
                self._remember(row.id, row.expires_at, revoked=row.revoked_at is not None)
        return self.operator_session_state(session_id)

    def watch_operator_session(self, session_id: str, listener: SessionListener) -> Callable[[], None]:
        """Call ``listener(session_id, SessionState.REVOKED)`` when the session is revoked, on the
        revoking thread. Returns the function that stops watching. Expiry is not announced: poll
        :meth:`operator_session_state`."""
        with self._lock:
            self._listeners.setdefault(session_id, []).append(listener)

        def unwatch() -> None:
            with self._lock:
                listeners = self._listeners.get(session_id, [])
                if listener in listeners:
                    listeners.remove(listener)
                if not listeners:
                    self._listeners.pop(session_id, None)

        return unwatch

    def _remember(self, session_id: str, expires_at: datetime, *, revoked: bool) -> None:
        with self._lock:
            was = self._sessions.get(session_id)
            was_revoked = was is not None and was.revoked  # revocation is final
            self._sessions[session_id] = _SessionEntry(expires_at, revoked or was_revoked)
            newly_revoked = revoked and not was_revoked
            listeners = list(self._listeners.get(session_id, ())) if newly_revoked else []
        for listener in listeners:
            try:
                listener(session_id, SessionState.REVOKED)
            except Exception:  # one broken watcher must not keep the others from hearing it
                log.exception("operator session listener failed for %s", session_id)

    def is_active(self, row: OperatorSession) -> bool:
        return row.revoked_at is None and row.expires_at > self._clock()

    def now(self) -> datetime:
        return self._clock().astimezone(UTC)


def bearer_token(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return token.strip()


def require_staff(request: Request) -> None:
    """FastAPI dependency: 401 without a valid token, 403 for an operator token."""
    auth: AuthService | None = getattr(request.app.state, "auth", None)
    if auth is None:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE, "authentication is not configured on this server"
        )
    token = bearer_token(request)
    challenge = {"WWW-Authenticate": "Bearer"}
    if token is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "staff token required: Authorization: Bearer <token>",
            headers=challenge,
        )
    if auth.verify_staff(token):
        return
    if auth.verify_operator(token) is not None:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "operator tokens may not use the staff API")
    raise HTTPException(status.HTTP_401_UNAUTHORIZED, "invalid or expired token", headers=challenge)
