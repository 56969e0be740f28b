"""The study service the REST routers call (``app.state.study``): the runner plus staff actions.

Staff create studies and participants (with their counterbalanced schedule, which they may
override before it begins), hand out new links, exclude participants with a reason, pause and
resume a study and discard trials with a reason. The participant side and the busy rule are in
:mod:`server.lab.study.runner`.
"""

from __future__ import annotations

import secrets
from typing import Any

from server.lab.auth import token_digest
from server.lab.db import Checkpoint, Conflict, EpisodeRow, EpisodeStatus, fetch, utc_now
from server.lab.study.design import StudyDesign
from server.lab.study.models import (
    ScheduleSetRow,
    Study,
    StudyParticipant,
    StudyStatus,
    TrialRow,
    TrialStatus,
)
from server.lab.study.progress import running_trial, trials_of
from server.lab.study.runner import OperatorLink, StudyRunner
from server.lab.study.schedule import SetKind, build_schedule, square_rows, trial_set_order
from server.lab.study.set_switch import PolicyLoader
from server.lab.study.station_hold import BUSY_MESSAGE, StationBusy


class StudyService(StudyRunner):
    # ------------------------------------------------------------------ staff: design, participants

    def create_study(self, name: str, design: StudyDesign) -> int:
        with self._lock, self.db.transaction() as session:
            for policy in design.policies:
                if policy.checkpoint_id is not None:
                    fetch(session, Checkpoint, policy.checkpoint_id, "checkpoint")
            study = Study(name=name, task=design.task, design=design.to_json())
            session.add(study)
            session.flush()
            return study.id

    def add_participant(self, study_id: int, pseudonym: str) -> tuple[int, str]:
        """A new participant with its schedule; returns (id, link token). The token is shown once."""
        with self._lock, self.db.transaction() as session:
            study = fetch(session, Study, study_id, "study")
            if any(p.pseudonym == pseudonym for p in study.participants):
                raise Conflict(f"study {study_id} already has a participant {pseudonym!r}")
            design = StudyDesign.from_json(study.design)
            row = len(study.participants) % square_rows(len(design.trial_sets))
            token = secrets.token_urlsafe(32)
            participant = StudyParticipant(
                study=study, pseudonym=pseudonym, token_sha256=token_digest(token), latin_square_row=row
            )
            order = trial_set_order(design.trial_sets, design.seed, row)
            for planned in build_schedule(order, design.practice, design.trials_per_set):
                participant.sets.append(
                    ScheduleSetRow(
                        position=planned.position,
                        kind=planned.kind.value,
                        method=planned.method,
                        policy=planned.policy,
                        n_trials=planned.n_trials,
                        questionnaire=planned.questionnaire,
                    )
                )
            session.add(participant)
            session.flush()
            return participant.id, token

    def new_link(self, participant_id: int) -> str:
        with self._lock, self.db.transaction() as session:
            participant = fetch(session, StudyParticipant, participant_id, "participant")
            token = secrets.token_urlsafe(32)
            participant.token_sha256 = token_digest(token)
            return token

    def override_schedule(self, participant_id: int, order: list[str]) -> None:
        """Staff reorder the trial sets (a permutation of the study's set keys) before they begin."""
        with self._lock, self.db.transaction() as session:
            participant = fetch(session, StudyParticipant, participant_id, "participant")
            design = StudyDesign.from_json(participant.study.design)
            by_key = {s.key: s for s in design.trial_sets}
            if sorted(order) != sorted(by_key):
                raise ValueError(f"order must be a permutation of {', '.join(sorted(by_key))}")
            trial_sets = [s for s in participant.sets if s.kind == SetKind.TRIAL]
            if any(trials_of(participant, s.position) for s in trial_sets):
                raise Conflict("the first trial set has begun; the order can no longer change")
            practice = [s for s in participant.sets if s.kind != SetKind.TRIAL]
            if any(trials_of(participant, s.position) for s in practice if s.kind == SetKind.PRACTICE_METHOD):
                raise Conflict("method practice has begun; the order can no longer change")
            for row in list(participant.sets):
                participant.sets.remove(row)
            session.flush()
            for planned in build_schedule([by_key[k] for k in order], design.practice, design.trials_per_set):
                participant.sets.append(
                    ScheduleSetRow(
                        position=planned.position,
                        kind=planned.kind.value,
                        method=planned.method,
                        policy=planned.policy,
                        n_trials=planned.n_trials,
                        questionnaire=planned.questionnaire,
                        overridden=True,
                        finished_at=self._kept_finish(practice, planned.position, planned.kind),
                    )
                )

    @staticmethod
    def _kept_finish(old: list[ScheduleSetRow], position: int, kind: SetKind) -> Any:
        same = next((s for s in old if s.position == position and s.kind == kind.value), None)
        return same.finished_at if same is not None and kind != SetKind.PRACTICE_METHOD else None

    def exclude(self, participant_id: int, reason: str) -> None:
        with self._lock:
            with self.db.transaction() as session:
                participant = fetch(session, StudyParticipant, participant_id, "participant")
                if participant.excluded_at is not None:
                    raise Conflict(f"participant {participant.pseudonym} is already excluded")
                trial = running_trial(participant)
                trial_id = trial.id if trial is not None else None
            if trial_id is not None:
                self._end_trial(trial_id, "excluded", discard_reason=f"participant excluded: {reason}")
            with self._tx() as session:
                participant = fetch(session, StudyParticipant, participant_id, "participant")
                participant.excluded_at = utc_now()
                participant.exclusion_reason = reason
                self._revoke_operator(participant)
            self._release(participant_id)

    def set_paused(self, study_id: int, paused: bool) -> None:
        with self._lock:
            with self.db.transaction() as session:
                study = fetch(session, Study, study_id, "study")
                study.status = StudyStatus.PAUSED if paused else StudyStatus.ACTIVE
                running = [
                    t.id for p in study.participants for t in p.trials if t.status is TrialStatus.RUNNING
                ]
            for trial_id in running if paused else []:
                self._end_trial(trial_id, "paused", discard_reason="paused by staff")

    def discard_trial(self, trial_id: int, reason: str) -> None:
        """Discard a trial and its episode (the file is kept); an unfinished set redoes it."""
        with self._lock:
            with self.db.transaction() as session:
                trial = fetch(session, TrialRow, trial_id, "trial")
                status = trial.status
            if status is TrialStatus.DISCARDED:
                raise Conflict(f"trial {trial_id} is already discarded")
            if status is TrialStatus.RUNNING:
                self._end_trial(trial_id, "discarded", discard_reason=reason)
                return
            with self.db.transaction() as session:
                trial = fetch(session, TrialRow, trial_id, "trial")
                trial.status = TrialStatus.DISCARDED
                trial.discard_reason = reason
                episode = session.get(EpisodeRow, trial.episode_id)
                if episode is not None:
                    episode.status = EpisodeStatus.DISCARDED
                    episode.end_reason = "discarded"


__all__ = ["BUSY_MESSAGE", "OperatorLink", "PolicyLoader", "StationBusy", "StudyService"]
