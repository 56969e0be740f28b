"""Rows of ``server.lab.study.models`` as the answers of docs/user-study.md."""

from __future__ import annotations

from typing import Any

from server.lab.api.study_common import (
    ParticipantOut,
    ParticipantState,
    ParticipantTrial,
    ScheduleSetOut,
    SetView,
    StationView,
    StudyOut,
    StudySetOut,
    TrialOut,
)
from server.lab.study.design import StudyDesign
from server.lab.study.models import ScheduleSetRow, Study, StudyParticipant, TrialRow
from server.lab.study.progress import (
    current_set,
    running_trial,
    sets_finished,
    step_of,
    trials_done,
    trials_of,
)
from server.lab.study.schedule import SetKind
from server.lab.study.service import BUSY_MESSAGE

DEVICES = ["spacemouse", "gamepad", "keyboard", "vr_controller"]


def study_out(study: Study) -> StudyOut:
    design = StudyDesign.from_json(study.design)
    sets = [
        StudySetOut(key=s.key, method=s.method, policy=s.policy,
                    blinded_label=design.label(SetKind.TRIAL, s.method, s.policy, blinded=True))
        for s in design.trial_sets
    ]  # fmt: skip
    return StudyOut(
        id=study.id,
        name=study.name,
        task=study.task,
        status=study.status.value,
        created_at=study.created_at,
        design=study.design,
        sets=sets,
        n_participants=len(study.participants),
    )


def participant_out(p: StudyParticipant) -> ParticipantOut:
    current = current_set(p)
    return ParticipantOut(
        id=p.id,
        study_id=p.study_id,
        pseudonym=p.pseudonym,
        latin_square_row=p.latin_square_row,
        step=step_of(p).value,
        set_position=current.position if current else None,
        trial_index=len(trials_of(p, current.position)) if current else None,
        consented_at=p.consented_at,
        consent_version=p.consent_version,
        demographics=p.demographics,
        device=p.device,
        excluded=p.excluded_at is not None,
        exclusion_reason=p.exclusion_reason,
        created_at=p.created_at,
    )


def schedule_out(p: StudyParticipant, s: ScheduleSetRow) -> ScheduleSetOut:
    design = StudyDesign.from_json(p.study.design)
    return ScheduleSetOut(
        position=s.position,
        kind=s.kind,
        key=f"{s.method}|{s.policy}",
        method=s.method,
        policy=s.policy,
        blinded_label=design.label(SetKind(s.kind), s.method, s.policy, blinded=True),
        n_trials=s.n_trials,
        trials_done=trials_done(p, s.position),
        questionnaire=s.questionnaire,
        overridden=s.overridden,
    )


def trial_out(t: TrialRow) -> TrialOut:
    s = next(x for x in t.participant.sets if x.position == t.set_position)
    return TrialOut(
        id=t.id,
        participant_id=t.participant_id,
        set_position=t.set_position,
        trial_index=t.trial_index,
        kind=s.kind,
        method=s.method,
        policy=s.policy,
        episode_id=t.episode_id,
        status=t.status.value,
        end_reason=t.end_reason,
        discard_reason=t.discard_reason,
        success=t.success,
        started_at=t.started_at,
        ended_at=t.ended_at,
        duration_s=(t.ended_at - t.started_at).total_seconds() if t.ended_at else None,
    )


def participant_trial(t: TrialRow) -> ParticipantTrial:
    p = t.participant
    design = StudyDesign.from_json(p.study.design)
    s = next(x for x in p.sets if x.position == t.set_position)
    return ParticipantTrial(
        id=t.id,
        set_position=t.set_position,
        trial_index=t.trial_index,
        label=design.label(SetKind(s.kind), s.method, s.policy),
        episode_id=t.episode_id,
        status=t.status.value,
        success=t.success,
        started_at=t.started_at,
        timeout_s=design.trial_timeout_s,
    )


def participant_state(
    p: StudyParticipant, busy: bool, scores: dict[str, Any] | None = None
) -> ParticipantState:
    design = StudyDesign.from_json(p.study.design)
    step = step_of(p)
    current = current_set(p)
    set_view = None
    if current is not None and step.value not in ("consent", "device_check", "excluded"):
        set_view = SetView(
            position=current.position,
            kind=current.kind,
            label=design.label(SetKind(current.kind), current.method, current.policy),
            n_trials=current.n_trials,
            trials_done=trials_done(p, current.position),
            questionnaire=current.questionnaire,
        )
    running = running_trial(p)
    notice = {"paused": "The study is paused by the staff; please wait.",
              "excluded": "Your participation has ended. Thank you."}.get(step.value, "")  # fmt: skip
    return ParticipantState(
        pseudonym=p.pseudonym,
        study=p.study.name,
        step=step.value,
        consent={"text": design.consent_text, "version": design.consent_version},
        devices=DEVICES,
        set=set_view,
        sets_total=len(p.sets),
        sets_done=sets_finished(p),
        trial=participant_trial(running) if running is not None else None,
        station=StationView(busy=busy, message=BUSY_MESSAGE if busy else ""),
        notice=notice,
        scores=scores or {},
    )
