"""pydantic models of the lab REST API (the REST boundary only; the core uses dataclasses)."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from server.core.arbitration import MODE_FROM_NAME
from server.lab.api.validation import (
    SEED_MAX,
    CheckpointPathText,
    Extras,
    Label,
    ModeName,
    Name,
    RowId,
    Seed,
    SessionId,
    StationName,
)
from server.lab.auth import MAX_OPERATOR_TTL_S
from server.lab.db import CheckpointKind, EpisodeRow, EpisodeStatus, JobKind, JobStatus, RoundStatus


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class _In(BaseModel):
    """A request body: unknown fields and non-finite floats are refused (server.lab.api.validation)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ----------------------------------------------------------------------------- experiments


class MethodIn(_In):
    """One lineage: an arbitration mode (``server.core.arbitration.MODE_FROM_NAME``) and a training target."""

    mode: ModeName = Field(examples=["blendagger", "hg_dagger", "without_uncertainty"])
    training_target: Literal["blended", "human"] = "blended"

    @field_validator("mode")
    @classmethod
    def _known_mode(cls, value: str) -> str:
        if value not in MODE_FROM_NAME:
            raise ValueError(
                f"unknown arbitration mode {value!r}; valid: {', '.join(sorted(MODE_FROM_NAME))}"
            )
        return value


def _unique_methods(methods: list[MethodIn]) -> list[MethodIn]:
    keys = [(m.mode, m.training_target) for m in methods]
    if len(set(keys)) != len(keys):
        raise ValueError("each (mode, training_target) may appear once")
    return methods


class ExperimentCreate(_In):
    name: Name
    task: Name = Field(examples=["Lift"])
    n_subtasks: int = Field(default=1, ge=1, le=50, description="labels range over 0..n_subtasks")
    config: Extras = Field(default_factory=dict, description='extras, e.g. {"demo_dirs": [...]}')
    methods: list[MethodIn] = Field(min_length=1, max_length=32)

    @field_validator("methods")
    @classmethod
    def _unique(cls, methods: list[MethodIn]) -> list[MethodIn]:
        return _unique_methods(methods)


class ExperimentUpdate(_In):
    name: Name | None = None
    config: Extras | None = None
    add_methods: list[MethodIn] = Field(default_factory=list, max_length=32)

    @field_validator("add_methods")
    @classmethod
    def _unique(cls, methods: list[MethodIn]) -> list[MethodIn]:
        return _unique_methods(methods)


class LineageOut(_Out):
    id: int
    experiment_id: int
    mode: str
    training_target: str


class ExperimentOut(_Out):
    id: int
    name: str
    task: str
    n_subtasks: int
    config: dict[str, Any]
    created_at: datetime
    lineages: list[LineageOut]


# ----------------------------------------------------------------------------- checkpoints


class CheckpointCreate(_In):
    """Register a base checkpoint (fine-tuned ones are recorded by their job)."""

    path: CheckpointPathText = Field(
        description="under a checkpoint root (LabConfig.checkpoint_roots); a relative path is taken "
        "relative to the first root; stored resolved and absolute"
    )
    metrics: Extras = Field(default_factory=dict)


class CheckpointOut(_Out):
    id: int
    path: str
    kind: CheckpointKind
    parent_id: int | None
    metrics: dict[str, Any]
    created_at: datetime


class CheckpointLoaded(_Out):
    checkpoint: CheckpointOut
    worker_detail: str = Field(description="what the worker reported (the loaded checkpoint's id)")


# ----------------------------------------------------------------------------- jobs


class JobOut(_Out):
    id: int
    kind: JobKind
    status: JobStatus
    progress: float = Field(ge=0.0, le=1.0)
    message: str = Field(
        description="the latest progress line; a fine-tune: 'training step 12/40: loss 0.0412, 850 samples/s'"
    )
    params: dict[str, Any]
    result: dict[str, Any] | None
    round_id: int | None
    checkpoint_id: int | None
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None


# ----------------------------------------------------------------------------- rounds & episodes


class RoundCreate(_In):
    checkpoint_in_id: RowId | None = Field(
        default=None, description="required for round 0; later rounds default to the previous checkpoint out"
    )


class RoundOut(_Out):
    id: int
    lineage_id: int
    index: int
    status: RoundStatus
    checkpoint_in_id: int
    checkpoint_out_id: int | None
    fine_tune_job_id: int | None
    evaluation: dict[str, Any] | None
    created_at: datetime


class EpisodeOut(_Out):
    id: str
    round_id: int | None
    source: str
    mode: str
    seed: int | None
    n_ticks: int
    status: EpisodeStatus
    end_reason: str
    success: bool | None
    highest_subtask: int | None
    operator_session_id: str | None
    started_at: datetime
    ended_at: datetime | None
    has_file: bool = False

    @classmethod
    def from_row(cls, row: EpisodeRow) -> EpisodeOut:
        out = cls.model_validate(row)
        out.has_file = row.path is not None and Path(row.path).is_file()
        return out


class RoundDetail(RoundOut):
    episodes: list[EpisodeOut]
    checkpoint_in: CheckpointOut
    checkpoint_out: CheckpointOut | None
    fine_tune_job: JobOut | None


class EpisodeStart(_In):
    seed: Seed | None = None
    operator_session_id: SessionId | None = None
    metadata: Extras = Field(default_factory=dict, description="extras for the episode file's header")


class EpisodeLabel(_In):
    success: bool
    highest_subtask: int = Field(ge=0, le=50, description="0 = none reached ... n_subtasks = all")


class FineTuneRequest(_In):
    num_steps: int | None = Field(default=None, ge=1, le=1_000_000, description="default: the preset's")
    hot_load: bool = Field(default=True, description="load the new checkpoint into the worker when done")


class EvaluationRequest(_In):
    n_rollouts: int = Field(default=10, ge=1, le=1000)
    seed: Seed = Field(default=0, description="rollout i uses seed + i (all must be <= 2**32-1)")
    max_ticks: int = Field(default=600, ge=1, le=100_000)
    task: Name | None = Field(default=None, description="default: the experiment's task")
    round_id: RowId | None = Field(default=None, description="store the results on this round too")

    @model_validator(mode="after")
    def _seeds_fit(self) -> EvaluationRequest:
        if self.seed + self.n_rollouts - 1 > SEED_MAX:
            raise ValueError(f"seed + n_rollouts - 1 must be <= {SEED_MAX} (rollout i uses seed + i)")
        return self


# ----------------------------------------------------------------------------- operator sessions


class SessionCreate(_In):
    station: StationName | None = Field(default=None, description="default: this server's station")
    ttl_s: float = Field(default=3600.0, gt=0.0, le=MAX_OPERATOR_TTL_S, description="lifetime in seconds")
    label: Label = Field(default="", examples=["participant P07"])


class SessionOut(_Out):
    id: str
    label: str
    station: str
    expires_at: datetime
    revoked_at: datetime | None
    created_at: datetime
    active: bool = False


class SessionCreated(_Out):
    id: str
    token: str = Field(description="shown once; only its SHA-256 is stored")
    link: str = Field(description="path of the operator page with the token")
    label: str
    station: str
    expires_at: datetime

    @model_validator(mode="after")
    def _link_has_token(self) -> SessionCreated:
        if self.token not in self.link:
            raise ValueError("link must carry the token")
        return self
