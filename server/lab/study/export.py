"""The study export: one folder of CSV files and the episodes (layout in docs/user-study.md).

Read-only on the database; episode files are copied (never moved), so the export is a
self-contained folder the study analysis reads without the lab.
"""

from __future__ import annotations

import csv
import json
import shutil
from collections.abc import Iterable, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any, Final

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.lab.db import fetch
from server.lab.study.design import StudyDesign
from server.lab.study.models import AnswerRowModel, ScoreRow, Study, StudyParticipant
from server.lab.study.schedule import SetKind

EXPORT_VERSION: Final = 1
PARTICIPANT_COLUMNS: Final = (
    "participant_id", "pseudonym", "latin_square_row", "age", "gender", "robotics_experience",
    "arm_control_experience", "consented_at", "consent_version", "device", "excluded",
    "exclusion_reason", "completed",
)  # fmt: skip
SCHEDULE_COLUMNS: Final = (
    "participant_id", "pseudonym", "position", "kind", "key", "method", "policy", "blinded_label",
    "n_trials", "overridden",
)  # fmt: skip
TRIAL_COLUMNS: Final = (
    "participant_id", "pseudonym", "study_set", "kind", "method", "policy", "trial", "trial_id",
    "episode_id", "status", "end_reason", "discard_reason", "success", "duration_s", "n_ticks",
    "started_at", "ended_at", "episode_file",
)  # fmt: skip
ANSWER_COLUMNS: Final = (
    "participant_id", "pseudonym", "study_set", "method", "policy", "questionnaire", "scale", "item",
    "value", "reverse",
)  # fmt: skip
SCORE_COLUMNS: Final = ("participant_id", "pseudonym", "study_set", "method", "policy", "measure", "value")


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, datetime):
        return value.isoformat()
    return str(value)


def _write(path: Path, columns: Sequence[str], rows: Iterable[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as file:
        writer = csv.DictWriter(file, fieldnames=list(columns))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k)) for k in columns})


def export_study(session: Session, study_id: int, out_dir: Path, spec: dict[str, Any]) -> list[str]:
    """Write the export into ``out_dir`` (created); returns the files written, relative to it."""
    study = fetch(session, Study, study_id, "study")
    design = StudyDesign.from_json(study.design)
    out_dir.mkdir(parents=True, exist_ok=False)
    episodes_dir = out_dir / "episodes"
    episodes_dir.mkdir()
    participants, schedule, trials, answers, scores = [], [], [], [], []
    files = ["study.json", "participants.csv", "schedule.csv", "trials.csv", "answers.csv", "scores.csv"]
    for p in study.participants:
        who = {"participant_id": p.id, "pseudonym": p.pseudonym}
        demo = p.demographics or {}
        participants.append(
            {
                **who,
                "latin_square_row": p.latin_square_row,
                **{
                    k: demo.get(k) for k in ("age", "gender", "robotics_experience", "arm_control_experience")
                },
                "consented_at": p.consented_at,
                "consent_version": p.consent_version,
                "device": p.device,
                "excluded": p.excluded_at is not None,
                "exclusion_reason": p.exclusion_reason,
                "completed": p.done_at is not None,
            }
        )
        set_at = {s.position: s for s in p.sets}
        for s in p.sets:
            label = design.label(SetKind(s.kind), s.method, s.policy, blinded=True)
            schedule.append(
                {**who, "position": s.position, "kind": s.kind, "key": f"{s.method}|{s.policy}",
                 "method": s.method, "policy": s.policy, "blinded_label": label,
                 "n_trials": s.n_trials, "overridden": s.overridden}
            )  # fmt: skip
        for t in p.trials:
            s = set_at[t.set_position]
            episode_file = ""
            if t.episode_path and Path(t.episode_path).is_file():
                target = episodes_dir / Path(t.episode_path).name
                shutil.copy2(t.episode_path, target)
                episode_file = f"episodes/{target.name}"
                files.append(episode_file)
            duration = (t.ended_at - t.started_at).total_seconds() if t.ended_at else None
            trials.append(
                {**who, "study_set": t.set_position, "kind": s.kind, "method": s.method, "policy": s.policy,
                 "trial": t.trial_index, "trial_id": t.id, "episode_id": t.episode_id,
                 "status": t.status.value,
                 "end_reason": t.end_reason, "discard_reason": t.discard_reason, "success": t.success,
                 "duration_s": duration, "n_ticks": t.n_ticks, "started_at": t.started_at,
                 "ended_at": t.ended_at, "episode_file": episode_file}
            )  # fmt: skip
        for a in session.scalars(select(AnswerRowModel).where(AnswerRowModel.participant_id == p.id)):
            s = set_at[a.set_position]
            answers.append(
                {**who, "study_set": a.set_position, "method": s.method, "policy": s.policy,
                 "questionnaire": a.questionnaire, "scale": a.scale, "item": a.item, "value": a.value,
                 "reverse": a.reverse}
            )  # fmt: skip
        for r in session.scalars(select(ScoreRow).where(ScoreRow.participant_id == p.id)):
            s = set_at[r.set_position]
            scores.append(
                {**who, "study_set": r.set_position, "method": s.method, "policy": s.policy,
                 "measure": r.measure, "value": r.value}
            )  # fmt: skip
    study_json = {
        "export_version": EXPORT_VERSION,
        "id": study.id,
        "name": study.name,
        "status": study.status.value,
        "created_at": study.created_at.isoformat(),
        "design": design.to_json(),
        "method_labels": design.method_labels(),
        "questionnaire_spec": spec,
    }
    (out_dir / "study.json").write_text(json.dumps(study_json, indent=2), encoding="utf-8")
    _write(out_dir / "participants.csv", PARTICIPANT_COLUMNS, participants)
    _write(out_dir / "schedule.csv", SCHEDULE_COLUMNS, schedule)
    _write(out_dir / "trials.csv", TRIAL_COLUMNS, trials)
    _write(out_dir / "answers.csv", ANSWER_COLUMNS, answers)
    _write(out_dir / "scores.csv", SCORE_COLUMNS, scores)
    return files


def participants_of(session: Session, study_id: int) -> list[StudyParticipant]:
    return list(fetch(session, Study, study_id, "study").participants)
