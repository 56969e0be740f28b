"""The lab database: experiments, lineages, rounds, episodes, checkpoints, operator sessions, jobs.

SQLAlchemy 2 models with portable column types only (no dialect-specific types), so the same
schema runs on SQLite (the default, ``var/blendagger.db``) and on PostgreSQL. Migrations are out
of scope: :meth:`Database.create_all` creates missing tables on startup and records
``SCHEMA_VERSION`` in the ``schema_version`` table; a database written by another version is
refused with :class:`SchemaMismatch` rather than silently misread.

Recorded data lives in episode files (``server.core.episode_format``); this database only indexes it.
Nothing here ever deletes an episode file.
"""

from __future__ import annotations

import enum
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final, TypeVar

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Enum,
    ForeignKey,
    Integer,
    String,
    UniqueConstraint,
    create_engine,
    event,
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship, sessionmaker
from sqlalchemy.types import TypeDecorator

from server.core.episode_validation import EPISODE_ID_MAX_CHARS, MAX_REASON_CHARS
from server.lab.db_upgrade import upgrade_schema

SCHEMA_VERSION: Final = 2  # 2: episode status "failed" (server.lab.db_upgrade upgrades 1 in place)
DEFAULT_DB_NAME: Final = "blendagger.db"
# Column widths, the REST boundary's limits too (server.lab.api.validation): a longer value is
# refused there with a 422 instead of failing here (PostgreSQL enforces VARCHAR lengths).
NAME_MAX_CHARS: Final = 200  # experiment names and tasks, labels
MODE_MAX_CHARS: Final = 64  # an arbitration mode name
PATH_MAX_CHARS: Final = 1024
STATION_MAX_CHARS: Final = 100
SESSION_ID_MAX_CHARS: Final = 32


class LabError(Exception):
    """Base of the lab-side errors (database, auth, jobs, export)."""


class NotFound(LabError):
    """An id that names nothing."""


class Conflict(LabError):
    """A call that is valid in general but not in the current state (wrong order of calls)."""


class SchemaMismatch(LabError):
    """The database was created by another schema version; migrate or use a new file."""


def utc_now() -> datetime:
    return datetime.now(UTC)


class UtcDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC timestamp on every backend (SQLite drops the zone on read)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetimes are refused; pass an aware UTC datetime")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class CheckpointKind(enum.StrEnum):
    BASE = "base"
    FINE_TUNED = "fine_tuned"


class RoundStatus(enum.StrEnum):
    COLLECTING = "collecting"  # open for episodes
    FINE_TUNING = "fine_tuning"  # a fine-tune job is running
    TRAINED = "trained"  # checkpoint_out is set
    FAILED = "failed"  # the last fine-tune failed; collect more or retry


class EpisodeStatus(enum.StrEnum):
    RUNNING = "running"
    COMPLETE = "complete"
    INTERRUPTED = "interrupted"  # cut by a crash or a fault; data up to the last flush is kept
    DISCARDED = "discarded"  # excluded from training; the file is kept
    FAILED = "failed"  # the recorder failed; the file keeps what was written (end_reason says why)


class JobKind(enum.StrEnum):
    FINE_TUNE = "fine_tune"
    EVALUATION = "evaluation"


class JobStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


def _enum_column(cls: type[enum.StrEnum]) -> Enum:
    # VARCHAR + CHECK constraint: portable, no native PostgreSQL ENUM type to migrate.
    return Enum(
        cls,
        native_enum=False,
        create_constraint=True,
        length=32,
        values_callable=lambda e: [m.value for m in e],
        name=f"{cls.__name__.lower()}_values",
    )


class Base(DeclarativeBase):
    type_annotation_map = {  # noqa: RUF012 - SQLAlchemy's documented class attribute
        datetime: UtcDateTime(),
        dict[str, Any]: JSON(),
    }


class SchemaVersionRow(Base):
    __tablename__ = "schema_version"
    id: Mapped[int] = mapped_column(primary_key=True)
    version: Mapped[int]
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class Experiment(Base):
    __tablename__ = "experiments"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_MAX_CHARS), unique=True)
    task: Mapped[str] = mapped_column(String(NAME_MAX_CHARS))
    n_subtasks: Mapped[int] = mapped_column(Integer, default=1)
    config: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    lineages: Mapped[list[Lineage]] = relationship(
        back_populates="experiment", order_by="Lineage.id", cascade="all, delete-orphan"
    )


class Lineage(Base):
    """One method of an experiment: an arbitration mode and a training target, and its rounds."""

    __tablename__ = "lineages"
    __table_args__ = (UniqueConstraint("experiment_id", "mode", "training_target"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    experiment_id: Mapped[int] = mapped_column(ForeignKey("experiments.id", ondelete="CASCADE"))
    mode: Mapped[str] = mapped_column(String(MODE_MAX_CHARS))  # a server.core.arbitration.MODE_FROM_NAME key
    training_target: Mapped[str] = mapped_column(String(32))  # a TrainingTarget value
    experiment: Mapped[Experiment] = relationship(back_populates="lineages")
    rounds: Mapped[list[Round]] = relationship(
        back_populates="lineage", order_by="Round.index", cascade="all, delete-orphan"
    )


class Checkpoint(Base):
    __tablename__ = "checkpoints"
    id: Mapped[int] = mapped_column(primary_key=True)
    path: Mapped[str] = mapped_column(String(PATH_MAX_CHARS))
    kind: Mapped[CheckpointKind] = mapped_column(_enum_column(CheckpointKind))
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("checkpoints.id"), default=None)
    metrics: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class Job(Base):
    __tablename__ = "jobs"
    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[JobKind] = mapped_column(_enum_column(JobKind))
    status: Mapped[JobStatus] = mapped_column(_enum_column(JobStatus), default=JobStatus.QUEUED)
    progress: Mapped[float] = mapped_column(default=0.0)  # in [0, 1]
    message: Mapped[str] = mapped_column(String(2000), default="")
    log_path: Mapped[str] = mapped_column(String(PATH_MAX_CHARS), default="")
    params: Mapped[dict[str, Any]] = mapped_column(default=dict)
    result: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    round_id: Mapped[int | None] = mapped_column(ForeignKey("rounds.id"), default=None)
    checkpoint_id: Mapped[int | None] = mapped_column(ForeignKey("checkpoints.id"), default=None)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    started_at: Mapped[datetime | None] = mapped_column(default=None)
    ended_at: Mapped[datetime | None] = mapped_column(default=None)


class Round(Base):
    __tablename__ = "rounds"
    __table_args__ = (UniqueConstraint("lineage_id", "index"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    lineage_id: Mapped[int] = mapped_column(ForeignKey("lineages.id", ondelete="CASCADE"))
    index: Mapped[int]
    status: Mapped[RoundStatus] = mapped_column(_enum_column(RoundStatus), default=RoundStatus.COLLECTING)
    checkpoint_in_id: Mapped[int] = mapped_column(ForeignKey("checkpoints.id"))
    checkpoint_out_id: Mapped[int | None] = mapped_column(ForeignKey("checkpoints.id"), default=None)
    fine_tune_job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", use_alter=True, name="fk_rounds_fine_tune_job"), default=None
    )
    evaluation: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    lineage: Mapped[Lineage] = relationship(back_populates="rounds")
    episodes: Mapped[list[EpisodeRow]] = relationship(
        back_populates="round", order_by="EpisodeRow.started_at"
    )


class OperatorSession(Base):
    """A link for one operator: controls one station until it expires or is revoked."""

    __tablename__ = "operator_sessions"
    id: Mapped[str] = mapped_column(String(SESSION_ID_MAX_CHARS), primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    label: Mapped[str] = mapped_column(String(NAME_MAX_CHARS), default="")
    station: Mapped[str] = mapped_column(String(STATION_MAX_CHARS))
    expires_at: Mapped[datetime]
    revoked_at: Mapped[datetime | None] = mapped_column(default=None)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class EpisodeRow(Base):
    __tablename__ = "episodes"
    id: Mapped[str] = mapped_column(String(EPISODE_ID_MAX_CHARS), primary_key=True)  # the episode file's id
    round_id: Mapped[int | None] = mapped_column(ForeignKey("rounds.id"), default=None)
    path: Mapped[str | None] = mapped_column(String(PATH_MAX_CHARS), default=None)
    source: Mapped[str] = mapped_column(String(32))  # an EpisodeSource value
    mode: Mapped[str] = mapped_column(String(MODE_MAX_CHARS), default="")
    seed: Mapped[int | None] = mapped_column(BigInteger, default=None)  # up to 2**32-1 from the API
    n_ticks: Mapped[int] = mapped_column(default=0)
    status: Mapped[EpisodeStatus] = mapped_column(_enum_column(EpisodeStatus), default=EpisodeStatus.RUNNING)
    end_reason: Mapped[str] = mapped_column(String(MAX_REASON_CHARS), default="")
    success: Mapped[bool | None] = mapped_column(default=None)
    highest_subtask: Mapped[int | None] = mapped_column(default=None)
    operator_session_id: Mapped[str | None] = mapped_column(ForeignKey("operator_sessions.id"), default=None)
    started_at: Mapped[datetime] = mapped_column(default=utc_now)
    ended_at: Mapped[datetime | None] = mapped_column(default=None)
    round: Mapped[Round | None] = relationship(back_populates="episodes")


ModelT = TypeVar("ModelT", bound=Base)


def fetch(session: Session, model: type[ModelT], key: object, what: str) -> ModelT:
    """``session.get`` that raises :class:`NotFound` naming ``what``."""
    row = session.get(model, key)
    if row is None:
        raise NotFound(f"no {what} with id {key!r}")
    return row


def default_database_url(var_dir: Path) -> str:
    return f"sqlite:///{(var_dir / DEFAULT_DB_NAME).resolve()}"


class Database:
    """An engine and a session factory. Thread-safe: each thread opens its own sessions."""

    def __init__(self, url: str, *, echo: bool = False) -> None:
        self.url = url
        connect_args: dict[str, Any] = {}
        if url.startswith("sqlite"):
            # Job threads and request handlers share the engine; SQLite serialises writes.
            connect_args = {"check_same_thread": False, "timeout": 30.0}
            if ":memory:" in url or url in ("sqlite://", "sqlite:///"):
                raise ValueError("in-memory SQLite is refused (each connection would see its own DB)")
            path = url.split("///", 1)[-1]
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.engine: Engine = create_engine(url, echo=echo, connect_args=connect_args)
        if url.startswith("sqlite"):
            event.listen(self.engine, "connect", _sqlite_pragmas)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)

    def create_all(self) -> None:
        """Create missing tables and check (or record) the schema version."""
        upgrade_schema(self.engine, Base.metadata.tables["episodes"], SCHEMA_VERSION)  # older ones, in place
        Base.metadata.create_all(self.engine)
        with self.transaction() as session:
            row = session.scalars(select(SchemaVersionRow)).first()
            if row is None:
                session.add(SchemaVersionRow(id=1, version=SCHEMA_VERSION))
            elif row.version != SCHEMA_VERSION:
                raise SchemaMismatch(
                    f"database {self.url} has schema version {row.version}; this server expects "
                    f"{SCHEMA_VERSION}. Point BLENDAGGER_DB_URL at a new database or migrate it."
                )

    def session(self) -> Session:
        return self._sessions()

    @contextmanager
    def transaction(self) -> Iterator[Session]:
        """A session that commits on success and rolls back on an exception."""
        with self._sessions() as session, session.begin():
            yield session

    def dispose(self) -> None:
        self.engine.dispose()


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.close()
