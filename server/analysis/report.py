"""Render the analysis as one Markdown report with PNG figures (matplotlib, Agg backend).

``write_report(results, out_dir, example=episode)`` writes ``report.md``, ``results.json`` and
the figures: success per round per method (bars stacked by the highest subtask reached, seeds
as mean +- SD), alpha over time for an example episode with the intervention spans shaded,
action discontinuity and trajectory distance per method (mean and 95% CI over episodes); and
the tables: the ablation table with responsiveness, alpha during interventions, the metric
means and the Bayes factors with the paper's interpretation (per task, and with several tasks
pooled, task the random effect); with ``loss_logs``, the training
loss curve of each checkpoint (``server.analysis.training_curves``). Without matplotlib the
report is written without figures and says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from server.analysis.comparison import Comparison, compare
from server.analysis.interventions import MeanSd, segment_interventions
from server.analysis.results import (
    METRICS,
    ExperimentResults,
    alpha_by_method,
    collection_summary,
    method_order,
    metric_value,
    responsiveness_by_method,
    success_table,
)
from server.analysis.success_bf import compare_success, partial_progress
from server.analysis.training_curves import loss_section
from server.core.episode_format import Episode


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


def _ci95(values: list[float]) -> tuple[float, float]:
    data = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    if data.size == 0:
        return math.nan, math.nan
    if data.size == 1:
        return float(data[0]), 0.0
    half = float(stats.t.ppf(0.975, data.size - 1) * data.std(ddof=1) / math.sqrt(data.size))
    return float(data.mean()), half


def _pyplot() -> Any:
    try:
        import matplotlib
    except ModuleNotFoundError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure_success(plt: Any, results: ExperimentResults, path: Path) -> bool:
    table = success_table(results)
    if not table:
        return False
    methods = list(table)
    rounds = sorted({r for cells in table.values() for r in cells})
    subtasks = sorted(
        {k for cells in table.values() for c in cells.values() for k in c.highest_subtask_share}
    )
    colours = plt.get_cmap("viridis")(np.linspace(0.15, 0.95, max(len(subtasks), 1)))
    width = 0.8 / len(methods)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(rounds) * len(methods)), 4.0))
    for m_index, method in enumerate(methods):
        for r_index, round_ in enumerate(rounds):
            cell = table[method].get(round_)
            if cell is None:
                continue
            x = r_index + (m_index - (len(methods) - 1) / 2) * width
            bottom = 0.0
            for s_index, subtask in enumerate(subtasks):
                share = cell.highest_subtask_share.get(subtask, 0.0)
                label = f"highest subtask {subtask}" if m_index == 0 and r_index == 0 else None
                ax.bar(x, share, width * 0.9, bottom=bottom, color=colours[s_index], label=label)
                bottom += share
            sd = cell.summary.sd if cell.summary.n > 1 else 0.0
            ax.errorbar(x, cell.summary.mean, yerr=sd, color="black", capsize=3, fmt="_")
            ax.text(x, 1.02, f"{method}\n{cell.summary.mean:.2f}", ha="center", fontsize=6)
    ax.set_xticks(range(len(rounds)), [f"R{r}" for r in rounds])
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("share of evaluation rollouts")
    ax.set_title("Success per round (black: full success, mean ± SD over seeds)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _figure_alpha(plt: Any, episode: Episode, path: Path) -> bool:
    if episode.n_ticks == 0:
        return False
    times = episode.columns["t_monotonic_s"] - episode.columns["t_monotonic_s"][0]
    alpha = episode.columns["alpha"]  # (T, G)
    fig, ax = plt.subplots(figsize=(8.0, 3.0))
    for g, name in enumerate(episode.header.group_names):
        ax.plot(times, alpha[:, g], label=f"alpha {name}", linewidth=1.0, drawstyle="steps-post")
    period = 1.0 / episode.header.control_rate_hz
    for iv in segment_interventions(episode.columns["intervening"]):
        ax.axvspan(times[iv.start], times[iv.stop - 1] + period, color="orange", alpha=0.25, linewidth=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("alpha")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"alpha over time, {episode.header.episode_id} (shaded: interventions)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _figure_metric_bars(
    plt: Any, results: ExperimentResults, names: list[str], title: str, path: Path
) -> bool:
    methods = results.methods()
    collections = results.collections()
    if not collections:
        return False
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(methods) * len(names)), 3.5))
    width = 0.8 / len(names)
    for n_index, name in enumerate(names):
        bars = [_ci95([metric_value(e, name) for e in collections if e.method == m]) for m in methods]
        x = np.arange(len(methods)) + (n_index - (len(names) - 1) / 2) * width
        ax.bar(
            x, [b[0] for b in bars], width * 0.9, yerr=[b[1] for b in bars], capsize=3, label=METRICS[name][0]
        )
    ax.set_xticks(range(len(methods)), methods, rotation=20, fontsize=7)
    ax.set_title(f"{title} (mean, 95% CI over episodes)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _ablation_table(results: ExperimentResults) -> list[str]:
    table = success_table(results)
    responsiveness = responsiveness_by_method(results)
    methods = sorted(set(table) | set(responsiveness), key=method_order)
    rounds = sorted({r for cells in table.values() for r in cells})
    head = [
        "Method",
        *[f"R{r}" + (" (base)" if r == 0 else "") for r in rounds],
        "Responsiveness (s)",
        "never reached",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in methods:
        cells = [_mean_sd(table[method][r].summary) if r in table.get(method, {}) else "—" for r in rounds]
        resp = responsiveness.get(method)
        resp_text = _fmt(resp.median_s) if resp else "—"
        never = f"{resp.n_never_reached}/{resp.n_interventions}" if resp else "—"
        lines.append("| " + " | ".join([method, *cells, resp_text, never]) + " |")
    return lines


def _bf_table(comparisons: list[Comparison]) -> list[str]:
    head = [
        "Metric",
        "A",
        "B",
        "A: mean ± SD (n)",
        "B: mean ± SD (n)",
        "BF10 RM-ANOVA (JZS)",
        "BF10 (BIC approx.)",
        "BF10 paired JZS",
        "pairing",
        "reading",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in comparisons:
        row = [
            METRICS[c.metric][0],
            c.method_a,
            c.method_b,
            f"{_mean_sd(MeanSd(c.n_a, c.mean_a, c.sd_a), 3)} ({c.n_a})",
            f"{_mean_sd(MeanSd(c.n_b, c.mean_b, c.sd_b), 3)} ({c.n_b})",
            _fmt(c.anova_bf10),
            _fmt(c.bic_bf10),
            _fmt(c.paired_bf10),
            c.pairing,
            c.interpretation,
        ]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _success_bf_table(results: ExperimentResults, reference: str | None) -> list[str]:
    outcomes = ["success", *(["subtask>=1"] if partial_progress(results) else [])]
    comparisons = [c for outcome in outcomes for c in compare_success(results, reference, outcome)]
    if not comparisons:
        return []
    lines = [
        "### Success: Bayes factors between methods",
        "",
        "Per round: independent-binomial BF10 (Gunel-Dickey, uniform priors) on the rollouts'",
        "successes; all rounds: RM-ANOVA JZS BF10 on the 0/1 outcomes, method and round fixed,",
        "evaluation start (or task, pooled) random (`server/analysis/success_bf.py`). `subtask>=1`:",
        "the rollout reached the first sub-task (given where some rollouts did without succeeding).",
        "",
        "| outcome | A | B | round | A: reached | B: reached | BF10 | test | reading |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in comparisons:
        round_ = "all" if c.round is None else str(c.round)
        a, b = f"{c.successes_a}/{c.rollouts_a}", f"{c.successes_b}/{c.rollouts_b}"
        row = [c.outcome, c.method_a, c.method_b, round_, a, b, _fmt(c.bf10), c.test, c.interpretation]
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def _task_section(
    results: ExperimentResults, task: str, out_dir: Path, plt: Any, block: str, reference: str | None
) -> list[str]:
    slug = "".join(ch if ch.isalnum() else "_" for ch in task)
    lines = [f"## Task `{task}`", ""]
    figures: list[tuple[str, str, Callable[[Path], bool]]] = [
        (f"success_{slug}.png", "Success per round", lambda p: _figure_success(plt, results, p)),
        (
            f"discontinuity_{slug}.png",
            "Action discontinuity",
            lambda p: _figure_metric_bars(
                plt, results, ["discontinuity_start", "discontinuity_end"], "Action discontinuity", p
            ),
        ),
        (
            f"trajectory_{slug}.png",
            "Trajectory distance",
            lambda p: _figure_metric_bars(plt, results, ["trajectory_distance"], "Trajectory distance", p),
        ),
    ]
    if plt is not None:
        for name, caption, draw in figures:
            if draw(out_dir / name):
                lines += [f"![{caption}]({name})", ""]
    lines += ["### Success (seeds: mean ± SD) and responsiveness", "", *_ablation_table(results), ""]
    lines += [
        "Responsiveness: median over interventions of the time from onset until the executed",
        "action is within 20% of the commanded direction (cos >= 0.8) and speed (|ratio - 1| <= 0.2);",
        "interventions that never get there count as slower than all others.",
        "",
    ]
    lines += _success_bf_table(results, reference)
    alpha = alpha_by_method(results)
    times = collection_summary(results, "collection_time_s")
    lines += [
        "### Alpha during interventions and collection time",
        "",
        "| Method | alpha mean (SD) | samples | collection time per episode (s) |",
        "|---|---|---|---|",
    ]
    empty = MeanSd(0, math.nan, math.nan)
    for method in results.methods():
        a, duration = alpha.get(method, empty), _mean_sd(times.get(method, empty))
        lines.append(f"| {method} | {_fmt(a.mean)} ({_fmt(a.sd)}) | {a.n} | {duration} |")
    lines += [
        "",
        "### Bayes factors between methods",
        "",
        *_bf_table(compare(results, block, _reference(results, reference))),
        "",
    ]
    return lines


def _pooled_section(results: ExperimentResults, reference: str | None) -> list[str]:
    """With episodes of several tasks: the methods compared over all of them, task the random
    effect (the paper's "Experts" column), beside the per-task tables."""
    collected = [t for t in results.tasks() if any(e.task == t for e in results.collections())]
    evaluated = [t for t in results.tasks() if any(e.task == t for e in results.evaluations())]
    if max(len(collected), len(evaluated)) < 2:
        return []
    lines = ["## All tasks pooled (task as the random effect)", ""]
    if len(collected) >= 2:
        lines += [
            f"Collection episodes of {', '.join(f'`{t}`' for t in collected)}: `y ~ method + round + task`",
            "against `y ~ round + task`, task random (the paper's analysis of the expert data).",
            "",
            *_bf_table(compare(results, "task", _reference(results, reference))),
            "",
        ]
    if len(evaluated) >= 2:
        lines += _success_bf_table(results, reference)
    return lines


def _reference(results: ExperimentResults, reference: str | None) -> str | None:
    """The requested reference if this task has it, else the first method (BlenDAgger first)."""
    methods = {e.method for e in results.collections()}
    return reference if reference in methods else None


def render_report(
    results: ExperimentResults,
    out_dir: Path,
    example: Episode | None = None,
    block: str = "task",
    reference: str | None = None,
    loss_logs: Sequence[Path] = (),
) -> Path:
    """Write ``report.md`` (and figures, ``results.json``) into ``out_dir``; returns the report path.

    ``loss_logs``: checkpoints' ``losses.csv`` files, plotted in a "Training loss" section."""
    out_dir.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    lines = ["# BlenDAgger analysis report", ""]
    for key, value in results.notes.items():
        lines.append(f"- {key}: `{value}`")
    lines += [
        "",
        "Bayes factors BF10 for the method effect: RM-ANOVA (JZS) = the model of BayesFactor::anovaBF",
        f"(Rouder et al. 2012): method and round fixed (r = 1/2), {block} random (r = 1),",
        f"`y ~ method + round + {block}` against `y ~ round + {block}`; BIC = its unit-information",
        "approximation (Wagenmakers 2007); paired = JZS t test on matched units, Cauchy r = sqrt(2)/2",
        "(ttestBF's default). Reading (of the RM-ANOVA BF): > 3 evidence for an effect, < 1/3",
        "evidence against, otherwise inconclusive.",
        "",
    ]
    if plt is None:
        lines += ["_matplotlib is not installed (`pip install blendagger[analysis]`): no figures._", ""]
    if plt is not None and example is not None and _figure_alpha(plt, example, out_dir / "alpha_example.png"):
        lines += ["![alpha over time](alpha_example.png)", ""]
    for task in results.tasks():
        lines += _task_section(results.for_task(task), task, out_dir, plt, block, reference)
    lines += _pooled_section(results, reference)
    lines += loss_section(loss_logs, out_dir, plt)
    results.to_json(out_dir / "results.json")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
