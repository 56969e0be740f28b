"""A rank-based Bayes factor for paired data: van Doorn, Ly, Marsman & Wagenmakers (2020),
"Bayesian rank-based hypothesis testing for the rank sum test, the signed rank test, and
Spearman's rho" (J. Appl. Stat. 47(16)), the signed-rank test.

The model: the paired differences d_i are monotone transforms of latent z_i ~ N(delta, 1), so the
data only say (a) the sign of each z_i and (b) the order of the |z_i| (the ranks of |d_i|). The
prior on the standardised effect is delta ~ Cauchy(0, r), written as delta | g ~ N(0, g),
g ~ InvGamma(1/2, r^2 / 2). A Gibbs sampler alternates

* |z_i| | rest ~ N(s_i delta, 1) truncated to the interval between the neighbouring ranks'
  |z| (0 below the smallest); s_i = sign(d_i);
* delta | z, g ~ N(n zbar / (n + 1/g), 1 / (n + 1/g));
* g | delta ~ InvGamma(1, (delta^2 + r^2) / 2),

and BF10 is the Savage-Dickey ratio p(delta = 0) / p(delta = 0 | data). Two choices differ from
the authors' R code, both standard: the |z| are updated in two blocks (ranks of even and of odd
tie-group index are conditionally independent given the others, so a whole block is drawn at
once), and the posterior density at 0 is the Rao-Blackwell average of the conditional normal
density of delta (exact given z and g) instead of a kernel density estimate of the delta draws.
Differences of exactly 0 carry no sign and are dropped, as in Wilcoxon's test. Far from 0
(BF10 in the hundreds and beyond) the estimate carries Monte Carlo error of a factor of a few,
like any Savage-Dickey estimate in the posterior's tail; near the thresholds 1/3 and 3 it is tight.

No Python package implements this test (``BayesFactor`` and the authors' code are R), hence the
sampler here; it is seeded, so a report is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy import special, stats

from server.analysis.bayes import RSCALE_MEDIUM
from server.analysis.exceptions import AnalysisError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SignedRankConfig:
    """The sampler's size and seed; the prior's Cauchy scale r (ttestBF's "medium" by default)."""

    n_samples: int = 1000  # kept draws per chain
    n_burnin: int = 100  # discarded draws per chain
    n_chains: int = 4
    rscale: float = RSCALE_MEDIUM
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_samples < 10 or self.n_burnin < 0 or self.n_chains < 1:
            raise AnalysisError("n_samples >= 10, n_burnin >= 0 and n_chains >= 1 are needed")
        if not self.rscale > 0:
            raise AnalysisError(f"the prior scale r must be positive, got {self.rscale}")


class SignedRankBF(NamedTuple):
    bf10: float
    log_bf10: float
    n: int  # non-zero differences used
    n_zero: int  # zero differences dropped
    delta_mean: float  # posterior mean of the latent standardised effect
    w_plus: float  # Wilcoxon's W+ of the differences (sum of the positive ones' ranks)


def _truncated_normal(
    rng: np.random.Generator, mean: FloatArray, lower: FloatArray, upper: FloatArray
) -> FloatArray:
    """One draw per element of N(mean, 1) truncated to (lower, upper), by the inverse CDF.

    ``scipy.stats.truncnorm.rvs`` does the same but costs ~100x more per call, and the sampler
    calls this twice per sweep. Intervals above the mean are mirrored below it and the CDF is
    worked in log space (``log_ndtr``), so tails a few SD out keep their precision."""
    a, b = lower - mean, upper - mean
    flip = a > 0.0  # mirror (a, b) to (-b, -a): the interval then reaches below the mean
    a, b = np.where(flip, -b, a), np.where(flip, -a, b)
    log_a, log_b = special.log_ndtr(a), special.log_ndtr(b)  # log_a <= log_b <= ln Phi(|a|)
    u = rng.random(a.shape)
    # ln(Phi(a) + u (Phi(b) - Phi(a))) = ln Phi(b) + ln(u + (1 - u) Phi(a) / Phi(b))
    log_p = log_b + np.log(u + (1.0 - u) * np.exp(log_a - log_b))
    x = special.ndtri(np.exp(log_p))
    x = np.clip(x, a, b)  # rounding at the ends
    return np.asarray(mean + np.where(flip, -x, x), dtype=np.float64)


def _bounds(
    abs_z: FloatArray, starts: npt.NDArray[np.int64], group: npt.NDArray[np.int64]
) -> tuple[FloatArray, FloatArray]:
    """(lower, upper) for each element (sorted by rank, tie groups contiguous from ``starts``):
    the largest |z| of the tie group below (0 for the first), the smallest of the group above."""
    group_max = np.maximum.reduceat(abs_z, starts, axis=-1)  # (C, n_groups)
    group_min = np.minimum.reduceat(abs_z, starts, axis=-1)
    edge = np.zeros((*abs_z.shape[:-1], 1))
    below = np.concatenate([edge, group_max[..., :-1]], axis=-1)
    above = np.concatenate([group_min[..., 1:], edge + np.inf], axis=-1)
    return below[..., group], above[..., group]


def signed_rank_bf10(
    x: npt.ArrayLike, y: npt.ArrayLike | None = None, config: SignedRankConfig | None = None
) -> SignedRankBF:
    """BF10 of the signed-rank test on ``x - y`` (or on ``x`` against 0 when ``y`` is None)."""
    cfg = config or SignedRankConfig()
    xs = np.asarray(x, dtype=np.float64).ravel()
    diff = xs if y is None else xs - np.asarray(y, dtype=np.float64).ravel()
    if y is not None and np.asarray(y).size != xs.size:
        raise AnalysisError(
            f"x and y must be paired samples of one length, got {xs.size} and {np.asarray(y).size}"
        )
    if not np.isfinite(diff).all():
        raise AnalysisError("the differences must be finite")
    nonzero = diff[diff != 0.0]
    n = int(nonzero.size)
    if n < 2:
        raise AnalysisError(f"a signed-rank test needs >= 2 non-zero differences, got {n}")
    ranks = stats.rankdata(np.abs(nonzero), method="average")  # (n,)
    w_plus = float(ranks[nonzero > 0].sum())
    order = np.argsort(ranks, kind="stable")  # work in rank order: tie groups are contiguous
    ranks, signs = ranks[order], np.sign(nonzero[order])  # (n,) each
    _, starts, counts = np.unique(ranks, return_index=True, return_counts=True)
    group = np.repeat(np.arange(starts.size), counts).astype(np.int64)  # (n,) tie-group index
    starts = starts.astype(np.int64)
    even = group % 2 == 0

    rng = np.random.default_rng(cfg.seed)
    r2 = cfg.rscale**2
    chains = cfg.n_chains  # run side by side: every array below has a leading chain axis
    abs_z = np.sort(np.abs(rng.standard_normal((chains, n))), axis=1)  # (C, n) consistent with the ranks
    delta = (signs * abs_z).mean(axis=1)  # (C,)
    g = np.ones(chains)  # (C,)
    log_density_at_0 = np.empty((cfg.n_samples, chains))
    delta_draws = np.empty((cfg.n_samples, chains))
    for step in range(cfg.n_burnin + cfg.n_samples):
        for block in (even, ~even):
            lower, upper = _bounds(abs_z, starts, group)  # (C, n) each
            mean_z = signs[block] * delta[:, None]  # (C, n_block)
            abs_z[:, block] = _truncated_normal(rng, mean_z, lower[:, block], upper[:, block])
        precision = n + 1.0 / g  # (C,)
        mean = (signs * abs_z).sum(axis=1) / precision
        kept = step - cfg.n_burnin
        if kept >= 0:
            # ln N(0; mean, 1 / precision): the exact conditional density of delta at 0.
            log_density_at_0[kept] = 0.5 * np.log(precision / (2 * math.pi)) - 0.5 * precision * mean**2
        delta = rng.normal(mean, 1.0 / np.sqrt(precision))
        g = 1.0 / rng.gamma(1.0, 2.0 / (delta**2 + r2))  # InvGamma(1, (delta^2 + r^2) / 2)
        if kept >= 0:
            delta_draws[kept] = delta
    log_posterior_0 = float(special.logsumexp(log_density_at_0) - math.log(log_density_at_0.size))
    log_prior_0 = -math.log(math.pi * cfg.rscale)  # the Cauchy(0, r) density at 0
    log_bf = log_prior_0 - log_posterior_0
    bf = math.exp(log_bf) if log_bf < 709.0 else math.inf
    return SignedRankBF(bf, log_bf, n, int(diff.size - n), float(delta_draws.mean()), w_plus)
