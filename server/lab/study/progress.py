"""Where a participant stands: the step machine of docs/user-study.md, derived from the rows.

consent -> device_check -> practice -> (trials -> questionnaire) per trial set -> done; and
"excluded", and "paused" while staff pause the study. Nothing is stored as "the step": it is
computed from consent, device, the sets' finished/answered times and the trials, so it cannot
drift from the data (and resuming after leaving needs nothing special).
"""

from __future__ import annotations

import enum

from server.lab.study.models import (
    ScheduleSetRow,
    StudyParticipant,
    StudyStatus,
    TrialRow,
    TrialStatus,
)
from server.lab.study.schedule import SetKind


class Step(enum.StrEnum):
    CONSENT = "consent"
    DEVICE_CHECK = "device_check"
    PRACTICE = "practice"
    TRIALS = "trials"
    QUESTIONNAIRE = "questionnaire"
    DONE = "done"
    EXCLUDED = "excluded"
    PAUSED = "paused"


def trials_of(participant: StudyParticipant, position: int) -> list[TrialRow]:
    return [t for t in participant.trials if t.set_position == position]


def trials_done(participant: StudyParticipant, position: int) -> int:
    return sum(t.status is TrialStatus.COMPLETE for t in trials_of(participant, position))


def running_trial(participant: StudyParticipant) -> TrialRow | None:
    return next((t for t in participant.trials if t.status is TrialStatus.RUNNING), None)


def current_set(participant: StudyParticipant) -> ScheduleSetRow | None:
    """The first set not finished (None when all are)."""
    return next((s for s in participant.sets if s.finished_at is None), None)


def step_of(participant: StudyParticipant) -> Step:  # noqa: PLR0911 - one return per step
    if participant.excluded_at is not None:
        return Step.EXCLUDED
    if participant.consented_at is None:
        return Step.CONSENT
    if not participant.device:
        return Step.DEVICE_CHECK
    current = current_set(participant)
    if current is None:
        return Step.DONE
    if participant.study.status is StudyStatus.PAUSED:
        return Step.PAUSED
    if current.questionnaire and trials_done(participant, current.position) >= current.n_trials:
        return Step.QUESTIONNAIRE
    return Step.PRACTICE if current.kind != SetKind.TRIAL else Step.TRIALS


def sets_finished(participant: StudyParticipant) -> int:
    return sum(s.finished_at is not None for s in participant.sets)
