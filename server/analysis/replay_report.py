"""Tables and figures of a counterfactual (open-loop) replay: one table per mode, one figure per episode.

The metrics of a replay (``server.analysis.replay``), per episode and pooled over episodes:

* **alpha during interventions**: alpha of the controlled groups at intervention steps
  (``interventions.alpha_during_interventions``), with the replay's own intervention flags (a
  changed deadzone changes them);
* **discontinuity** at onset and release of each intervention, of the *blended* action over the
  arm's dims (the executed action, after safety clamping, exists only for the recording; the
  recorded row uses the recorded blended action so the two compare like for like);
* **blended vs human**: the mean ||blended - human|| over the arm dims at intervention steps, how
  far the executed action strays from the operator's command;
* **max abs delta alpha**: the largest change of alpha from the recording, any tick and group
  (0 when the replay reproduces it, e.g. under the recorded mode and parameters).

Every title and header says "open-loop": the robot would have moved differently.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from server.analysis.interventions import ARM_DIMS, MeanSd, alpha_during_interventions, pool_mean_sd
from server.analysis.replay import OPEN_LOOP, ReplayedEpisode


class ReplayRow(NamedTuple):
    """One row of a replay table (one episode, or ``all`` pooled)."""

    episode: str
    mode: str
    n_ticks: int
    intervention_steps: int
    alpha_during: MeanSd
    discontinuity_onset: float  # mean over interventions (nan: none)
    discontinuity_release: float
    blended_human_distance: float  # mean over intervention steps (nan: none)
    max_alpha_change: float  # vs the recording
    note: str


COLUMNS = (
    "episode",
    "mode",
    "ticks",
    "intervention steps",
    "mean alpha during interventions",
    "discontinuity at onset",
    "discontinuity at release",
    "blended vs human distance",
    "max abs delta alpha vs recorded",
    "note",
)


def _finite_mean(values: np.ndarray[Any, Any]) -> float:
    data = values[np.isfinite(values)]
    return float(data.mean()) if data.size else math.nan


def row(name: str, replays: Sequence[ReplayedEpisode], recordings: Sequence[ReplayedEpisode]) -> ReplayRow:
    """The metrics of ``replays`` pooled (one episode, or many), against their ``recordings``."""
    alphas = [alpha_during_interventions(r.alpha, r.intervening) for r in replays]
    onset = np.concatenate([r.discontinuity.start for r in replays]) if replays else np.zeros(0)
    release = np.concatenate([r.discontinuity.end for r in replays]) if replays else np.zeros(0)
    distances = [
        np.linalg.norm((r.blended - r.human)[r.any_intervening][:, list(ARM_DIMS)], axis=1) for r in replays
    ]
    change = [
        float(np.abs(r.alpha - rec.alpha).max(initial=0.0))
        for r, rec in zip(replays, recordings, strict=True)
    ]
    notes = sorted({r.note for r in replays if r.note})
    return ReplayRow(
        name,
        ", ".join(dict.fromkeys(r.mode for r in replays)),
        sum(int(r.alpha.shape[0]) for r in replays),
        sum(int(r.any_intervening.sum()) for r in replays),
        pool_mean_sd(alphas),
        _finite_mean(onset),
        _finite_mean(release),
        _finite_mean(np.concatenate(distances)) if distances else math.nan,
        max(change, default=0.0),
        "; ".join(notes),
    )


def table(replays: Sequence[ReplayedEpisode], recordings: Sequence[ReplayedEpisode]) -> list[ReplayRow]:
    """One row per episode, then ``all`` (pooled) when there are several."""
    rows = [row(r.episode_id, [r], [rec]) for r, rec in zip(replays, recordings, strict=True)]
    if len(replays) > 1:
        rows.append(row("all", replays, recordings))
    return rows


def _cell(value: object) -> str:
    if isinstance(value, MeanSd):
        if value.n == 0:
            return "-"
        sd = f" ± {value.sd:.3f}" if math.isfinite(value.sd) else ""
        return f"{value.mean:.3f}{sd} (n={value.n})"
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.4f}"
    return str(value)


def _cells(r: ReplayRow) -> list[str]:
    return [_cell(v) for v in r]


def markdown_table(title: str, rows: Sequence[ReplayRow]) -> list[str]:
    lines = [f"## {title}", "", "| " + " | ".join(COLUMNS) + " |", "|" + " --- |" * len(COLUMNS)]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in _cells(r)) + " |" for r in rows]
    return [*lines, ""]


def write_csv(path: Path, rows: Sequence[ReplayRow]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as file:
        writer = csv.writer(file)
        writer.writerow(
            [f"{OPEN_LOOP} replay: {c}" if c not in ("episode", "mode", "note") else c for c in COLUMNS]
        )
        for r in rows:
            alpha = r.alpha_during
            writer.writerow(
                [
                    r.episode,
                    r.mode,
                    r.n_ticks,
                    r.intervention_steps,
                    "" if alpha.n == 0 else f"{alpha.mean:.6g}",
                    *(
                        "" if math.isnan(v) else f"{v:.6g}"
                        for v in (r.discontinuity_onset, r.discontinuity_release)
                    ),
                    "" if math.isnan(r.blended_human_distance) else f"{r.blended_human_distance:.6g}",
                    f"{r.max_alpha_change:.6g}",
                    r.note,
                ]
            )


def slug(name: str) -> str:
    """A file-name-safe form of a mode or episode name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "x"


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figure(
    path: Path, recording: ReplayedEpisode, replays: Sequence[ReplayedEpisode], groups: Sequence[str]
) -> None:
    """Recorded vs replayed alpha per group over time, intervention steps shaded."""
    plt = _pyplot()
    n_groups = len(groups)
    fig, axes = plt.subplots(n_groups, 1, figsize=(9.0, 1.9 * n_groups + 0.8), sharex=True, squeeze=False)
    ticks = np.arange(recording.alpha.shape[0])
    for g, ax in enumerate(axes[:, 0]):
        flags = recording.intervening[:, g]
        ax.fill_between(ticks, 0.0, 1.0, where=flags, color="0.88", step="mid", label="recorded intervention")
        ax.plot(ticks, recording.alpha[:, g], color="black", lw=1.6, label=recording.mode)
        for replay in replays:
            ax.plot(ticks, replay.alpha[:, g], lw=1.1, ls="--", label=f"{replay.mode} ({OPEN_LOOP})")
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel(f"alpha {groups[g]}")
    axes[-1, 0].set_xlabel("tick")
    axes[0, 0].legend(loc="lower left", fontsize=7, ncol=2)
    fig.suptitle(f"{recording.episode_id}: recorded vs replayed alpha ({OPEN_LOOP} replay)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
