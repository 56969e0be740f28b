"""Bayes factors BF10 for comparing methods, interpreted with the paper's thresholds.

* ``jzs_bf10``: the JZS Bayes factor of a one-sample / paired or two-sample t test (Rouder,
  Speckman, Sun, Morey & Iverson 2009, eq. 1), Cauchy prior on the standardised effect with scale
  r = sqrt(2)/2 (BayesFactor's ``rscale = "medium"``, the ``ttestBF`` default). The integral over
  g is done with ``scipy.integrate.quad`` in log g around the integrand's peak and kept in log
  space, so BFs like the paper's 3.8e36 do not overflow. It reproduces ``BayesFactor::ttestBF``
  (see ``tests/analysis/test_bayes.py`` for the published values it is checked against).
* ``bic_bf10``: the BIC approximation of a Bayes factor between nested linear models (Wagenmakers
  2007): BF10 ~= exp((BIC0 - BIC1) / 2) with BIC = N ln(RSS / N) + p ln N (unit-information
  prior). ``rm_anova_bf10`` uses it for the repeated-measures design the paper analyses with
  ``BayesFactor::anovaBF`` (method and round as repeated measures, participant or task as random
  effect): BF of ``y ~ method + round + block`` against ``y ~ round + block``, the random block
  effect entering as block intercepts. This *approximates* anovaBF's BF for the method effect;
  it is not the same number (anovaBF integrates JZS g-priors with scale 0.5 on fixed effects,
  while the unit-information prior is wider and so leans towards the null with small N). The
  JZS version itself is ``anova_bf.rm_anova_jzs_bf10``; the report shows both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy import integrate, optimize

from server.analysis.exceptions import AnalysisError

FloatArray = npt.NDArray[np.float64]

RSCALE_MEDIUM: Final = math.sqrt(2.0) / 2.0
EVIDENCE_FOR: Final = 3.0
EVIDENCE_AGAINST: Final = 1.0 / 3.0


def _log_jzs_integrand(log_g: float, t: float, n_eff: float, df: float, r: float) -> float:
    g = math.exp(log_g)
    a = 1.0 + n_eff * g * r * r
    return (
        -0.5 * math.log(a)
        - 0.5 * (df + 1.0) * math.log1p(t * t / (a * df))
        - 0.5 * math.log(2.0 * math.pi)
        - 1.5 * log_g
        - 1.0 / (2.0 * g)
        + log_g  # dg = g d(log g)
    )


def log_jzs_bf10(t: float, n1: int, n2: int | None = None, r: float = RSCALE_MEDIUM) -> float:
    """ln BF10 of a t test: one-sample/paired (``n2`` None) or independent two-sample."""
    if not math.isfinite(t):
        raise AnalysisError(f"t must be finite, got {t}")
    if r <= 0:
        raise AnalysisError(f"the prior scale r must be positive, got {r}")
    if n2 is None:
        if n1 < 2:
            raise AnalysisError(f"a one-sample/paired test needs n >= 2, got {n1}")
        n_eff, df = float(n1), float(n1 - 1)
    else:
        if n1 < 1 or n2 < 1 or n1 + n2 < 3:
            raise AnalysisError(f"a two-sample test needs n1, n2 >= 1 and n1 + n2 >= 3, got {n1}, {n2}")
        n_eff, df = n1 * n2 / (n1 + n2), float(n1 + n2 - 2)
    args = (t, n_eff, df, r)
    peak = optimize.minimize_scalar(
        lambda u: -_log_jzs_integrand(u, *args), bounds=(-20.0, 40.0), method="bounded"
    )
    u_peak = float(peak.x)
    top = _log_jzs_integrand(u_peak, *args)

    def scaled(u: float) -> float:
        return math.exp(min(_log_jzs_integrand(u, *args) - top, 0.0))

    # Below ln g = -60 the prior's exp(-1 / (2g)) is exactly 0 in floating point; above the peak
    # the integrand decays at least like exp(-(u - u_peak)), so 80 units leave < e^-80 of it.
    left, _ = integrate.quad(scaled, -60.0, u_peak, limit=200, epsabs=0.0, epsrel=1e-10)
    right, _ = integrate.quad(scaled, u_peak, u_peak + 80.0, limit=200, epsabs=0.0, epsrel=1e-10)
    log_null = -0.5 * (df + 1.0) * math.log1p(t * t / df)
    return top + math.log(left + right) - log_null


def jzs_bf10(t: float, n1: int, n2: int | None = None, r: float = RSCALE_MEDIUM) -> float:
    """BF10 of a t test (may be inf for astronomically strong evidence; see ``log_jzs_bf10``)."""
    log_bf = log_jzs_bf10(t, n1, n2, r)
    return math.exp(log_bf) if log_bf < 709.0 else math.inf


class TTestBF(NamedTuple):
    t: float
    n: int  # pairs (paired) or n1 + n2 (two-sample)
    bf10: float
    log_bf10: float
    mean_difference: float  # mean of x - y (paired) or mean(x) - mean(y)


def paired_bf10(x: npt.ArrayLike, y: npt.ArrayLike, r: float = RSCALE_MEDIUM) -> TTestBF:
    """JZS BF10 of a paired t test on x - y (BayesFactor's ``ttestBF(x, y, paired=TRUE)``)."""
    xs, ys = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if xs.shape != ys.shape or xs.ndim != 1:
        raise AnalysisError(f"x and y must be paired 1-D samples, got {xs.shape} and {ys.shape}")
    diff = xs - ys
    if diff.size < 2 or not np.isfinite(diff).all():
        raise AnalysisError(f"a paired test needs >= 2 finite pairs, got {diff.size}")
    sd = float(diff.std(ddof=1))
    if sd == 0.0:
        raise AnalysisError("the paired differences have zero variance: the t statistic is undefined")
    t = float(diff.mean() / (sd / math.sqrt(diff.size)))
    log_bf = log_jzs_bf10(t, diff.size, None, r)
    return TTestBF(t, int(diff.size), _exp(log_bf), log_bf, float(diff.mean()))


def two_sample_bf10(x: npt.ArrayLike, y: npt.ArrayLike, r: float = RSCALE_MEDIUM) -> TTestBF:
    """JZS BF10 of an independent two-sample (pooled-variance) t test."""
    xs, ys = np.asarray(x, dtype=np.float64).ravel(), np.asarray(y, dtype=np.float64).ravel()
    n1, n2 = xs.size, ys.size
    if n1 < 1 or n2 < 1 or n1 + n2 < 3:
        raise AnalysisError(f"a two-sample test needs n1, n2 >= 1 and n1 + n2 >= 3, got {n1}, {n2}")
    pooled = (((xs - xs.mean()) ** 2).sum() + ((ys - ys.mean()) ** 2).sum()) / (n1 + n2 - 2)
    if pooled == 0.0:
        raise AnalysisError("both samples have zero variance: the t statistic is undefined")
    t = float((xs.mean() - ys.mean()) / math.sqrt(pooled * (1.0 / n1 + 1.0 / n2)))
    log_bf = log_jzs_bf10(t, n1, n2, r)
    return TTestBF(t, n1 + n2, _exp(log_bf), log_bf, float(xs.mean() - ys.mean()))


def _exp(log_value: float) -> float:
    return math.exp(log_value) if log_value < 709.0 else math.inf


def _bic(y: FloatArray, design: FloatArray) -> float:
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    rss = float(((y - design @ coef) ** 2).sum())
    n = y.shape[0]
    rank = int(np.linalg.matrix_rank(design))
    # A (numerically) perfect fit: floor the RSS relative to y's spread so ln 0 never happens.
    rss = max(rss, 1e-12 * float(((y - y.mean()) ** 2).sum()))
    return n * math.log(rss / n) + rank * math.log(n)


def bic_bf10(y: npt.ArrayLike, full: npt.ArrayLike, reduced: npt.ArrayLike) -> float:
    """BIC-approximated BF of the full against the nested reduced linear model (designs (N, p))."""
    values = np.asarray(y, dtype=np.float64)
    x1, x0 = np.asarray(full, dtype=np.float64), np.asarray(reduced, dtype=np.float64)
    if values.ndim != 1 or x1.shape[0] != values.shape[0] or x0.shape[0] != values.shape[0]:
        raise AnalysisError("y must be (N,) and both designs (N, p)")
    spread = float(((values - values.mean()) ** 2).sum())
    if spread <= 1e-24 * max(1.0, float((values**2).sum())):
        raise AnalysisError("y has no variance: there is nothing for either model to explain")
    if np.linalg.matrix_rank(x1) >= values.shape[0]:
        raise AnalysisError(f"{values.shape[0]} observations cannot fit a {x1.shape[1]}-column model")
    return _exp((_bic(values, x0) - _bic(values, x1)) / 2.0)


def _dummies(labels: Sequence[object]) -> FloatArray:
    """(N, levels - 1) treatment coding of ``labels`` (first level in sorted order dropped)."""
    levels = sorted({str(label) for label in labels})
    index = {level: i for i, level in enumerate(levels)}
    out = np.zeros((len(labels), max(len(levels) - 1, 0)))
    for row, label in enumerate(labels):
        column = index[str(label)] - 1
        if column >= 0:
            out[row, column] = 1.0
    return out


def rm_anova_bf10(
    y: npt.ArrayLike,
    method: Sequence[object],
    round_: Sequence[object],
    block: Sequence[object],
) -> float:
    """BIC BF10 for the method effect: ``y ~ method + round + block`` vs ``y ~ round + block``."""
    values = np.asarray(y, dtype=np.float64)
    if not (len(method) == len(round_) == len(block) == values.shape[0]):
        raise AnalysisError("y, method, round and block must have the same length")
    if len({str(m) for m in method}) < 2:
        raise AnalysisError("the method effect needs at least two methods")
    ones = np.ones((values.shape[0], 1))
    reduced = np.hstack([ones, _dummies(round_), _dummies(block)])
    full = np.hstack([reduced, _dummies(method)])
    return bic_bf10(values, full, reduced)


def interpret(bf10: float) -> str:
    """The paper's reading (Lee & Wagenmakers): > 3 for, < 1/3 against, else inconclusive."""
    if math.isnan(bf10):
        return "not computed"
    if bf10 > EVIDENCE_FOR:
        return "evidence for an effect"
    if bf10 < EVIDENCE_AGAINST:
        return "evidence against an effect"
    return "inconclusive"
