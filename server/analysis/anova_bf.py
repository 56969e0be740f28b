"""JZS Bayes factors for ANOVA designs (Rouder, Morey, Speckman & Province 2012), as ``anovaBF``.

The model of BayesFactor's ``lmBF``/``anovaBF``: y = mu + sum_k X_k theta_k + eps, with Jeffreys
priors on mu and sigma^2, theta_k ~ N(0, g_k sigma^2 I) and g_k ~ InvGamma(1/2, r_k^2 / 2) (one g
per factor). A *fixed* factor with a levels enters through its a - 1 sum-to-zero orthonormal
contrasts (the eigenvectors of the centring matrix I - J/a, BayesFactor's
``fixedFromRandomProjection``) with r = 1/2 ("medium"); a *random* factor through all a indicator
columns with r = 1 ("nuisance"). With y and the columns of X centred, mu, theta and sigma^2
integrate out in closed form, leaving (BayesFactor's ``jzs_log_marginal_posterior_logg``)

    ln BF(g) = -1/2 sum_j ln g_j - 1/2 ln|V_g| - (N-1)/2 ln(1 - b' V_g^-1 b / y'y),
    V_g = X'X + G^-1,  b = X'y,

against the intercept-only model; the integral over g is done by importance sampling in ln g
around the posterior mode (a multivariate t proposal with the Laplace covariance), with a fixed
seed so reports are reproducible, like BayesFactor's "importance" method; a single g uses
quadrature. The BF for an effect is the ratio of the model with it to the model without
(``anovaBF`` compares every model to the random-factors-only null; ratios of those give this).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt
from scipy import integrate, optimize, special, stats

from server.analysis.exceptions import AnalysisError

FloatArray = npt.NDArray[np.float64]

RSCALE_FIXED_MEDIUM: Final = 0.5
RSCALE_RANDOM_NUISANCE: Final = 1.0
_SAMPLES: Final = 2**14
_PROPOSAL_DF: Final = 4.0
_LOG_G_LIMIT: Final = 30.0


class Factor(NamedTuple):
    """One factor of the design: a label per observation, fixed or random, and its prior scale."""

    labels: Sequence[object]
    random: bool = False
    rscale: float | None = None  # None: 1/2 for fixed, 1 for random


class LogBF(NamedTuple):
    log_bf: float  # ln BF against the intercept-only model
    rel_error: float  # estimated relative error of BF (0 for quadrature)


def _columns(factor: Factor) -> FloatArray:
    levels = sorted({str(label) for label in factor.labels})
    index = {level: i for i, level in enumerate(levels)}
    indicator = np.zeros((len(factor.labels), len(levels)))
    indicator[np.arange(len(factor.labels)), [index[str(label)] for label in factor.labels]] = 1.0
    if factor.random:
        return indicator
    a = len(levels)
    eigenvalues, eigenvectors = np.linalg.eigh(np.eye(a) - 1.0 / a)
    contrasts = eigenvectors[:, eigenvalues > 0.5]  # (a, a - 1), orthonormal, sum to zero
    reduced: FloatArray = indicator @ contrasts
    return reduced


def _log_bf_g(
    log_g: FloatArray, xtx: FloatArray, xty: FloatArray, yty: float, g_map: npt.NDArray[np.int64], n: int
) -> FloatArray:
    """ln BF(g) against the intercept-only model for (S, nG) samples of ln g; returns (S,)."""
    # g beyond e^30 (e^-30 below) changes nothing but makes V_g numerically singular (a centred
    # random factor's X'X is singular); the prior term keeps the unclamped g.
    per_column = np.exp(np.clip(log_g[:, g_map], -_LOG_G_LIMIT, _LOG_G_LIMIT))  # (S, P)
    p = xtx.shape[0]
    v = np.broadcast_to(xtx, (log_g.shape[0], p, p)).copy()  # (S, P, P)
    v[:, np.arange(p), np.arange(p)] += 1.0 / per_column
    chol = np.linalg.cholesky(v)  # (S, P, P) lower
    diagonal = np.diagonal(chol, axis1=1, axis2=2)  # (S, P)
    # Forward substitution z = L^-1 b, vectorised over samples (P is small).
    z = np.zeros_like(per_column)
    for i in range(p):
        z[:, i] = (xty[i] - np.einsum("sj,sj->s", chol[:, i, :i], z[:, :i])) / diagonal[:, i]
    explained = (z**2).sum(axis=1) / yty  # (S,) b' V^-1 b / y'y
    residual = np.maximum(1.0 - explained, 1e-300)
    log_bf: FloatArray = (
        -0.5 * np.log(per_column).sum(axis=1)
        - np.log(diagonal).sum(axis=1)
        - 0.5 * (n - 1) * np.log(residual)
    )
    return log_bf


def _log_prior(log_g: FloatArray, rscales: FloatArray) -> FloatArray:
    """ln density of ln g under g ~ InvGamma(1/2, r^2/2), summed over g's: (S, nG) -> (S,)."""
    b = rscales**2 / 2.0
    # ln p(g) + ln g  (Jacobian of g = exp(q))
    density: FloatArray = (
        0.5 * np.log(b) - special.gammaln(0.5) - 1.5 * log_g - b / np.exp(log_g) + log_g
    ).sum(axis=1)
    return density


def log_bf_against_intercept(y: npt.ArrayLike, factors: Sequence[Factor], seed: int = 0) -> LogBF:
    """ln BF of ``y ~ factors`` against ``y ~ 1`` (BayesFactor's ``lmBF``)."""
    values = np.asarray(y, dtype=np.float64)
    n = values.shape[0]
    if not factors:
        return LogBF(0.0, 0.0)
    if any(len(f.labels) != n for f in factors):
        raise AnalysisError("every factor needs one label per observation")
    blocks = [_columns(f) for f in factors]
    x = np.hstack(blocks)
    x = x - x.mean(axis=0)
    yc = values - values.mean()
    yty = float(yc @ yc)
    if yty <= 0.0:
        raise AnalysisError("y has no variance")
    if n - 1 <= np.linalg.matrix_rank(x):
        raise AnalysisError(f"{n} observations are too few for a model with {x.shape[1]} effects")
    g_map = np.concatenate([np.full(b.shape[1], i) for i, b in enumerate(blocks)]).astype(np.int64)
    rscales = np.array(
        [
            f.rscale
            if f.rscale is not None
            else (RSCALE_RANDOM_NUISANCE if f.random else RSCALE_FIXED_MEDIUM)
            for f in factors
        ]
    )
    xtx, xty = x.T @ x, x.T @ yc

    def log_target(q: FloatArray) -> FloatArray:
        q2 = np.atleast_2d(q)
        return _log_bf_g(q2, xtx, xty, yty, g_map, n) + _log_prior(q2, rscales)

    n_g = len(factors)
    mode = optimize.minimize(lambda q: -float(log_target(q)[0]), np.zeros(n_g), method="BFGS")
    centre = np.asarray(mode.x, dtype=np.float64)
    top = float(log_target(centre)[0])
    if n_g == 1:

        def scaled(u: float) -> float:
            return math.exp(min(float(log_target(np.array([u]))[0]) - top, 0.0))

        left, _ = integrate.quad(scaled, centre[0] - 60.0, centre[0], limit=200, epsabs=0.0, epsrel=1e-10)
        right, _ = integrate.quad(scaled, centre[0], centre[0] + 80.0, limit=200, epsabs=0.0, epsrel=1e-10)
        return LogBF(top + math.log(left + right), 0.0)
    hessian = _numeric_hessian(lambda q: float(log_target(q)[0]), centre)
    try:
        covariance = np.linalg.inv(-hessian)
        np.linalg.cholesky(covariance)
    except np.linalg.LinAlgError:
        covariance = np.eye(n_g)
    shape = covariance * 1.5
    proposal = stats.multivariate_t(loc=centre, shape=shape, df=_PROPOSAL_DF)
    # Randomised quasi-Monte Carlo draws of the t proposal (Sobol points through the normal and
    # chi-square quantiles): far less noisy than plain sampling, and seeded, so reproducible.
    sobol = stats.qmc.Sobol(d=n_g + 1, scramble=True, seed=seed).random(_SAMPLES)
    sobol = np.clip(sobol, 1e-12, 1 - 1e-12)
    normal = special.ndtri(sobol[:, :n_g]) @ np.linalg.cholesky(shape).T  # (S, nG)
    chi2 = stats.chi2.ppf(sobol[:, n_g], _PROPOSAL_DF)
    samples = centre + normal / np.sqrt(chi2 / _PROPOSAL_DF)[:, None]  # (S, nG)
    log_w = log_target(samples) - proposal.logpdf(samples)
    log_mean = float(special.logsumexp(log_w) - math.log(_SAMPLES))
    w = np.exp(log_w - log_w.max())
    rel_error = float(w.std(ddof=1) / (w.mean() * math.sqrt(_SAMPLES)))
    return LogBF(log_mean, rel_error)


def _numeric_hessian(func: Callable[[FloatArray], float], x: FloatArray, step: float = 1e-3) -> FloatArray:
    """Central-difference Hessian of a scalar function at x (nG is at most a handful)."""
    n = x.shape[0]
    basis = np.eye(n) * step
    h = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            e_i, e_j = basis[i], basis[j]
            h[i, j] = h[j, i] = (
                func(x + e_i + e_j) - func(x + e_i - e_j) - func(x - e_i + e_j) + func(x - e_i - e_j)
            ) / (4 * step**2)
    return h


def effect_bf10(y: npt.ArrayLike, effect: Factor, others: Sequence[Factor], seed: int = 0) -> float:
    """BF10 of adding ``effect`` to the model with ``others`` (factors with one level dropped)."""
    kept = [f for f in others if len({str(label) for label in f.labels}) > 1]
    if len({str(label) for label in effect.labels}) < 2:
        raise AnalysisError("the tested effect needs at least two levels")
    with_effect = log_bf_against_intercept(y, [effect, *kept], seed)
    without = log_bf_against_intercept(y, kept, seed)
    log_bf = with_effect.log_bf - without.log_bf
    return math.exp(log_bf) if log_bf < 709.0 else math.inf


def rm_anova_jzs_bf10(
    y: npt.ArrayLike,
    method: Sequence[object],
    round_: Sequence[object],
    block: Sequence[object],
    seed: int = 0,
) -> float:
    """JZS BF10 for the method effect: ``y ~ method + round + block`` vs ``y ~ round + block``,
    method and round fixed, block (task or participant) random, as the paper's anovaBF."""
    return effect_bf10(y, Factor(method), [Factor(round_), Factor(block, random=True)], seed)
