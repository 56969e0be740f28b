"""The user-study tables, on the lab database's declarative ``Base`` (``server.lab.db``).

A study holds its design as JSON (``StudyDesign.to_json``); each participant has a pseudonym, a
link token (only its SHA-256 stored), demographics, consent (time and text version), exclusion
(time and reason) and a schedule of sets; each set has trials (one episode each) and, for trial
sets, questionnaire answers (one row per item) and scores. Nothing here deletes an episode.
New tables only: ``Database.create_all`` creates them on an existing database, so the schema
version does not change.
"""

from __future__ import annotations

import enum
from datetime import datetime
from typing import Any, Final

from sqlalchemy import Float, ForeignKey, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column, relationship

from server.core.episode_validation import EPISODE_ID_MAX_CHARS, MAX_REASON_CHARS
from server.lab.db import NAME_MAX_CHARS, SESSION_ID_MAX_CHARS, Base, _enum_column, utc_now

PSEUDONYM_MAX_CHARS: Final = 64
ITEM_MAX_CHARS: Final = 200


class StudyStatus(enum.StrEnum):
    ACTIVE = "active"
    PAUSED = "paused"


class TrialStatus(enum.StrEnum):
    RUNNING = "running"
    COMPLETE = "complete"
    DISCARDED = "discarded"  # by staff (with a reason), by a pause or an exclusion: redone
    INTERRUPTED = "interrupted"  # the station failed it: redone


class Study(Base):
    __tablename__ = "studies"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_MAX_CHARS), unique=True)
    task: Mapped[str] = mapped_column(String(NAME_MAX_CHARS))
    design: Mapped[dict[str, Any]] = mapped_column(default=dict)  # server.lab.study.design.StudyDesign
    status: Mapped[StudyStatus] = mapped_column(_enum_column(StudyStatus), default=StudyStatus.ACTIVE)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    participants: Mapped[list[StudyParticipant]] = relationship(
        back_populates="study", order_by="StudyParticipant.id", cascade="all, delete-orphan"
    )


class StudyParticipant(Base):
    __tablename__ = "study_participants"
    __table_args__ = (UniqueConstraint("study_id", "pseudonym"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    pseudonym: Mapped[str] = mapped_column(String(PSEUDONYM_MAX_CHARS))
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    latin_square_row: Mapped[int] = mapped_column(Integer)
    demographics: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    consented_at: Mapped[datetime | None] = mapped_column(default=None)
    consent_version: Mapped[str] = mapped_column(String(64), default="")
    device: Mapped[str] = mapped_column(String(32), default="")
    excluded_at: Mapped[datetime | None] = mapped_column(default=None)
    exclusion_reason: Mapped[str] = mapped_column(String(MAX_REASON_CHARS), default="")
    operator_session_id: Mapped[str | None] = mapped_column(String(SESSION_ID_MAX_CHARS), default=None)
    done_at: Mapped[datetime | None] = mapped_column(default=None)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    study: Mapped[Study] = relationship(back_populates="participants")
    sets: Mapped[list[ScheduleSetRow]] = relationship(
        back_populates="participant", order_by="ScheduleSetRow.position", cascade="all, delete-orphan"
    )
    trials: Mapped[list[TrialRow]] = relationship(
        back_populates="participant", order_by="TrialRow.id", cascade="all, delete-orphan"
    )


class ScheduleSetRow(Base):
    __tablename__ = "study_schedule_sets"
    __table_args__ = (UniqueConstraint("participant_id", "position"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("study_participants.id", ondelete="CASCADE"))
    position: Mapped[int]
    kind: Mapped[str] = mapped_column(String(32))  # a schedule.SetKind value
    method: Mapped[str] = mapped_column(String(64))
    policy: Mapped[str] = mapped_column(String(NAME_MAX_CHARS))
    n_trials: Mapped[int]
    questionnaire: Mapped[bool]
    overridden: Mapped[bool] = mapped_column(default=False)
    finished_at: Mapped[datetime | None] = mapped_column(default=None)
    answered_at: Mapped[datetime | None] = mapped_column(default=None)
    participant: Mapped[StudyParticipant] = relationship(back_populates="sets")


class TrialRow(Base):
    __tablename__ = "study_trials"
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("study_participants.id", ondelete="CASCADE"))
    set_position: Mapped[int]
    trial_index: Mapped[int]
    episode_id: Mapped[str] = mapped_column(String(EPISODE_ID_MAX_CHARS))
    status: Mapped[TrialStatus] = mapped_column(_enum_column(TrialStatus), default=TrialStatus.RUNNING)
    end_reason: Mapped[str] = mapped_column(String(MAX_REASON_CHARS), default="")
    discard_reason: Mapped[str] = mapped_column(String(MAX_REASON_CHARS), default="")
    success: Mapped[bool | None] = mapped_column(default=None)
    n_ticks: Mapped[int] = mapped_column(default=0)
    episode_path: Mapped[str | None] = mapped_column(Text, default=None)
    started_at: Mapped[datetime] = mapped_column(default=utc_now)
    ended_at: Mapped[datetime | None] = mapped_column(default=None)
    participant: Mapped[StudyParticipant] = relationship(back_populates="trials")


class AnswerRowModel(Base):
    __tablename__ = "study_answers"
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("study_participants.id", ondelete="CASCADE"))
    set_position: Mapped[int]
    questionnaire: Mapped[str] = mapped_column(String(32))
    scale: Mapped[str] = mapped_column(String(64))
    item: Mapped[str] = mapped_column(String(ITEM_MAX_CHARS))
    value: Mapped[str] = mapped_column(String(ITEM_MAX_CHARS))
    reverse: Mapped[bool] = mapped_column(default=False)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class ScoreRow(Base):
    __tablename__ = "study_scores"
    __table_args__ = (UniqueConstraint("participant_id", "set_position", "measure"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("study_participants.id", ondelete="CASCADE"))
    set_position: Mapped[int]
    measure: Mapped[str] = mapped_column(String(ITEM_MAX_CHARS))
    value: Mapped[float] = mapped_column(Float)
