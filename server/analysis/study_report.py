"""The user study's report: what ``blendagger analyze-study EXPORT --out DIR`` writes.

From a study export (``study_pipeline``) it computes, for the reference method (BlenDAgger when
present) against each other method, per measure the participant-level Bayes factors of
``study_comparison`` (RM-ANOVA with participant random, Shapiro-Wilk on the paired differences,
the signed-rank BF where they are skewed); the NASA-TLX (weighted and raw) per method; the
Likert scales with Cronbach's alpha (``reliability``); success during collection; completion
time on successful trials; the paper's per-episode metrics; and lists the excluded participants.
It writes ``DIR/study_report.md``, ``DIR/study_results.json`` and, when the trials have episode
files, the per-episode ``blendagger analyze`` report (participant random) in ``DIR/episodes/``.
Questionnaire scoring is ``server.analysis.questionnaires``' (the lab stores the same scores).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

from server.analysis.episode_metrics import MetricsConfig, TrainingData
from server.analysis.exceptions import AnalysisError
from server.analysis.interventions import MeanSd, mean_sd
from server.analysis.pipeline import load_episodes
from server.analysis.questionnaires import LIKERT_FROM_ID
from server.analysis.reliability import Alpha, cronbach_alpha
from server.analysis.report import render_report
from server.analysis.results import METRICS, ExperimentResults, method_order
from server.analysis.study_comparison import MeasureComparison, StudyComparisonConfig, compare_study
from server.analysis.study_pipeline import (
    COMPLETION_TIME,
    EPISODE_METRICS,
    SUCCESS,
    Observation,
    StudyExport,
    episode_metrics,
    metric_observations,
    questionnaire_observations,
    read_export,
    trial_observations,
)

TLX_MEASURES = ("tlx_weighted", "tlx_raw")


@dataclass(frozen=True)
class StudyAnalysisConfig:
    reference: str | None = None  # None: blendagger, else the first method
    comparison: StudyComparisonConfig = field(default_factory=StudyComparisonConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)


class StudyAnalysis(NamedTuple):
    report: Path
    comparisons: list[MeasureComparison]
    alphas: dict[str, Alpha]
    excluded: list[tuple[str, str]]  # (pseudonym, reason)
    warnings: list[str]


_LABELS = {
    SUCCESS: "Success during collection (share of trials)",
    COMPLETION_TIME: "Completion time, successful trials (s)",
    "tlx_weighted": "NASA-TLX, weighted",
    "tlx_raw": "NASA-TLX, raw",
}


def measure_label(measure: str) -> str:
    if measure in _LABELS:
        return _LABELS[measure]
    if measure.startswith("likert:"):
        scale = measure.split(":", 1)[1]
        return f"Likert: {LIKERT_FROM_ID[scale].name}" if scale in LIKERT_FROM_ID else f"Likert: {scale}"
    if measure.startswith("item:"):
        return f"Item {measure.split(':', 1)[1]}"
    return METRICS[measure][0] if measure in METRICS else measure


def scale_alphas(export: StudyExport) -> dict[str, Alpha]:
    """Cronbach's alpha of each Likert scale over the included participants' trial-set
    questionnaires (rows) and the scale's items (columns), reverse-coded items turned around."""
    keep = export.included
    table: dict[str, dict[tuple[str, int], dict[str, float]]] = defaultdict(lambda: defaultdict(dict))
    reverse: dict[str, dict[str, bool]] = defaultdict(dict)
    for answer in export.answers:
        if answer.questionnaire != "likert" or answer.pseudonym not in keep:
            continue
        try:
            value = float(answer.value)
        except ValueError:
            raise AnalysisError(
                f"answers.csv: item {answer.item} has a non-numeric value {answer.value!r}"
            ) from None
        table[answer.scale][(answer.pseudonym, answer.study_set)][answer.item] = value
        reverse[answer.scale][answer.item] = answer.reverse
    alphas = {}
    for scale, rows in sorted(table.items(), key=lambda kv: _scale_order(kv[0])):
        if scale not in LIKERT_FROM_ID:
            raise AnalysisError(
                f"answers.csv: unknown Likert scale {scale!r}; known: {', '.join(LIKERT_FROM_ID)}"
            )
        spec = LIKERT_FROM_ID[scale]
        items = sorted(reverse[scale])
        matrix = [[row.get(item, math.nan) for item in items] for _, row in sorted(rows.items())]
        try:
            alphas[scale] = cronbach_alpha(matrix, [reverse[scale][i] for i in items], spec.min, spec.max)
        except AnalysisError:
            alphas[scale] = Alpha(math.nan, len(matrix), len(items))
    return alphas


def _scale_order(scale: str) -> tuple[int, str]:
    """The paper's order of the Likert scales; unknown ones last."""
    order = list(LIKERT_FROM_ID)
    return (order.index(scale) if scale in order else len(order), scale)


def _fmt(value: float, digits: int = 2) -> str:
    if value is None or math.isnan(value):
        return "—"
    if math.isinf(value):
        return "∞"
    if value != 0 and (abs(value) >= 1e4 or abs(value) < 10 ** (-digits)):
        return f"{value:.{digits}e}"
    return f"{value:.{digits}f}"


def _mean_sd(summary: MeanSd, digits: int = 2) -> str:
    if summary.n == 0:
        return "—"
    if summary.n == 1:
        return _fmt(summary.mean, digits)
    return f"{_fmt(summary.mean, digits)} ± {_fmt(summary.sd, digits)}"


def _per_method(observations: Sequence[Observation], measure: str, methods: Sequence[str]) -> list[str]:
    """One cell per method: mean ± SD over participants' means (n participants)."""
    cells = []
    for method in methods:
        per: dict[str, list[float]] = defaultdict(list)
        for o in observations:
            if o.measure == measure and o.method == method:
                per[o.participant].append(o.value)
        summary = mean_sd([sum(v) / len(v) for v in per.values()])
        cells.append(f"{_mean_sd(summary)} ({summary.n})")
    return cells


def _bf_table(comparisons: Sequence[MeasureComparison]) -> list[str]:
    head = [
        "Measure",
        "A",
        "B",
        "A: mean ± SD",
        "B: mean ± SD",
        "n",
        "BF10 RM-ANOVA (participant random)",
        "Shapiro-Wilk W (p)",
        "BF10 signed rank",
        "BF10 read",
        "reading",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in comparisons:
        normality = "—" if math.isnan(c.shapiro_p) else f"{c.shapiro_w:.3f} ({c.shapiro_p:.3f})"
        if c.skewed:
            normality += " skewed"
        row = [
            measure_label(c.measure),
            c.method_a,
            c.method_b,
            _mean_sd(c.a, 3),
            _mean_sd(c.b, 3),
            str(c.n_participants),
            _fmt(c.anova_bf10),
            normality,
            _fmt(c.signed_rank_bf10),
            f"{_fmt(c.bf10)} ({c.test})",
            c.interpretation,
        ]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _success_table(export: StudyExport, methods: Sequence[str]) -> list[str]:
    counts: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for t in export.study_trials():
        if t.success is not None:
            cell = counts[(t.method, t.policy)]
            cell[0] += int(t.success)
            cell[1] += 1
    policies = sorted({policy for _, policy in counts})
    lines = [
        "| Method | " + " | ".join(f"policy `{p}`" for p in policies) + " |",
        "|" + "---|" * (len(policies) + 1),
    ]
    for method in methods:
        cells = []
        for policy in policies:
            done, total = counts.get((method, policy), [0, 0])
            cells.append(f"{done / total:.2f} ({done}/{total})" if total else "—")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


def _methods(observations: Sequence[Observation], reference: str | None) -> tuple[str, list[str]]:
    methods = sorted({o.method for o in observations}, key=method_order)
    if len(methods) < 2:
        raise AnalysisError(f"the study export has {len(methods)} method(s) with data; comparing needs two")
    base = reference if reference is not None else methods[0]
    if base not in methods:
        raise AnalysisError(f"reference method {base!r} has no data; methods: {', '.join(methods)}")
    return base, [m for m in methods if m != base]


def analyze_study(
    export_dir: Path,
    out: Path,
    training: Sequence[Path] = (),
    config: StudyAnalysisConfig | None = None,
) -> StudyAnalysis:
    """Read the export, compute every comparison and write the report (module docstring)."""
    cfg = config or StudyAnalysisConfig()
    export = read_export(export_dir)
    warnings: list[str] = []
    demos = [e for e in load_episodes(training, cfg.metrics.joint_key).episodes] if training else []
    train = TrainingData.from_episodes(demos, (), cfg.metrics.joint_key, cfg.metrics.state) if demos else None
    records, episode_warnings = episode_metrics(export, train, cfg.metrics)
    warnings += episode_warnings
    observations = (
        trial_observations(export) + questionnaire_observations(export) + metric_observations(records)
    )
    reference, others = _methods(observations, cfg.reference)
    methods = [reference, *others]
    present = {o.measure for o in observations}
    questionnaire = sorted(m for m in present if m.startswith(("likert:", "item:")))
    measures = [
        m for m in (SUCCESS, COMPLETION_TIME, *TLX_MEASURES, *questionnaire, *EPISODE_METRICS) if m in present
    ]
    comparisons = compare_study(observations, measures, reference, others, cfg.comparison)
    alphas = scale_alphas(export)
    excluded = [(p.pseudonym, p.exclusion_reason) for p in export.excluded]

    out.mkdir(parents=True, exist_ok=True)
    name = export.design.get("name", export_dir.name)
    n_included = len(export.included)
    lines = [f"# User study analysis: {name}", "", f"- export: `{export_dir}`"]
    lines += [f"- participants analysed: {n_included}; excluded: {len(excluded)}", ""]
    lines += ["## Excluded participants", ""]
    if excluded:
        lines += [
            "| Participant | reason |",
            "|---|---|",
            *[f"| {p} | {r or '—'} |" for p, r in excluded],
            "",
        ]
    else:
        lines += ["None.", ""]
    lines += [
        "## How the Bayes factors are computed",
        "",
        "Per measure, cell means per participant, method and policy. RM-ANOVA (JZS, as the paper's",
        "anovaBF): `y ~ method + policy + participant` against `y ~ policy + participant`, method",
        "and policy fixed, participant random. Shapiro-Wilk on the paired differences (per participant,",
        f"A - B averaged over policies); p < {cfg.comparison.normality_p} counts as skewed, and then the",
        "signed-rank BF (van Doorn et al. 2020, Cauchy r = sqrt(2)/2) is the one read. Reading: > 3",
        "evidence for an effect, < 1/3 against, otherwise inconclusive.",
        "",
        "## Success during collection (trial sets; share of trials)",
        "",
        *_success_table(export, methods),
        "",
        "## Completion time on successful trials (s; participants' means)",
        "",
        "| Method | mean ± SD (participants) |",
        "|---|---|",
        *[
            f"| {m} | {c} |"
            for m, c in zip(methods, _per_method(observations, COMPLETION_TIME, methods), strict=True)
        ],
        "",
        "## Workload: NASA-TLX (participants' means)",
        "",
        "| Method | weighted | raw |",
        "|---|---|---|",
    ]
    weighted = _per_method(observations, "tlx_weighted", methods)
    raw = _per_method(observations, "tlx_raw", methods)
    lines += [f"| {m} | {w} | {r} |" for m, w, r in zip(methods, weighted, raw, strict=True)]
    lines += [
        "",
        "## Likert scales",
        "",
        "| Scale | Cronbach's alpha (questionnaires, items) | " + " | ".join(methods) + " |",
    ]
    lines.append("|" + "---|" * (len(methods) + 2))
    for scale, alpha in alphas.items():
        label = LIKERT_FROM_ID[scale].name
        cells = _per_method(observations, f"likert:{scale}", methods)
        lines.append(f"| {label} | {_fmt(alpha.alpha)} ({alpha.n}, {alpha.k}) | " + " | ".join(cells) + " |")
    lines += ["", "## Bayes factors (participant level)", "", *_bf_table(comparisons), ""]
    if records:
        results = ExperimentResults(
            tuple(replace(r.metrics, participant=r.trial.pseudonym, method=r.trial.method) for r in records),
            {"export": str(export_dir)},
        )
        render_report(results, out / "episodes", None, block="participant", reference=reference)
        lines += [
            "The per-episode analysis (`blendagger analyze`, participant random):",
            "[episodes/report.md](episodes/report.md)",
            "",
        ]
    if warnings:
        lines += ["## Warnings", "", *[f"- {w}" for w in warnings], ""]
    report = out / "study_report.md"
    report.write_text("\n".join(lines) + "\n")
    payload: dict[str, Any] = {
        "export": str(export_dir),
        "excluded": [{"participant": p, "reason": r} for p, r in excluded],
        "alphas": {s: a._asdict() for s, a in alphas.items()},
        "comparisons": [{**c._asdict(), "a": c.a._asdict(), "b": c.b._asdict()} for c in comparisons],
        "warnings": warnings,
    }
    (out / "study_results.json").write_text(json.dumps(_finite(payload), indent=1, allow_nan=False))
    return StudyAnalysis(report, comparisons, alphas, excluded, warnings)


def _finite(value: Any) -> Any:
    """The payload with nan and inf as None, so the file is standard JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
