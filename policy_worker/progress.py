"""Training progress as typed values: what the trainer reports after every gradient step.

``policy_worker.training`` calls an ``on_progress(TrainingProgress)`` callback after each step
(on rank 0 under DDP); the CLI draws it with :class:`TqdmProgressBar`, the lab's jobs store it in
their database row, the experiment runner logs it. Torch-free, like ``policy_worker.config``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, TextIO


@dataclass(frozen=True)
class TrainingProgress:
    """The state after one gradient step.

    step: gradient steps done, 1-based; ``step == total_steps`` after the last one.
    total_steps: steps of the whole run (a resumed run counts the steps done before it).
    loss: this step's training loss (rank 0's batch under DDP); may be nan/inf if training diverged.
    lr: learning rate this step used.
    samples_per_s: training samples per second since this run (or its resume) started.
    elapsed_s: seconds since this run (or its resume) started.
    """

    step: int
    total_steps: int
    loss: float
    lr: float
    samples_per_s: float
    elapsed_s: float

    def __post_init__(self) -> None:
        if not 1 <= self.step <= self.total_steps:
            raise ValueError(f"step must be in [1, total_steps={self.total_steps}], got {self.step}")
        if not (math.isfinite(self.elapsed_s) and self.elapsed_s >= 0.0):
            raise ValueError(f"elapsed_s must be finite and >= 0, got {self.elapsed_s}")
        if not self.samples_per_s >= 0.0:
            raise ValueError(f"samples_per_s must be >= 0, got {self.samples_per_s}")

    @property
    def fraction(self) -> float:
        """Share of the run's steps done, in (0, 1]."""
        return self.step / self.total_steps

    def describe(self) -> str:
        """One line for people: ``training step 12/40: loss 0.0412, 850 samples/s``."""
        return (
            f"training step {self.step}/{self.total_steps}: loss {self.loss:.4g}, "
            f"{self.samples_per_s:.0f} samples/s"
        )


ProgressCallback = Callable[[TrainingProgress], None]


class TqdmProgressBar:
    """A console progress bar fed by the trainer's callback (tqdm draws it on ``stream``).

    Use as a context manager, or call :meth:`close`; the bar also closes itself after the last step.
    """

    def __init__(self, stream: TextIO | None = None, desc: str = "train", mininterval_s: float = 0.5) -> None:
        self._stream = stream if stream is not None else sys.stderr
        self._desc = desc
        self._mininterval_s = mininterval_s
        self._bar: Any = None

    def __call__(self, progress: TrainingProgress) -> None:
        if self._bar is None:
            from tqdm import tqdm  # the worker extra; only the console needs it

            self._bar = tqdm(
                total=progress.total_steps,
                initial=progress.step - 1,  # a resumed run starts part way
                desc=self._desc,
                unit="step",
                file=self._stream,
                mininterval=self._mininterval_s,
            )
        self._bar.set_postfix(
            loss=f"{progress.loss:.4f}", samples_s=f"{progress.samples_per_s:.0f}", refresh=False
        )
        self._bar.update(progress.step - self._bar.n)
        if progress.step == progress.total_steps:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> TqdmProgressBar:
        return self

    def __exit__(
        self, _type: type[BaseException] | None, _value: BaseException | None, _tb: TracebackType | None
    ) -> None:
        self.close()


def console_progress(enabled: bool) -> TqdmProgressBar | None:
    """The CLI's callback: a stderr progress bar (it closes after the last step), or None."""
    return TqdmProgressBar() if enabled else None
