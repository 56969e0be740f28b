"""``blendagger analyze-study EXPORT_DIR --out DIR``: the user study's analysis report from a
study export (``docs/user-study.md``); see ``server.analysis.study_report``. Never imports torch."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from server.cli.dataclass_cli import parse


@dataclass(frozen=True)
class AnalyzeStudyCommand:
    """Analyse a user study export: per measure the participant-level Bayes factors (RM-ANOVA with
    participant random; Shapiro-Wilk on the paired differences and the signed-rank BF where they
    are skewed), NASA-TLX, Likert scales with Cronbach's alpha, success, completion time; excluded
    participants are left out and listed. Writes DIR/study_report.md and DIR/study_results.json."""

    export_dir: Annotated[Path, tyro.conf.Positional]
    """the study export folder (participants.csv, trials.csv, scores.csv, answers.csv, episodes/)"""
    out: Path
    """report folder (created)"""
    training: Annotated[tuple[Path, ...], tyro.conf.UseAppendAction] = ()
    """folder of the policy's training demonstrations, for the state and trajectory distances (repeatable)"""
    reference: str | None = None
    """method the others are compared with (None: blendagger, else the first)"""
    normality_p: float = 0.05
    """Shapiro-Wilk p below which the paired differences count as skewed (then the signed-rank BF)"""
    seed: int = 0
    """seed of the Bayes factors' samplers (the report is reproducible)"""


def analyze_study_main(argv: Sequence[str]) -> int:
    command = parse(AnalyzeStudyCommand, argv, "blendagger analyze-study")
    from server.analysis.exceptions import AnalysisError
    from server.analysis.signed_rank_bf import SignedRankConfig
    from server.analysis.study_comparison import StudyComparisonConfig
    from server.analysis.study_report import StudyAnalysisConfig, analyze_study

    try:
        comparison = StudyComparisonConfig(
            normality_p=command.normality_p,
            signed_rank=SignedRankConfig(seed=command.seed),
            seed=command.seed,
        )
        analysis = analyze_study(
            command.export_dir,
            command.out,
            command.training,
            StudyAnalysisConfig(reference=command.reference, comparison=comparison),
        )
    except AnalysisError as exc:
        print(f"analyze-study: {exc}", file=sys.stderr)
        return 2
    for warning in analysis.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    excluded = ", ".join(p for p, _ in analysis.excluded) or "none"
    print(f"{len(analysis.comparisons)} comparisons; excluded: {excluded}; report: {analysis.report}")
    return 0
