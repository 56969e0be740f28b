"""``operator-fit``: a person's motor parameters and behaviour statistics from recorded human input.

Reads the recorded ``human_action`` (the device command, zeros while hands are off),
``executed_action``, ``alpha`` and ``intervening`` columns of episodes (simulated or recorded
through the browser) and estimates, per the operator model's mechanisms
(``robot_adapters.operator_model``, ``docs/operator-model.md``):

* **Deflection distribution**: |h| over the arm's 6 dims at hands-on ticks after the onset
  ramp (3 lag time constants): mean, SD, 10/50/90th percentiles and the fraction at the stop
  (any axis at |h_i| >= 0.98). Reported from *gated* episodes (hg_dagger, teleop; the robot
  does what it is told, so the person's adaptation gain stays at 1) when there are any, else
  from all episodes (then it includes the adaptation's extra push; the report says which).
* **Neuromuscular lag** T: the device command starts from zero at each onset and rises as
  y_k = a y_{k-1} + (1 - a) u with a = exp(-dt / T) (first-order lag). Over the first
  ``onset_window`` ticks of every onset, y projected on the window's mean direction, a is the
  slope of y_k on y_{k-1} with one intercept per onset (a fixed-effects regression).
* **Signal-dependent noise** coefficient k (SD of an axis = k x its magnitude): the lag is
  inverted, u_t = (y_t - a y_{t-1}) / (1 - a); consecutive u of a held correction differ by
  noise only, so median(|u_t - u_{t-1}| / |u|) = 0.6745 sqrt(2) k (Gaussian); robust to the
  few ticks where a new correction starts. Gated episodes as above.
* **Reaction delay** tau: the person's push responds to how much the robot lagged their
  command tau ago (adaptation). With l_t = 1 - (e_t . h_t) / |h_t|^2 and g_t = log |u_t|, tau
  is the lag L >= 1 tick maximising corr(l_{t-L}, g_{t+1} - g_t) within interventions, leaving
  out the ticks where g jumps (a new intermittent correction, not the adaptation:
  ``_without_jumps``). Needs episodes where the robot does not simply follow (blended ones):
  under a gated method l is about 0 throughout and the delay is reported as not identifiable.
  A closed-loop estimate:
  ``docs/results/operator-calibration.md`` states its error on synthetic people.
* **Behaviour statistics**: alpha during interventions (mean, SD; the paper's 0.50 +/- 0.32)
  and responsiveness (median onset-to-match time, ``server.analysis.responsiveness``), per mode.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from server.analysis.exceptions import AnalysisError
from server.analysis.interventions import (
    Intervention,
    MeanSd,
    alpha_during_interventions,
    pool_mean_sd,
    segment_interventions,
)
from server.analysis.responsiveness import matching_ticks, median_responsiveness, response_latencies
from server.core import episode_metadata as meta
from server.core.episode_format import Episode
from server.core.episode_reader import iter_episodes

FloatArray = npt.NDArray[np.float64]
GATED_MODES: Final = ("hg_dagger", "teleop")
ARM: Final = slice(0, 6)
_STOP: Final = 0.98
_GAUSS_MAD: Final = 0.6745 * math.sqrt(2.0)  # median |N(0,1) - N(0,1)|


@dataclass(frozen=True)
class FitConfig:
    """Settings of the estimator."""

    onset_window: int = 6
    """Ticks after each onset used to fit the lag."""
    max_delay_ticks: int = 20
    """Longest reaction delay searched [ticks]."""
    min_ticks: int = 30
    """Fewest usable ticks behind an estimate (fewer: reported as not identifiable)."""

    def __post_init__(self) -> None:
        if self.onset_window < 3 or self.max_delay_ticks < 1 or self.min_ticks < 5:
            raise AnalysisError("onset_window >= 3, max_delay_ticks >= 1 and min_ticks >= 5 are required")


@dataclass(frozen=True)
class Deflection:
    n: int
    mean: float
    sd: float
    p10: float
    p50: float
    p90: float
    at_stop: float  # fraction of ticks with an axis at the stop
    source: str  # "gated" or "all"


@dataclass(frozen=True)
class OperatorFit:
    """What ``operator-fit`` estimated (None: not identifiable from these episodes)."""

    n_episodes: int
    n_interventions: int
    control_rate_hz: float
    deflection: Deflection | None
    lag_time_constant_s: float | None
    noise_coefficient: float | None
    reaction_delay_s: float | None
    alpha_by_mode: dict[str, tuple[int, float, float]] = field(default_factory=dict)  # n, mean, sd
    responsiveness_s_by_mode: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class _Onsets:
    """Hands-on runs of one episode: from the recorded command being non-zero."""

    def __init__(self, episode: Episode) -> None:
        self.human = np.asarray(episode.columns["human_action"], dtype=np.float64)[:, ARM]  # (T, 6)
        self.executed = np.asarray(episode.columns["executed_action"], dtype=np.float64)[:, ARM]
        self.runs = segment_interventions(np.abs(self.human).sum(axis=1) > 0)


def _episodes_with_input(episodes: Iterable[Episode]) -> list[Episode]:
    return [e for e in episodes if e.n_ticks > 1 and np.abs(e.columns["human_action"][:, ARM]).sum() > 0]


def fit_lag(onsets: Sequence[_Onsets], config: FitConfig, dt_s: float) -> float | None:
    """T [s] from the onset ramps (module docstring), or None."""
    xs: list[FloatArray] = []
    ys: list[FloatArray] = []
    for o in onsets:
        for run in o.runs:
            if run.start == 0 or run.length < config.onset_window:
                continue
            window = o.human[run.start - 1 : run.start + config.onset_window]  # (W + 1, 6), row 0 zero
            direction = window[1:].mean(axis=0)
            norm = float(np.linalg.norm(direction))
            if norm < 1e-6:
                continue
            y = window @ (direction / norm)  # (W + 1,)
            prev, now = y[:-1], y[1:]
            xs.append(prev - prev.mean())
            ys.append(now - now.mean())
    if not xs or sum(x.size for x in xs) < config.min_ticks // 3:
        return None
    x, y = np.concatenate(xs), np.concatenate(ys)
    a = float(x @ y / (x @ x)) if float(x @ x) > 0 else 0.0
    if not 0.0 < a < 1.0:
        return 0.0 if a <= 0.0 else None
    return -dt_s / math.log(a)


def invert_lag(human: FloatArray, run: Intervention, a: float) -> FloatArray:
    """(L, 6) the motor command u before the lag over ``run`` (y_{start-1} = 0)."""
    y = human[run.start : run.stop]
    previous = np.vstack([np.zeros((1, 6)), y[:-1]])
    return np.asarray((y - a * previous) / (1.0 - a) if a < 1.0 else y, dtype=np.float64)


def fit_noise(onsets: Sequence[_Onsets], a: float, config: FitConfig) -> float | None:
    """k from consecutive lag-inverted commands (module docstring), or None."""
    ratios: list[FloatArray] = []
    skip = config.onset_window
    for o in onsets:
        for run in o.runs:
            if run.length <= skip + 2:
                continue
            u = invert_lag(o.human, run, a)[skip:]  # (L', 6)
            diff = np.abs(np.diff(u, axis=0))
            level = 0.5 * (np.abs(u[1:]) + np.abs(u[:-1]))
            big = level > 0.05
            ratios.append(diff[big] / level[big])
    values = np.concatenate(ratios) if ratios else np.zeros(0)
    if values.size < config.min_ticks:
        return None
    return float(np.median(values) / _GAUSS_MAD)


def fit_delay(onsets: Sequence[_Onsets], a: float, config: FitConfig, dt_s: float) -> float | None:
    """tau [s] from the push's response to the robot's lag (module docstring), or None."""
    series: list[tuple[FloatArray, FloatArray]] = []
    for o in onsets:
        for run in o.runs:
            u = invert_lag(o.human, run, a)
            size = np.linalg.norm(u, axis=1)
            h, e = o.human[run.start : run.stop], o.executed[run.start : run.stop]
            h_sq = np.einsum("ta,ta->t", h, h)
            ok = (h_sq > 0.02**2) & (size > 0.02)
            lag = np.where(ok, 1.0 - np.einsum("ta,ta->t", e, h) / np.where(ok, h_sq, 1.0), np.nan)
            push = np.full(run.length, np.nan)
            push[:-1] = np.diff(np.log(np.where(ok, size, np.nan)))
            series.append((lag, push))
    return delay_from_series(series, config, dt_s)


def delay_from_series(
    series: Sequence[tuple[FloatArray, FloatArray]], config: FitConfig, dt_s: float
) -> float | None:
    """tau [s]: the L maximising corr(lag_{t-L}, push_t) over runs of (lag_t, push_t), or None.

    ``push_t`` is g_{t+1} - g_t (NaN where undefined); pairs never cross runs."""
    lag_values = np.concatenate([lag[np.isfinite(lag)] for lag, _ in series]) if series else np.zeros(0)
    if lag_values.size < config.min_ticks or float(np.std(lag_values)) < 0.02:
        return None
    scores = {}
    for L in range(1, config.max_delay_ticks + 1):
        xs = [lag[:-L] for lag, _ in series if lag.size > L + 1]
        ys = [push[L:] for lag, push in series if lag.size > L + 1]
        if not xs:
            continue
        x, y = np.concatenate(xs), np.concatenate(ys)
        good = np.isfinite(x) & np.isfinite(y)
        x, y = _without_jumps(x[good], y[good])
        if x.size >= config.min_ticks and np.std(x) > 0 and np.std(y) > 0:
            scores[L] = float(np.corrcoef(x, y)[0, 1])
    if not scores:
        return None
    best = max(scores, key=lambda L: scores[L])
    return best * dt_s if scores[best] > 0 else None


def _without_jumps(lag: FloatArray, push: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The (lag, push) pairs without the pushes that are jumps: |push - median| > 4 robust SDs.

    The adaptation changes log |u| by a few per cent a tick; a new intermittent correction
    (a new direction, a newly drawn deflection, a new intended speed) changes it by tens of per
    cent at once, for reasons the robot's lag did not cause. On long tasks those jumps are
    many, and with them in, the correlation's peak moved by 0.1-0.4 s (cupboard stowing and
    Lift population runs, ``docs/results/operator-calibration.md``). The MAD scale
    (1.4826 x median absolute deviation) is set by the adaptation ticks, so the cut keeps them.
    """
    if push.size == 0:
        return lag, push
    centre = float(np.median(push))
    scale = 1.4826 * float(np.median(np.abs(push - centre)))
    if scale <= 0.0:
        return lag, push
    keep = np.abs(push - centre) <= 4.0 * scale
    return lag[keep], push[keep]


def deflection_summary(
    onsets: Sequence[_Onsets], lag_s: float | None, dt_s: float, source: str
) -> Deflection | None:
    skip = max(1, math.ceil(3 * (lag_s or 0.1) / dt_s))
    values: list[FloatArray] = []
    stop: list[FloatArray] = []
    for o in onsets:
        for run in o.runs:
            if run.length > skip:
                block = o.human[run.start + skip : run.stop]
                values.append(np.linalg.norm(block, axis=1))
                stop.append(np.abs(block).max(axis=1) >= _STOP)
    if not values:
        return None
    m = np.concatenate(values)
    p10, p50, p90 = (float(v) for v in np.percentile(m, (10, 50, 90)))
    sd = float(m.std(ddof=1)) if m.size > 1 else math.nan
    return Deflection(
        int(m.size), float(m.mean()), sd, p10, p50, p90, float(np.concatenate(stop).mean()), source
    )


def behaviour_by_mode(
    episodes: Sequence[Episode],
) -> tuple[dict[str, tuple[int, float, float]], dict[str, float]]:
    """Alpha during interventions (n, mean, sd) and median responsiveness [s], per mode."""
    from server.analysis.episode_metrics import controlled_dims

    alphas: dict[str, list[MeanSd]] = {}
    latencies: dict[str, list[float | None]] = {}
    for e in episodes:
        mode = e.header.mode
        flags = np.asarray(e.columns["intervening"], dtype=bool)
        alphas.setdefault(mode, []).append(alpha_during_interventions(e.columns["alpha"], flags))
        dims = controlled_dims(flags, e.header.group_names, e.header.action_dim)
        matches = matching_ticks(e.columns["human_action"], e.columns["executed_action"], dims)
        runs = segment_interventions(flags)
        latencies.setdefault(mode, []).extend(
            lat.seconds for lat in response_latencies(matches, runs, e.columns["t_monotonic_s"])
        )
    alpha = {m: tuple(pool_mean_sd(parts)) for m, parts in alphas.items()}
    responsiveness = {m: median_responsiveness(v).median_s for m, v in latencies.items() if v}
    return {m: (int(v[0]), float(v[1]), float(v[2])) for m, v in alpha.items()}, responsiveness


def fit_operator(episodes: Iterable[Episode], config: FitConfig | None = None) -> OperatorFit:
    """Estimate the person's parameters from episodes with recorded human input."""
    config = config or FitConfig()
    used = _episodes_with_input(episodes)
    if not used:
        raise AnalysisError("no episode with recorded human input (human_action is zero everywhere)")
    rates = {float(e.header.control_rate_hz) for e in used}
    if len(rates) != 1:
        raise AnalysisError(
            f"episodes recorded at different control rates {sorted(rates)}: fit them separately"
        )
    (rate,) = rates
    dt = 1.0 / rate
    notes: list[str] = []
    people = {participant_of(e) for e in used} - {NO_PARTICIPANT}
    if len(people) > 1:
        notes.append(
            f"{len(people)} participants pooled: each estimate mixes their parameters "
            "(weighted by their episodes); fit them one by one (--per-participant)"
        )
    gated = [_Onsets(e) for e in used if e.header.mode in GATED_MODES]
    blended = [_Onsets(e) for e in used if e.header.mode not in GATED_MODES]
    everything = gated + blended
    motor = gated or everything
    source = "gated" if gated else "all"
    if not gated:
        notes.append(
            "no gated (hg_dagger/teleop) episodes: deflection and noise include the adaptation's push"
        )
    lag = fit_lag(everything, config, dt)
    a = math.exp(-dt / lag) if lag else 0.0
    noise = fit_noise(motor, a, config)
    delay = fit_delay(blended, a, config, dt) if blended else None
    if delay is None:
        notes.append(
            "reaction delay not identifiable: needs blended episodes where the robot lags the command"
        )
    alpha, responsiveness = behaviour_by_mode(used)
    return OperatorFit(
        n_episodes=len(used),
        n_interventions=sum(len(o.runs) for o in everything),
        control_rate_hz=rate,
        deflection=deflection_summary(motor, lag, dt, source),
        lag_time_constant_s=lag,
        noise_coefficient=noise,
        reaction_delay_s=delay,
        alpha_by_mode=alpha,
        responsiveness_s_by_mode=responsiveness,
        notes=tuple(notes),
    )


NO_PARTICIPANT: Final = "(no participant)"


def participant_of(episode: Episode) -> str:
    return meta.read_str(episode.header.metadata, meta.PARTICIPANT) or NO_PARTICIPANT


def fit_per_participant(
    episodes: Iterable[Episode], config: FitConfig | None = None
) -> dict[str, OperatorFit]:
    """:func:`fit_operator` for each participant (episode metadata ``participant``) on their own
    episodes: people differ (delay, deflection), so a pooled fit describes nobody. Episodes
    without a participant form one group, ``NO_PARTICIPANT``; people without human input are
    left out."""
    grouped: dict[str, list[Episode]] = {}
    for episode in _episodes_with_input(episodes):
        grouped.setdefault(participant_of(episode), []).append(episode)
    if not grouped:
        raise AnalysisError("no episode with recorded human input (human_action is zero everywhere)")
    return {person: fit_operator(grouped[person], config) for person in sorted(grouped)}


def fit_folder(directory: Path, config: FitConfig | None = None) -> OperatorFit:
    """:func:`fit_operator` over every episode under ``directory`` (searched recursively)."""
    if not directory.is_dir():
        raise AnalysisError(f"not a folder of episodes: {directory}")
    return fit_operator(iter_episodes(directory, images=False), config)


def fit_folder_per_participant(directory: Path, config: FitConfig | None = None) -> dict[str, OperatorFit]:
    if not directory.is_dir():
        raise AnalysisError(f"not a folder of episodes: {directory}")
    return fit_per_participant(iter_episodes(directory, images=False), config)
