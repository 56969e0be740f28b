"""A small synthetic user-study export, written in the layout of ``docs/user-study.md``
("Export layout"), with questionnaire scores from the real scoring
(``server.analysis.questionnaires.score_answers``) and real episode files (``synthetic``)."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.analysis.questionnaires import (
    PAPER_LIKERT_SCALES,
    TLX_IDS,
    TLX_PAIRS,
    Questionnaire,
    score_answers,
)
from server.core import episode_metadata as meta
from server.core.episode_format import EPISODE_SUFFIX, EpisodeFooter, EpisodeSource
from tests.analysis.synthetic import arbitrated_columns, header, write_columns

METHODS = ("blendagger", "hg_dagger")
POLICIES = ("base", "round1")


@dataclass(frozen=True)
class SyntheticStudy:
    participants: Sequence[str] = ("P01", "P02", "P03", "P04", "P05", "P06")
    excluded: Sequence[str] = ("P07",)  # written everywhere, marked excluded
    trials_per_set: int = 2
    # seconds each participant is faster with BlenDAgger: skewed (one participant far out)
    time_gain_s: Sequence[float] = (0.4, 0.5, 0.6, 0.45, 0.55, 9.0)
    episodes: bool = True
    seed: int = 0


def _answers(rng: np.random.Generator, workload: float, agree: float) -> dict[str, Any]:
    ratings = {k: int(np.clip(round(workload + rng.normal(0, 8)), 0, 100)) for k in TLX_IDS}
    pairwise = [{"pair": list(pair), "chosen": pair[int(rng.integers(2))]} for pair in TLX_PAIRS]
    likert: dict[str, int] = {}
    for scale in PAPER_LIKERT_SCALES:
        level = agree if scale.id != "helped" else float(rng.uniform(1, 7))  # "helped": incoherent
        for item in scale.items:
            value = level if scale.id != "helped" else float(rng.uniform(1, 7))
            answer = int(np.clip(round(value + rng.normal(0, 0.4)), 1, 7))
            likert[item.id] = 8 - answer if item.reverse else answer  # a consistent answerer reverses
    return {"tlx": {"ratings": ratings, "pairwise": pairwise}, "likert": likert}


def write_study_export(root: Path, study: SyntheticStudy = SyntheticStudy()) -> Path:
    rng = np.random.default_rng(study.seed)
    root.mkdir(parents=True, exist_ok=True)
    (root / "study.json").write_text(json.dumps({"name": "synthetic", "export_version": 1}))
    everyone = [*study.participants, *study.excluded]
    participants: list[dict[str, Any]] = []
    trials: list[dict[str, Any]] = []
    answers: list[dict[str, Any]] = []
    scores: list[dict[str, Any]] = []
    for index, pseudonym in enumerate(everyone):
        excluded = pseudonym in study.excluded
        participants.append(
            {
                "participant_id": index + 1,
                "pseudonym": pseudonym,
                "excluded": str(excluded).lower(),
                "exclusion_reason": "expert: maximum robotics experience" if excluded else "",
                "completed": "true",
            }
        )
        gain = study.time_gain_s[index] if index < len(study.time_gain_s) else 0.0
        # practice set 0 (left out by the analysis), then the four trial sets
        sets = [("practice_method", "blendagger", "base")]
        sets += [("trial", m, p) for m in METHODS for p in POLICIES]
        for position, (kind, method, policy) in enumerate(sets):
            for trial in range(study.trials_per_set):
                success = bool(rng.random() < (0.7 if method == "blendagger" else 0.6)) or trial == 0
                duration = 20.0 + rng.normal(0, 0.3) - (gain if method == "blendagger" else 0.0)
                episode_id = f"{pseudonym}-s{position}-t{trial}"
                episode_file = ""
                if study.episodes:
                    episode_file = f"episodes/{episode_id}{EPISODE_SUFFIX}"
                    spans = [(6 + trial, 18 + position), (30, 34 + (method == "hg_dagger") * 4)]
                    cols = arbitrated_columns(44, spans, method, start=np.full(7, 0.01 * index))
                    metadata = meta.provenance(
                        method=method, participant=pseudonym, study="1", study_set=position, trial=trial
                    )
                    head = header(episode_id, EpisodeSource.COLLECTION, method, seed=trial, metadata=metadata)
                    footer = EpisodeFooter(
                        0, 0.0, reason="success" if success else "stopped", success=success
                    )
                    write_columns(root / "episodes", head, cols, footer)
                trials.append(
                    {
                        "participant_id": index + 1,
                        "pseudonym": pseudonym,
                        "study_set": position,
                        "kind": kind,
                        "method": method,
                        "policy": policy,
                        "trial": trial,
                        "trial_id": len(trials) + 1,
                        "episode_id": episode_id,
                        "status": "complete",
                        "end_reason": "done",
                        "discard_reason": "",
                        "success": str(success).lower(),
                        "duration_s": f"{duration:.3f}",
                        "n_ticks": 44,
                        "started_at": "2026-12-19T10:00:00Z",
                        "ended_at": "2026-12-19T10:00:20Z",
                        "episode_file": episode_file,
                    }
                )
            if kind != "trial":
                continue
            workload = 45.0 - (6.0 if method == "blendagger" else 0.0) + 10.0 * index / len(everyone)
            scored = score_answers(Questionnaire(), _answers(rng, workload, 2.0 + 4.0 * (index % 3) / 2))
            base = {
                "participant_id": index + 1,
                "pseudonym": pseudonym,
                "study_set": position,
                "method": method,
                "policy": policy,
            }
            for row in scored.rows:
                answers.append(
                    {
                        **base,
                        "questionnaire": row.questionnaire,
                        "scale": row.scale,
                        "item": row.item,
                        "value": row.value,
                        "reverse": str(row.reverse).lower(),
                    }
                )
            for measure, value in scored.scores.items():
                scores.append({**base, "measure": measure, "value": repr(value)})
    _write_csv(root / "participants.csv", participants)
    _write_csv(root / "trials.csv", trials)
    _write_csv(root / "answers.csv", answers)
    _write_csv(root / "scores.csv", scores)
    return root


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
