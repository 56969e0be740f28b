"""Internal consistency of a questionnaire scale: Cronbach's alpha (Cronbach 1951).

    alpha = k / (k - 1) * (1 - sum_j var(item_j) / var(sum_j item_j))

over the n answered questionnaires (rows) and the scale's k items (columns), sample variances
(ddof = 1). Reverse-coded items are turned around (``low + high - value``) first, so that an item
worded against the scale counts with it. The formula is three lines; a dependency (pingouin) for
it would not pay its weight.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from server.analysis.exceptions import AnalysisError


class Alpha(NamedTuple):
    alpha: float  # nan when the total has no variance
    n: int  # complete rows used
    k: int  # items


def reverse_items(
    answers: npt.ArrayLike, reverse: Sequence[bool], low: float, high: float
) -> npt.NDArray[np.float64]:
    """(n, k) answers with the columns flagged in ``reverse`` coded ``low + high - value``."""
    values = np.asarray(answers, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != len(reverse):
        raise AnalysisError(f"answers must be (n, {len(reverse)}), got {values.shape}")
    if not low < high:
        raise AnalysisError(f"the scale needs low < high, got {low}, {high}")
    out = values.copy()
    flags = np.asarray(reverse, dtype=bool)
    out[:, flags] = low + high - values[:, flags]
    return out


def cronbach_alpha(
    answers: npt.ArrayLike,
    reverse: Sequence[bool] | None = None,
    low: float = 1.0,
    high: float = 7.0,
) -> Alpha:
    """Cronbach's alpha of (n, k) item answers; rows with a missing (nan) answer are left out.
    ``reverse`` flags reverse-coded items on the ``low``..``high`` scale."""
    values = np.asarray(answers, dtype=np.float64)
    if values.ndim != 2:
        raise AnalysisError(f"answers must be a (questionnaires, items) table, got shape {values.shape}")
    k = values.shape[1]
    if k < 2:
        raise AnalysisError(f"Cronbach's alpha needs at least 2 items, got {k}")
    if reverse is not None:
        values = reverse_items(values, reverse, low, high)
    complete = values[np.isfinite(values).all(axis=1)]  # (n, k)
    n = complete.shape[0]
    if n < 2:
        raise AnalysisError(f"Cronbach's alpha needs at least 2 complete rows, got {n}")
    total_var = float(complete.sum(axis=1).var(ddof=1))
    if total_var == 0.0:
        return Alpha(math.nan, n, k)
    item_var = float(complete.var(axis=0, ddof=1).sum())
    return Alpha(k / (k - 1) * (1.0 - item_var / total_var), n, k)
