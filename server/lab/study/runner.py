"""The study runner: a participant's steps, trials on the station, the busy rule.

:class:`StudyRunner` is the participant side of ``server.lab.study.service.StudyService`` (which
adds the staff actions). Every operation runs under one lock; the database work is committed
before the station is called (its episode listeners write the index on their own thread), and
auth-service writes queued with ``_later`` run after the commit (SQLite has one writer). The
station switches mode and policy between sets and before each trial
(:mod:`server.lab.study.set_switch`), so a participant never has to know which method runs.
Station busy: :mod:`server.lab.study.station_hold` (409 :class:`StationBusy` for anyone but the
participant who holds the station).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, Final

from sqlalchemy.orm import Session

from server.core import episode_metadata as meta
from server.core.episode_format import EpisodeSource
from server.lab.auth import AuthService, token_digest
from server.lab.db import Conflict, Database, EpisodeRow, EpisodeStatus, NotFound, fetch, utc_now
from server.lab.study.design import StudyDesign
from server.lab.study.models import (
    StudyParticipant,
    TrialRow,
    TrialStatus,
)
from server.lab.study.progress import Step, current_set, running_trial, step_of, trials_done, trials_of
from server.lab.study.schedule import SetKind
from server.lab.study.set_switch import PolicyLoader, SetSwitch
from server.lab.study.station_hold import DEFAULT_BUSY_GRACE_S, StationHold

log = logging.getLogger(__name__)
OPERATOR_TTL_S: Final = 12 * 3600.0


@dataclass(frozen=True)
class OperatorLink:
    token: str
    ws_url: str
    expires_at: Any


class StudyRunner:
    def __init__(
        self,
        db: Database,
        auth: AuthService,
        station: Any,
        *,
        station_id: str,
        checkpoint_roots: tuple[Any, ...] = (),
        policy_loader: PolicyLoader | None = None,
        busy_grace_s: float = DEFAULT_BUSY_GRACE_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.db = db
        self.auth = auth
        self.station = station
        self.station_id = station_id
        self._lock = threading.RLock()
        self._hold = StationHold(station, busy_grace_s, clock)
        self._switch = SetSwitch(db, station, policy_loader, tuple(checkpoint_roots))
        self._deferred: list[Callable[[], object]] = []

    @property
    def busy_grace_s(self) -> float:
        """How long the holder may be away before the station is free for someone else, in s."""
        return self._hold.grace_s

    @busy_grace_s.setter
    def busy_grace_s(self, value: float) -> None:
        self._hold.grace_s = value

    @contextmanager
    def _tx(self) -> Iterator[Session]:
        """A transaction; auth calls queued by ``_later`` run after it commits (SQLite allows one
        writer: the auth service's own transaction must not run inside ours)."""
        self._deferred = []
        with self.db.transaction() as session:
            yield session
        deferred, self._deferred = self._deferred, []
        for action in deferred:
            action()

    def _later(self, action: Callable[[], object]) -> None:
        self._deferred.append(action)

    # ------------------------------------------------------------------ participants

    def participant_for_token(self, session: Session, token: str) -> StudyParticipant | None:
        from sqlalchemy import select

        digest = token_digest(token)
        return session.scalars(
            select(StudyParticipant).where(StudyParticipant.token_sha256 == digest)
        ).first()

    def touch(self, participant_id: int) -> None:
        """A participant call: refreshes the holder's presence and enforces trial timeouts."""
        with self._lock:
            self._hold.touch(participant_id)
            self.expire_trials()

    def busy_for(self, participant_id: int) -> bool:
        with self._lock:
            return self._hold.busy_for(participant_id)

    def holder_pseudonym(self) -> str | None:
        with self._lock:
            return self._hold.pseudonym()

    def _claim(self, participant: StudyParticipant) -> None:
        self._hold.claim(participant.id, participant.pseudonym)

    def _release(self, participant_id: int) -> None:
        self._hold.release(participant_id)

    def consent(self, participant_id: int, version: str, demographics: dict[str, Any]) -> None:
        with self._lock, self.db.transaction() as session:
            participant = fetch(session, StudyParticipant, participant_id, "participant")
            self._require_step(participant, Step.CONSENT)
            design = StudyDesign.from_json(participant.study.design)
            if version != design.consent_version:
                raise ValueError(
                    f"consent_version must be the study's {design.consent_version!r}, got {version!r}"
                )
            participant.consented_at = utc_now()
            participant.consent_version = version
            participant.demographics = demographics

    def choose_device(self, participant_id: int, device: str) -> None:
        with self._lock, self.db.transaction() as session:
            participant = fetch(session, StudyParticipant, participant_id, "participant")
            self._require_step(participant, Step.DEVICE_CHECK)
            participant.device = device

    def operator_link(self, participant_id: int) -> OperatorLink:
        with self._lock:
            with self.db.transaction() as session:
                participant = fetch(session, StudyParticipant, participant_id, "participant")
                step = step_of(participant)
                if step in (Step.CONSENT, Step.DEVICE_CHECK, Step.DONE, Step.EXCLUDED):
                    raise Conflict(f"no robot control at step {step.value}")
                self._claim(participant)
                old_session = participant.operator_session_id
                pseudonym = participant.pseudonym
                current = current_set(participant)
                set_plan = (current.method, current.policy, participant.study.design) if current else None
            if old_session is not None:
                self._revoke_now(old_session)
            created = self.auth.create_operator_session(self.station_id, OPERATOR_TTL_S, pseudonym)
            with self.db.transaction() as session:
                fetch(
                    session, StudyParticipant, participant_id, "participant"
                ).operator_session_id = created.session_id
            if set_plan is not None:
                self._prepare_station(*set_plan)
            return OperatorLink(created.token, f"/ws/operator?token={created.token}", created.expires_at)

    def finish_practice(self, participant_id: int) -> None:
        with self._lock, self._tx() as session:
            participant = fetch(session, StudyParticipant, participant_id, "participant")
            self._require_step(participant, Step.PRACTICE)
            current = current_set(participant)
            if current is None or current.kind != SetKind.PRACTICE_DEVICE:
                raise Conflict(
                    "only device practice is finished this way; the other sets end with their trials"
                )
            current.finished_at = utc_now()
            self._later(lambda: self._switch_to_current(participant_id))

    def _switch_to_current(self, participant_id: int) -> None:
        """Between sets: the station in the new set's mode and policy, so the participant drives
        its method before the first trial. A refusal (the worker) is logged; the trial retries."""
        with self.db.session() as session:
            participant = fetch(session, StudyParticipant, participant_id, "participant")
            current = current_set(participant)
            if current is None or participant.excluded_at is not None:
                return
            plan = (current.method, current.policy, participant.study.design)
        try:
            self._prepare_station(*plan)
        except Exception:
            log.exception("could not switch the station to the next set of participant %d", participant_id)

    def start_trial(self, participant_id: int) -> int:
        with self._lock:
            self.expire_trials()
            with self.db.transaction() as session:
                participant = fetch(session, StudyParticipant, participant_id, "participant")
                step = step_of(participant)
                if step not in (Step.PRACTICE, Step.TRIALS):
                    raise Conflict(f"no trial to start at step {step.value}")
                if running_trial(participant) is not None:
                    raise Conflict("a trial is running; stop it first")
                current = current_set(participant)
                assert current is not None
                if current.n_trials == 0:
                    raise Conflict(
                        "device practice has no trials; finish it with /api/participant/practice/finish"
                    )
                self._claim(participant)
                study = participant.study
                index = len(trials_of(participant, current.position))
                tag = f"s{current.position}-t{index}-{uuid.uuid4().hex[:6]}"
                episode_id = f"study{study.id}-{participant.pseudonym}-{tag}"
                metadata = meta.provenance(
                    participant=participant.pseudonym,
                    study=study.id,
                    study_set=current.position,
                    trial=index,
                    method=current.method,
                    more={meta.STUDY_KIND: current.kind, meta.POLICY: current.policy},
                )
                metadata[meta.OPERATOR_SESSION_ID] = participant.operator_session_id or ""
                trial = TrialRow(
                    participant=participant,
                    set_position=current.position,
                    trial_index=index,
                    episode_id=episode_id,
                )
                session.add(trial)
                session.add(
                    EpisodeRow(
                        id=episode_id,
                        source=EpisodeSource.COLLECTION.value,
                        mode=current.method,
                        operator_session_id=participant.operator_session_id,
                    )
                )
                session.flush()
                trial_id = trial.id
                plan = (current.method, current.policy, study.design, study.task)
            try:
                self._prepare_station(*plan[:3])
                self.station.start_episode(
                    episode_id=episode_id,
                    task=plan[3],
                    seed=None,
                    source=EpisodeSource.COLLECTION,
                    metadata=metadata,
                )
            except Exception as exc:
                with self.db.transaction() as session:
                    session.delete(fetch(session, TrialRow, trial_id, "trial"))
                    episode = session.get(EpisodeRow, episode_id)
                    if episode is not None:
                        session.delete(episode)
                raise Conflict(f"the station refused to start the trial: {exc}") from exc
            with self.db.transaction() as session:
                episode = session.get(EpisodeRow, episode_id)
                path_for = getattr(getattr(self.station, "recorder", None), "path_for", None)
                if episode is not None and callable(path_for):
                    episode.path = episode.path or str(path_for(episode_id))
            return trial_id

    def stop_trial(self, participant_id: int, trial_id: int, outcome: str) -> None:
        with self._lock:
            with self.db.transaction() as session:
                trial = session.get(TrialRow, trial_id)
                if trial is None or trial.participant_id != participant_id:
                    raise NotFound(f"no trial {trial_id} of yours")
                if trial.status is not TrialStatus.RUNNING:
                    raise Conflict(f"trial {trial_id} is {trial.status.value}, not running")
            self._end_trial(trial_id, outcome)

    def expire_trials(self) -> None:
        """Stop every running trial past its study's ``trial_timeout_s`` (reason "timeout")."""
        from sqlalchemy import select

        with self._lock:
            with self.db.session() as session:
                late = []
                for trial in session.scalars(select(TrialRow).where(TrialRow.status == TrialStatus.RUNNING)):
                    timeout_s = float(trial.participant.study.design["trial_timeout_s"])
                    if utc_now() - trial.started_at > timedelta(seconds=timeout_s):
                        late.append(trial.id)
            for trial_id in late:
                self._end_trial(trial_id, "timeout")

    def submit_answers(self, participant_id: int, rows: Any, scores: dict[str, float]) -> None:
        from server.lab.study.models import AnswerRowModel, ScoreRow

        with self._lock, self._tx() as session:
            participant = fetch(session, StudyParticipant, participant_id, "participant")
            self._require_step(participant, Step.QUESTIONNAIRE)
            current = current_set(participant)
            assert current is not None
            for row in rows:
                session.add(
                    AnswerRowModel(
                        participant_id=participant.id,
                        set_position=current.position,
                        questionnaire=row.questionnaire,
                        scale=row.scale,
                        item=row.item,
                        value=row.value,
                        reverse=row.reverse,
                    )
                )
            for measure, value in scores.items():
                session.add(
                    ScoreRow(
                        participant_id=participant.id,
                        set_position=current.position,
                        measure=measure,
                        value=value,
                    )
                )
            current.answered_at = current.finished_at = utc_now()
            self._finish_if_done(participant)
            self._later(lambda: self._switch_to_current(participant_id))

    # ------------------------------------------------------------------ internals

    @staticmethod
    def _require_step(participant: StudyParticipant, wanted: Step) -> None:
        step = step_of(participant)
        if step is not wanted:
            raise Conflict(f"this needs step {wanted.value}; the participant is at {step.value}")

    def _revoke_operator(self, participant: StudyParticipant) -> None:
        """Revoke the participant's operator link once the current transaction has committed."""
        session_id = participant.operator_session_id
        if session_id is not None:
            self._later(lambda: self._revoke_now(session_id))

    def _revoke_now(self, session_id: str) -> None:
        with contextlib.suppress(NotFound):  # already gone: nothing to revoke
            self.auth.revoke(session_id)

    def _finish_if_done(self, participant: StudyParticipant) -> None:
        if current_set(participant) is None and participant.done_at is None:
            participant.done_at = utc_now()
            self._revoke_operator(participant)
            self._release(participant.id)

    def _prepare_station(self, method: str, policy_label: str, design_json: dict[str, Any]) -> None:
        self._switch.prepare(method, policy_label, design_json)

    def _end_trial(self, trial_id: int, reason: str, *, discard_reason: str = "") -> None:
        """Stop (or discard) the running trial on the station and record the outcome."""
        with self.db.session() as session:
            episode_id = fetch(session, TrialRow, trial_id, "trial").episode_id
        summary = None
        try:
            if discard_reason:
                self.station.discard_episode()
            else:
                summary = self.station.stop_episode(reason=reason)
        except RuntimeError:  # the station already ended it (a fault): record what we know
            summary = None
        with self._tx() as session:
            trial = fetch(session, TrialRow, trial_id, "trial")
            trial.ended_at = utc_now()
            trial.end_reason = reason
            episode = session.get(EpisodeRow, episode_id)
            if discard_reason:
                trial.status = TrialStatus.DISCARDED
                trial.discard_reason = discard_reason
            elif summary is None or summary.interrupted or getattr(summary, "failed", False):
                trial.status = TrialStatus.INTERRUPTED
            else:
                trial.status = TrialStatus.COMPLETE
            if summary is not None:
                trial.success = summary.success
                trial.n_ticks = int(summary.n_ticks)
                trial.episode_path = str(summary.path)
            if episode is not None:
                episode.status = {
                    TrialStatus.DISCARDED: EpisodeStatus.DISCARDED,
                    TrialStatus.INTERRUPTED: EpisodeStatus.INTERRUPTED,
                }.get(trial.status, EpisodeStatus.COMPLETE)
                episode.end_reason = "discarded" if discard_reason else reason
                episode.ended_at = trial.ended_at
                if summary is not None:
                    episode.path = str(summary.path)
                    episode.n_ticks = int(summary.n_ticks)
                    episode.success = summary.success
                trial.episode_path = trial.episode_path or episode.path
            participant = trial.participant
            current = current_set(participant)
            if (
                current is not None
                and current.position == trial.set_position
                and not current.questionnaire
                and trials_done(participant, current.position) >= current.n_trials
            ):
                current.finished_at = utc_now()
                participant_id = participant.id
                self._later(lambda: self._switch_to_current(participant_id))
            self._finish_if_done(participant)
