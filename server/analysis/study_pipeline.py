"""Read a user study's export folder (layout: ``docs/user-study.md``, "Export layout") into typed
rows, and turn them into the observations the study analysis compares.

Files read: ``participants.csv`` (who is excluded, and why), ``trials.csv`` (one row per trial:
set, method, policy, status, success, duration, episode file), ``scores.csv`` (one row per
questionnaire score), ``answers.csv`` (one row per answered item, for Cronbach's alpha) and the
trials' episode files (for the paper's per-episode metrics). ``study.json`` is optional.
Only ``kind == "trial"`` sets count (practice is left out) and only ``complete`` trials;
excluded participants are left out of every observation and listed.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, NamedTuple

from server.analysis.episode_metrics import (
    EpisodeMetrics,
    MetricsConfig,
    TrainingData,
    compute_episode_metrics,
)
from server.analysis.exceptions import AnalysisError
from server.analysis.results import metric_value
from server.core.episode_format import EpisodeFormatError, EpisodeSource
from server.core.episode_reader import read_episode

TRIAL_KIND: Final = "trial"
COMPLETE: Final = "complete"
# The paper's per-episode metrics the study compares at participant level (server.analysis.results).
EPISODE_METRICS: Final = (
    "intervention_steps",
    "discontinuity_start",
    "discontinuity_end",
    "ood_share",
    "trajectory_distance",
    "onset_ticks",
    "release_ticks",
)
SUCCESS: Final = "success"  # 1/0 per trial: success during collection
COMPLETION_TIME: Final = "completion_time_s"  # duration of successful trials only

_PARTICIPANT_COLUMNS: Final = ("pseudonym", "excluded", "exclusion_reason")
_TRIAL_COLUMNS: Final = (
    "pseudonym",
    "study_set",
    "kind",
    "method",
    "policy",
    "trial",
    "status",
    "success",
    "duration_s",
    "episode_file",
)
_SCORE_COLUMNS: Final = ("pseudonym", "study_set", "method", "policy", "measure", "value")
_ANSWER_COLUMNS: Final = (
    "pseudonym",
    "study_set",
    "method",
    "policy",
    "questionnaire",
    "scale",
    "item",
    "value",
    "reverse",
)


@dataclass(frozen=True)
class StudyParticipant:
    pseudonym: str
    excluded: bool
    exclusion_reason: str


@dataclass(frozen=True)
class StudyTrial:
    pseudonym: str
    study_set: int
    kind: str
    method: str
    policy: str
    trial: int
    status: str
    success: bool | None
    duration_s: float | None
    episode_file: str  # relative to the export folder; "" when none


@dataclass(frozen=True)
class StudyScore:
    pseudonym: str
    study_set: int
    method: str
    policy: str
    measure: str  # tlx_weighted | tlx_raw | tlx_weight:<subscale> | likert:<scale> | item:<id>
    value: float


@dataclass(frozen=True)
class StudyAnswer:
    pseudonym: str
    study_set: int
    method: str
    policy: str
    questionnaire: str  # tlx_rating | tlx_pairwise | likert | item
    scale: str
    item: str
    value: str
    reverse: bool


@dataclass(frozen=True)
class StudyExport:
    root: Path
    design: dict[str, Any]  # study.json ({} when absent)
    participants: tuple[StudyParticipant, ...]
    trials: tuple[StudyTrial, ...]
    scores: tuple[StudyScore, ...]
    answers: tuple[StudyAnswer, ...]

    @property
    def excluded(self) -> tuple[StudyParticipant, ...]:
        return tuple(p for p in self.participants if p.excluded)

    @property
    def included(self) -> frozenset[str]:
        return frozenset(p.pseudonym for p in self.participants if not p.excluded)

    def study_trials(self) -> list[StudyTrial]:
        """The complete trials of trial sets (no practice) of the included participants."""
        keep = self.included
        return [
            t for t in self.trials if t.kind == TRIAL_KIND and t.status == COMPLETE and t.pseudonym in keep
        ]


class Observation(NamedTuple):
    """One value of one measure: a trial's, or a questionnaire's (one per trial set)."""

    participant: str
    method: str
    policy: str
    measure: str
    value: float


def _rows(path: Path, required: Sequence[str]) -> list[dict[str, str]]:
    if not path.is_file():
        raise AnalysisError(
            f"the study export has no {path.name} (expected at {path}; see docs/user-study.md)"
        )
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in required if c not in (reader.fieldnames or ())]
        if missing:
            raise AnalysisError(f"{path}: missing columns {', '.join(missing)}")
        return list(reader)


def _bool(text: str, where: str) -> bool | None:
    value = text.strip().lower()
    if value == "":
        return None
    if value in ("true", "false"):
        return value == "true"
    raise AnalysisError(f"{where}: expected true, false or empty, got {text!r}")


def _int(text: str, where: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise AnalysisError(f"{where}: expected an integer, got {text!r}") from None


def _float(text: str, where: str) -> float | None:
    if text.strip() == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise AnalysisError(f"{where}: expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise AnalysisError(f"{where}: expected a finite number, got {text!r}")
    return value


def read_export(root: Path) -> StudyExport:
    """Every file of a study export; :class:`AnalysisError` naming the file, row and column if wrong."""
    if not root.is_dir():
        raise AnalysisError(f"not a folder: {root}")
    design_path = root / "study.json"
    design = json.loads(design_path.read_text()) if design_path.is_file() else {}
    participants = []
    for i, row in enumerate(_rows(root / "participants.csv", _PARTICIPANT_COLUMNS), start=2):
        where = f"participants.csv line {i}"
        participants.append(
            StudyParticipant(row["pseudonym"], bool(_bool(row["excluded"], where)), row["exclusion_reason"])
        )
    trials = []
    for i, row in enumerate(_rows(root / "trials.csv", _TRIAL_COLUMNS), start=2):
        where = f"trials.csv line {i}"
        trials.append(
            StudyTrial(
                pseudonym=row["pseudonym"],
                study_set=_int(row["study_set"], where),
                kind=row["kind"],
                method=row["method"],
                policy=row["policy"],
                trial=_int(row["trial"], where),
                status=row["status"],
                success=_bool(row["success"], where),
                duration_s=_float(row["duration_s"], where),
                episode_file=row["episode_file"],
            )
        )
    scores = []
    for i, row in enumerate(_rows(root / "scores.csv", _SCORE_COLUMNS), start=2):
        where = f"scores.csv line {i}"
        value = _float(row["value"], where)
        if value is not None:
            set_index = _int(row["study_set"], where)
            scores.append(
                StudyScore(row["pseudonym"], set_index, row["method"], row["policy"], row["measure"], value)
            )
    answers = []
    answers_path = root / "answers.csv"
    for i, row in enumerate(_rows(answers_path, _ANSWER_COLUMNS) if answers_path.is_file() else [], start=2):
        where = f"answers.csv line {i}"
        answers.append(
            StudyAnswer(
                row["pseudonym"],
                _int(row["study_set"], where),
                row["method"],
                row["policy"],
                row["questionnaire"],
                row["scale"],
                row["item"],
                row["value"],
                bool(_bool(row["reverse"], where)),
            )
        )
    known = {p.pseudonym for p in participants}
    strangers = sorted({t.pseudonym for t in trials} - known)
    if strangers:
        raise AnalysisError(
            f"trials.csv names participants missing from participants.csv: {', '.join(strangers)}"
        )
    return StudyExport(root, design, tuple(participants), tuple(trials), tuple(scores), tuple(answers))


def trial_observations(export: StudyExport) -> list[Observation]:
    """Success (1/0) of every trial, and the completion time of the successful ones."""
    out = []
    for t in export.study_trials():
        if t.success is not None:
            out.append(Observation(t.pseudonym, t.method, t.policy, SUCCESS, float(t.success)))
        if t.success and t.duration_s is not None:
            out.append(Observation(t.pseudonym, t.method, t.policy, COMPLETION_TIME, t.duration_s))
    return out


def questionnaire_observations(export: StudyExport) -> list[Observation]:
    """Every questionnaire score of the included participants' trial sets (TLX weights left out:
    they are how a score is made, not an outcome)."""
    keep = export.included
    trial_sets = {(t.pseudonym, t.study_set) for t in export.trials if t.kind == TRIAL_KIND}
    return [
        Observation(s.pseudonym, s.method, s.policy, s.measure, s.value)
        for s in export.scores
        if s.pseudonym in keep
        and (s.pseudonym, s.study_set) in trial_sets
        and not s.measure.startswith("tlx_weight:")
    ]


class EpisodeRecord(NamedTuple):
    trial: StudyTrial
    metrics: EpisodeMetrics


def episode_metrics(
    export: StudyExport, training: TrainingData | None = None, config: MetricsConfig | None = None
) -> tuple[list[EpisodeRecord], list[str]]:
    """The paper's per-episode metrics of every study trial with an episode file; warnings for
    trials whose file is missing or unreadable."""
    records, warnings = [], []
    for trial in export.study_trials():
        if not trial.episode_file:
            continue
        path = export.root / trial.episode_file
        try:
            episode = read_episode(path, images=False)
        except (OSError, EpisodeFormatError) as exc:
            warnings.append(
                f"{trial.pseudonym} set {trial.study_set} trial {trial.trial}: {path.name}: {exc}"
            )
            continue
        if episode.header.source is not EpisodeSource.COLLECTION:
            warnings.append(
                f"{path.name}: a {episode.header.source.value} episode, not a collection; left out"
            )
            continue
        records.append(EpisodeRecord(trial, compute_episode_metrics(episode, training, config)))
    return records, warnings


def metric_observations(records: Iterable[EpisodeRecord]) -> list[Observation]:
    """One observation per trial and metric of :data:`EPISODE_METRICS` (nan values left out)."""
    out = []
    for record in records:
        for name in EPISODE_METRICS:
            value = metric_value(record.metrics, name)
            if math.isfinite(value):
                t = record.trial
                out.append(Observation(t.pseudonym, t.method, t.policy, name, value))
    return out
