"""The policy's confidence C, measured: its distribution during and outside interventions, per method.

C = 1 - u_hat drives alpha as much as the operator does (at M = 0.3 and S = 1, C = 1 gives
alpha_tgt 0.78 and C = 0.78 gives 0.40), and u_hat is a normalisation of the raw k-th-neighbour
distance d_k (the 10th and 99th percentiles of held-out training distances by default). This
module reports, per method (``episode_metrics.method_of``) and for the policy ticks (held ticks
have no C) during and outside interventions: the count, quantiles and mean of C, the share of
ticks at C = 0 and at C = 1 (the clip of the normalisation), and the quantiles of the raw
distance d_k where episodes recorded it (``knn_distance``) with the bounds that normalised it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, Final, NamedTuple

import numpy as np
import numpy.typing as npt

from server.analysis.episode_metrics import method_of
from server.core.episode_format import Episode

FloatArray = npt.NDArray[np.float64]
QUANTILES: Final = (0.1, 0.25, 0.5, 0.75, 0.9)


class Distribution(NamedTuple):
    """A sample's count, quantiles (at :data:`QUANTILES`) and mean (nan when empty)."""

    n: int
    quantiles: tuple[float, ...]
    mean: float

    @staticmethod
    def of(values: FloatArray) -> Distribution:
        data = values[np.isfinite(values)]
        if not data.size:
            return Distribution(0, tuple(math.nan for _ in QUANTILES), math.nan)
        return Distribution(
            int(data.size), tuple(float(q) for q in np.quantile(data, QUANTILES)), float(data.mean())
        )


class ConfidenceSplit(NamedTuple):
    """C (and d_k) of one method's policy ticks, during or outside interventions."""

    method: str
    during: bool  # intervention steps (True) or the other policy ticks
    confidence: Distribution
    at_zero: float  # share of ticks with C = 0 (nan when none)
    at_one: float  # share with C = 1
    distance: Distribution  # raw k-th-neighbour distance (n = 0 without the column)
    bounds: tuple[float, float] | None  # the (lo, hi) recorded with the distances (median, if several)


def _share(mask: npt.NDArray[np.bool_]) -> float:
    return float(mask.mean()) if mask.size else math.nan


def _bounds(bounds: FloatArray) -> tuple[float, float] | None:
    finite = bounds[np.isfinite(bounds).all(axis=1)]
    if not finite.size:
        return None
    low, high = np.median(finite, axis=0)
    return float(low), float(high)


def confidence_report(episodes: Iterable[Episode]) -> list[ConfidenceSplit]:
    """Per method (sorted), the during-interventions split, then the outside one."""
    pooled: dict[str, dict[bool, list[tuple[FloatArray, FloatArray, FloatArray]]]] = {}
    for episode in episodes:
        cols = episode.columns
        policy = np.asarray(cols["policy_available"], dtype=bool)
        during = episode.any_intervening
        for flag in (True, False):
            keep = policy & (during if flag else ~during)
            parts = pooled.setdefault(method_of(episode.header), {True: [], False: []})[flag]
            parts.append((cols["confidence"][keep], cols["knn_distance"][keep], cols["knn_bounds"][keep]))
    out = []
    for method in sorted(pooled):
        for flag in (True, False):
            parts = pooled[method][flag]
            c = np.concatenate([p[0] for p in parts]).astype(np.float64)
            d = np.concatenate([p[1] for p in parts]).astype(np.float64)
            b = np.concatenate([p[2] for p in parts]).astype(np.float64).reshape(-1, 2)
            out.append(
                ConfidenceSplit(
                    method,
                    flag,
                    Distribution.of(c),
                    _share(c <= 0.0),
                    _share(c >= 1.0),
                    Distribution.of(d),
                    _bounds(b),
                )
            )
    return out


def _fmt(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.3f}"


def _dist(d: Distribution) -> list[str]:
    return [str(d.n), *(_fmt(q) for q in d.quantiles), _fmt(d.mean)]


def markdown(splits: Sequence[ConfidenceSplit]) -> list[str]:
    """The report as Markdown lines: a table for C, one for the raw distance."""
    q = " | ".join(f"q{int(100 * x)}" for x in QUANTILES)
    lines = [
        "## Confidence C during and outside interventions (recorded, policy ticks)",
        "",
        f"| method | ticks | n | {q} | mean | share C = 0 | share C = 1 |",
        "|" + " --- |" * (6 + len(QUANTILES)),
    ]
    for s in splits:
        where = "during interventions" if s.during else "outside"
        lines.append(
            f"| {s.method} | {where} | "
            + " | ".join(_dist(s.confidence))
            + f" | {_fmt(s.at_zero)} | {_fmt(s.at_one)} |"
        )
    lines += [
        "",
        "## Raw k-th-neighbour distance d_k (episodes with the knn_distance column)",
        "",
        f"| method | ticks | n | {q} | mean | bounds (lo, hi) |",
        "|" + " --- |" * (5 + len(QUANTILES)),
    ]
    for s in splits:
        where = "during interventions" if s.during else "outside"
        bounds = "-" if s.bounds is None else f"{s.bounds[0]:.4g}, {s.bounds[1]:.4g}"
        lines.append(f"| {s.method} | {where} | " + " | ".join(_dist(s.distance)) + f" | {bounds} |")
    if all(s.distance.n == 0 for s in splits):
        lines += ["", "_No episode recorded knn_distance: the raw distance needs episodes recorded with it._"]
    return [*lines, ""]


def as_dict(split: ConfidenceSplit) -> dict[str, Any]:
    """A JSON-able form of one split."""
    return {
        "method": split.method,
        "during_interventions": split.during,
        "confidence": split.confidence._asdict(),
        "share_c_zero": split.at_zero,
        "share_c_one": split.at_one,
        "knn_distance": split.distance._asdict(),
        "knn_bounds": split.bounds,
    }
