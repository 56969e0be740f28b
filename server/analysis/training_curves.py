"""Training loss curves of the checkpoints an analysis covers, from their ``losses.csv``.

:func:`find_loss_logs` collects the logs under the analysed folders (an experiment keeps each
fine-tuned checkpoint beside its round's episodes); :func:`loss_section` writes the report's
"Training loss" section: one figure with a panel per group of checkpoints (the first folder of
the label: a method, or ``base``) and a table of steps, first and final loss and throughput.
A malformed log is listed in the section and skipped; it never stops the report.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from server.core.loss_log import LOSS_LOG_NAME, LossCurve, LossLogError, read_loss_log

FIGURE_NAME = "training_loss.png"
FINAL_WINDOW_STEPS = 20  # the final loss is the mean over this many last steps
MAX_PANELS = 12
_PLAIN_FOLDERS = ("checkpoint", "methods")  # left out of labels: every experiment has them


class LabelledCurve(NamedTuple):
    label: str  # the checkpoint folder relative to the common root, e.g. "blendagger/round_1/seed_0"
    curve: LossCurve


def find_loss_logs(folders: Iterable[Path]) -> list[Path]:
    """Every ``losses.csv`` under ``folders`` (a folder may itself be a checkpoint), each once."""
    found: dict[Path, None] = {}
    for folder in folders:
        if (folder / LOSS_LOG_NAME).is_file():
            found[(folder / LOSS_LOG_NAME).resolve()] = None
        if folder.is_dir():
            for path in sorted(folder.rglob(LOSS_LOG_NAME)):
                found[path.resolve()] = None
    return list(found)


def _name(folder: Path) -> str:
    while folder.name in _PLAIN_FOLDERS and folder.parent != folder:
        folder = folder.parent
    return folder.name


def _labels(paths: Sequence[Path]) -> list[str]:
    folders = [p.parent for p in paths]
    if len(folders) == 1:
        return [_name(folders[0])]
    root = Path(os.path.commonpath(folders))
    labels = []
    for folder in folders:
        parts = [p for p in folder.relative_to(root).parts if p not in _PLAIN_FOLDERS]
        labels.append("/".join(parts) or _name(folder))
    return labels


def load_curves(paths: Sequence[Path]) -> tuple[list[LabelledCurve], list[str]]:
    """The readable, non-empty logs with their labels, and one problem line per other log."""
    curves: list[LabelledCurve] = []
    problems: list[str] = []
    if not paths:
        return curves, problems
    for label, path in zip(_labels(paths), paths, strict=True):
        try:
            curve = read_loss_log(path)
        except (OSError, LossLogError) as exc:
            problems.append(f"{label}: {exc}")
            continue
        if len(curve) == 0:
            problems.append(f"{label}: {path} has no steps yet")
            continue
        curves.append(LabelledCurve(label, curve))
    return curves, problems


def _smooth(values: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Moving mean over about 2 % of the steps (at least 1): (N,) -> (N,)."""
    window = max(1, values.size // 50)
    if window == 1:
        return values
    kernel = np.ones(window) / window
    padded = np.concatenate([np.full(window - 1, values[0]), values])
    return np.convolve(padded, kernel, mode="valid")


def _figure(plt: Any, curves: list[LabelledCurve], path: Path) -> bool:
    groups: dict[str, list[LabelledCurve]] = {}
    for item in curves:
        groups.setdefault(item.label.split("/")[0], []).append(item)
    names = list(groups)[:MAX_PANELS]
    columns = min(3, len(names))
    rows = math.ceil(len(names) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.5 * columns, 3.2 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        for item in groups[name]:
            finite = np.isfinite(item.curve.loss)
            line = ax.plot(item.curve.step[finite], item.curve.loss[finite], linewidth=0.5, alpha=0.3)
            colour = line[0].get_color()
            label = item.label.removeprefix(name).strip("/") or name
            smooth = _smooth(item.curve.loss[finite])
            ax.plot(item.curve.step[finite], smooth, linewidth=1.2, color=colour, label=label)
        if all(np.all(i.curve.loss[np.isfinite(i.curve.loss)] > 0) for i in groups[name]):
            ax.set_yscale("log")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("step")
        ax.set_ylabel("training loss")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(names) :]:
        ax.set_visible(False)
    fig.suptitle("Training loss per checkpoint (faint: per step; bold: moving mean)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _final(loss: npt.NDArray[np.float64]) -> float:
    tail = loss[-FINAL_WINDOW_STEPS:]
    tail = tail[np.isfinite(tail)]
    return float(tail.mean()) if tail.size else math.nan


def _table(curves: list[LabelledCurve]) -> list[str]:
    lines = [
        f"| Checkpoint | steps | first loss | final loss (last {FINAL_WINDOW_STEPS}) | samples/s |",
        "|---|---|---|---|---|",
    ]
    for item in curves:
        c = item.curve
        lines.append(
            f"| {item.label} | {int(c.step[-1])} | {c.loss[0]:.4g} | {_final(c.loss):.4g} "
            f"| {c.samples_per_s[-1]:.0f} |"
        )
    return lines


def loss_section(logs: Sequence[Path], out_dir: Path, plt: Any) -> list[str]:
    """The report's Markdown lines for ``logs`` (empty when there are none); writes the figure
    into ``out_dir`` when ``plt`` (matplotlib.pyplot) is given."""
    if not logs:
        return []
    curves, problems = load_curves(logs)
    curves.sort(key=lambda c: (c.label.split("/")[0] != "base", c.label))  # the base policy first
    lines = ["## Training loss", ""]
    if curves and plt is not None and _figure(plt, curves, out_dir / FIGURE_NAME):
        lines += [f"![Training loss]({FIGURE_NAME})", ""]
    if curves:
        lines += [*_table(curves), ""]
    if problems:
        lines += ["Loss logs not shown:", "", *[f"- {p}" for p in problems], ""]
    return lines
