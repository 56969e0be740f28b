"""The training loss log of a checkpoint: ``<checkpoint>/losses.csv``, one row per gradient step.

The trainer (``policy_worker.training``) writes it; the reports (``server.analysis``) read it, so
the file name and columns live here, where both may import them. Columns:

    step           gradient steps done, 1-based (the row of the first step says 1)
    loss           the step's training loss (rank 0's batch under DDP)
    lr             learning rate the step used
    samples_per_s  training samples per second since the run (or its resume) started
    elapsed_s      seconds since the run (or its resume) started

Every row is flushed as it is written, so a crashed run keeps the steps it logged. A resumed run
keeps the rows up to the step it resumes from and appends after them; a new run in the same
folder starts a new file.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Final

import numpy as np
import numpy.typing as npt

LOSS_LOG_NAME: Final = "losses.csv"
LOSS_LOG_COLUMNS: Final = ("step", "loss", "lr", "samples_per_s", "elapsed_s")


class LossLogError(ValueError):
    """A loss log that cannot be read: the message names the file, the line and the reason."""


@dataclass(frozen=True)
class LossRow:
    """One gradient step: ``step`` 1-based, ``lr`` the rate it used, times since the run began."""

    step: int
    loss: float
    lr: float
    samples_per_s: float
    elapsed_s: float

    def __post_init__(self) -> None:
        if self.step < 1:
            raise ValueError(f"step must be >= 1, got {self.step}")
        if not (math.isfinite(self.elapsed_s) and self.elapsed_s >= 0.0):
            raise ValueError(f"elapsed_s must be finite and >= 0, got {self.elapsed_s}")


@dataclass(frozen=True)
class LossCurve:
    """A whole log as columns: each array is (N,), rows in step order."""

    path: Path
    step: npt.NDArray[np.int64]
    loss: npt.NDArray[np.float64]
    lr: npt.NDArray[np.float64]
    samples_per_s: npt.NDArray[np.float64]
    elapsed_s: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.step.size)


def _format_row(row: LossRow) -> list[str]:
    return [str(row.step), repr(row.loss), repr(row.lr), repr(row.samples_per_s), repr(row.elapsed_s)]


def _parse_rows(path: Path, content: str) -> list[LossRow]:
    if not content.endswith("\n"):  # a crash cut the last row short: drop it
        content = content[: content.rfind("\n") + 1]
    reader = csv.reader(io.StringIO(content))
    header = next(reader, None)
    if header is None:
        return []
    if tuple(header) != LOSS_LOG_COLUMNS:
        raise LossLogError(f"{path}: header {header}, expected {list(LOSS_LOG_COLUMNS)}")
    rows: list[LossRow] = []
    for line_number, cells in enumerate(reader, start=2):
        if len(cells) != len(LOSS_LOG_COLUMNS):
            raise LossLogError(f"{path}:{line_number}: {len(cells)} cells, expected {len(LOSS_LOG_COLUMNS)}")
        try:
            row = LossRow(int(cells[0]), *(float(c) for c in cells[1:]))
        except ValueError as exc:
            raise LossLogError(f"{path}:{line_number}: {exc}") from None
        if rows and row.step <= rows[-1].step:
            raise LossLogError(f"{path}:{line_number}: step {row.step} after {rows[-1].step}")
        rows.append(row)
    return rows


def read_loss_rows(path: Path) -> list[LossRow]:
    """The rows of ``path`` in order; a last row cut short by a crash is dropped."""
    with open(path, newline="", encoding="utf-8") as text:
        return _parse_rows(path, text.read())


def read_loss_log(path: Path) -> LossCurve:
    """``path`` (a ``losses.csv``) as arrays; raises :class:`LossLogError` when malformed."""
    rows = read_loss_rows(Path(path))

    def column(name: str) -> npt.NDArray[np.float64]:
        return np.array([getattr(r, name) for r in rows], dtype=np.float64)

    return LossCurve(
        Path(path),
        np.array([r.step for r in rows], dtype=np.int64),
        column("loss"),
        column("lr"),
        column("samples_per_s"),
        column("elapsed_s"),
    )


class LossLogWriter:
    """Appends :class:`LossRow` s to a ``losses.csv``, flushing each row.

    ``resume_after_step=None`` starts a new file; an integer keeps the existing rows up to and
    including that step (the rest were logged after the last saved state and will be redone).
    """

    def __init__(self, path: Path, resume_after_step: int | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kept: list[LossRow] = []
        if resume_after_step is not None and self.path.is_file():
            kept = [r for r in read_loss_rows(self.path) if r.step <= resume_after_step]
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as start:
            writer = csv.writer(start, lineterminator="\n")
            writer.writerow(LOSS_LOG_COLUMNS)
            writer.writerows(_format_row(r) for r in kept)
        os.replace(tmp, self.path)
        self._last_step = kept[-1].step if kept else 0
        self._file = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115 (closed in close())
        self._writer = csv.writer(self._file, lineterminator="\n")

    def append(self, row: LossRow) -> None:
        if row.step <= self._last_step:
            raise ValueError(f"step {row.step} is not after the last logged step {self._last_step}")
        self._writer.writerow(_format_row(row))
        self._file.flush()
        self._last_step = row.step

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> LossLogWriter:
        return self

    def __exit__(
        self, _type: type[BaseException] | None, _value: BaseException | None, _tb: TracebackType | None
    ) -> None:
        self.close()
