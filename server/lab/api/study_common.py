"""What the study routers share: the pydantic bodies and answers, and the study service dependency.

The bodies mirror docs/user-study.md; ranges are checked here (422 naming the field) and the
design again by ``server.lab.study.design.StudyDesign`` (a ``ValueError``, also a 422).
"""

from __future__ import annotations

import enum
import threading
from datetime import datetime
from typing import Annotated, Any, Final, Literal

from fastapi import HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field

from server.lab.api.validation import Label, Name, Reason, RowId, Seed, printable
from server.lab.study.service import StudyService

PSEUDONYM_PATTERN: Final = "^[A-Za-z0-9_-]{1,64}$"
_lock = threading.Lock()


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PolicyIn(Strict):
    label: Annotated[str, Field(min_length=1, max_length=64, pattern="^[A-Za-z0-9_. -]+$")]
    checkpoint_id: RowId | None = None


class PracticeIn(Strict):
    device_practice: bool = True
    teleop_trials: Annotated[int, Field(ge=0, le=10)] = 2
    trials_per_method: Annotated[int, Field(ge=0, le=10)] = 2


class ItemIn(Strict):
    id: Annotated[str, Field(min_length=1, max_length=64, pattern="^[A-Za-z0-9_]+$")]
    text: Annotated[str, Field(min_length=1, max_length=500)]
    min: Annotated[int, Field(ge=-100, le=100)] = 1
    max: Annotated[int, Field(ge=-100, le=100)] = 7
    low_anchor: Label = ""
    high_anchor: Label = ""
    reverse: bool = False


class QuestionnaireIn(Strict):
    tlx: bool = True
    likert_scales: list[str] = Field(default_factory=lambda: ["knew_when", "willing", "helped", "smoothness"])
    items: Annotated[list[ItemIn], Field(max_length=50)] = Field(default_factory=list)


class StudyCreate(Strict):
    name: Name
    task: Name
    methods: Annotated[list[str], Field(min_length=1, max_length=4)]
    policies: Annotated[list[PolicyIn], Field(min_length=1, max_length=4)]
    trials_per_set: Annotated[int, Field(ge=1, le=50)] = 5
    practice: PracticeIn = Field(default_factory=PracticeIn)
    questionnaire: QuestionnaireIn = Field(default_factory=QuestionnaireIn)
    blinded: bool = True
    seed: Seed = 0
    trial_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 60.0
    consent_text: Annotated[str, Field(min_length=1, max_length=20000)] = (
        "I agree to take part in this study."
    )
    consent_version: Annotated[str, Field(min_length=1, max_length=64, pattern="^[^\\x00-\\x1f\\x7f]+$")] = (
        "v1"
    )


class StudySetOut(BaseModel):
    key: str
    method: str
    policy: str
    blinded_label: str


class StudyOut(BaseModel):
    id: int
    name: str
    task: str
    status: str
    created_at: datetime
    design: dict[str, Any]
    sets: list[StudySetOut]
    n_participants: int


class ParticipantCreate(Strict):
    pseudonym: Annotated[str, Field(pattern=PSEUDONYM_PATTERN)]


class ParticipantOut(BaseModel):
    id: int
    study_id: int
    pseudonym: str
    latin_square_row: int
    step: str
    set_position: int | None
    trial_index: int | None
    consented_at: datetime | None
    consent_version: str
    demographics: dict[str, Any] | None
    device: str
    excluded: bool
    exclusion_reason: str
    created_at: datetime


class ParticipantCreated(ParticipantOut):
    token: str
    link: str


class ScheduleSetOut(BaseModel):
    position: int
    kind: str
    key: str
    method: str
    policy: str
    blinded_label: str
    n_trials: int
    trials_done: int
    questionnaire: bool
    overridden: bool


class ScheduleOverride(Strict):
    order: Annotated[list[str], Field(min_length=1, max_length=16)]


class ReasonBody(Strict):
    reason: Reason


class TrialOut(BaseModel):
    id: int
    participant_id: int
    set_position: int
    trial_index: int
    kind: str
    method: str
    policy: str
    episode_id: str
    status: str
    end_reason: str
    discard_reason: str
    success: bool | None
    started_at: datetime
    ended_at: datetime | None
    duration_s: float | None


class LinkOut(BaseModel):
    connected: bool = False
    rtt_ms: float | None = None
    input_age_ms: float | None = None
    frame_delay_ms: float | None = None


class LiveView(BaseModel):
    study_id: int
    status: str
    station_holder: str | None
    participant: ParticipantOut | None
    set: ScheduleSetOut | None
    trial: TrialOut | None
    alpha: list[float]
    group_names: list[str]
    intervening: list[bool]
    episode_id: str
    mode: str
    link: LinkOut


class ExportOut(BaseModel):
    directory: str
    files: list[str]


# ----------------------------------------------------------------------------- participant side


class Gender(enum.StrEnum):
    FEMALE = "female"
    MALE = "male"
    NON_BINARY = "non_binary"
    OTHER = "other"
    PREFER_NOT_TO_SAY = "prefer_not_to_say"


class Device(enum.StrEnum):
    SPACEMOUSE = "spacemouse"
    GAMEPAD = "gamepad"
    KEYBOARD = "keyboard"
    VR_CONTROLLER = "vr_controller"


class Demographics(Strict):
    age: Annotated[int, Field(ge=18, le=120)]
    gender: Gender
    robotics_experience: Annotated[int, Field(ge=0, le=5)]
    arm_control_experience: Annotated[int, Field(ge=0, le=5)]


class ConsentIn(Strict):
    consent_version: Annotated[str, Field(min_length=1, max_length=64)]
    agree: bool
    demographics: Demographics


class DeviceIn(Strict):
    device: Device


class StopIn(Strict):
    outcome: Literal["done", "gave_up"] = "done"


class OperatorLinkOut(BaseModel):
    token: str
    ws_url: str
    expires_at: datetime


class ParticipantTrial(BaseModel):
    id: int
    set_position: int
    trial_index: int
    label: str
    episode_id: str
    status: str
    success: bool | None
    started_at: datetime
    timeout_s: float


class SetView(BaseModel):
    position: int
    kind: str
    label: str
    n_trials: int
    trials_done: int
    questionnaire: bool


class StationView(BaseModel):
    busy: bool
    message: str


class ParticipantState(BaseModel):
    pseudonym: str
    study: str
    step: str
    consent: dict[str, str]
    devices: list[str]
    set: SetView | None
    sets_total: int
    sets_done: int
    trial: ParticipantTrial | None
    station: StationView
    notice: str
    scores: dict[str, float] = Field(default_factory=dict)


def study_service(request: Request) -> StudyService:
    """The app's study service, made on first use from the lab and the station on ``app.state``."""
    service: StudyService | None = getattr(request.app.state, "study", None)
    if service is not None:
        return service
    lab = getattr(request.app.state, "lab", None)
    if lab is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the lab services are not started")
    station = getattr(request.app.state, "station", None)
    with _lock:
        service = getattr(request.app.state, "study", None)
        if service is None:
            service = StudyService(
                lab.db,
                lab.auth,
                station,
                station_id=lab.config.station_id,
                checkpoint_roots=lab.config.checkpoint_root_dirs,
                policy_loader=lab.checkpoint_loader,
            )
            request.app.state.study = service
    return service


__all__ = ["printable"]
