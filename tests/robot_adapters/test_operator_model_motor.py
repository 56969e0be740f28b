"""Operator model v2, the hand: delay, lag, intermittency, deflection below the stop, noise, leakage."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from robot_adapters.operator_model import MotorModel, MotorParams, OperatorModelError, leakage_matrix

RATE_HZ = 30.0
DT_S = 1.0 / RATE_HZ


def _clean(**overrides: float) -> MotorParams:
    """No lag, noise, leakage or spread; corrections only on events (a change of direction)."""
    values = dict(
        reaction_delay_s=0.0,
        lag_time_constant_s=0.0,
        correction_interval_s=3.0,
        refractory_s=0.0,
        event_angle_rad=0.1,
        preferred_deflection=0.5,
        deflection_sd=0.0,
        noise_coefficient=0.0,
        leakage=0.0,
    )
    values.update(overrides)
    return MotorParams(**values)  # type: ignore[arg-type]


def _run(params: MotorParams, intents: npt.NDArray[np.float64], seed: int = 0) -> npt.NDArray[np.float64]:
    motor = MotorModel(params, RATE_HZ, np.random.default_rng(seed))
    return np.array([motor.step(twist, 1.0, True) for twist in intents])  # (T, 6)


def _step_intent(n: int, step_tick: int) -> npt.NDArray[np.float64]:
    intents = np.zeros((n, 6))
    intents[:step_tick, 0] = 1.0  # +x, then a step to +y
    intents[step_tick:, 1] = 1.0
    return intents


@pytest.mark.parametrize("delay_s", [0.2, 0.3])
def test_the_response_to_a_step_in_the_intent_starts_one_reaction_delay_later(delay_s: float) -> None:
    out = _run(_clean(reaction_delay_s=delay_s), _step_intent(60, 30))
    first = int(np.flatnonzero(np.abs(out[:, 1]) > 0)[0])
    assert first - 30 == round(delay_s * RATE_HZ)


def test_the_neuromuscular_lag_is_first_order_with_its_time_constant() -> None:
    tau_s = 0.1
    out = _run(_clean(lag_time_constant_s=tau_s), np.tile([1.0, 0, 0, 0, 0, 0], (40, 1)))
    plateau = 0.5
    a = np.exp(-DT_S / tau_s)
    expected = plateau * (1.0 - a ** np.arange(1, 41))
    np.testing.assert_allclose(out[:, 0], expected, rtol=1e-9)
    rise = int(np.flatnonzero(out[:, 0] >= (1 - np.exp(-1)) * plateau)[0]) + 1  # ticks to 63%
    assert abs(rise * DT_S - tau_s) <= DT_S


def test_corrections_are_intermittent_holds() -> None:
    n = 600
    angle = np.linspace(0.0, 2.0, n)  # the intent turns slowly and continuously
    intents = np.zeros((n, 6))
    intents[:, 0], intents[:, 1] = np.cos(angle), np.sin(angle)
    params = _clean(correction_interval_s=0.3, event_angle_rad=3.0)
    motor = MotorModel(params, RATE_HZ, np.random.default_rng(0))
    out = np.array([motor.step(t, 1.0, True) for t in intents])
    changes = int((np.abs(np.diff(out, axis=0)).max(axis=1) > 0).sum())
    expected = n * DT_S / 0.3  # one correction per open-loop interval
    assert abs(motor.n_corrections - expected) < 0.3 * expected
    assert changes == motor.n_corrections - 1  # constant in between: a zero-order hold


def test_deflection_stays_below_the_stop_even_when_the_intent_saturates() -> None:
    params = MotorParams(preferred_deflection=0.45, deflection_sd=0.12, noise_coefficient=0.08, leakage=0.05)
    out = _run(params, np.tile([1.0, 0, 0, 0, 0, 0], (3000, 1)))[30:]  # intent at full speed
    norm = np.linalg.norm(out, axis=1)
    assert abs(norm.mean() - 0.45) < 0.05
    assert 0.06 < norm.std() < 0.2  # a distribution, not one value
    assert (np.abs(out).max(axis=1) >= 0.98).mean() < 0.01  # rarely at the stop


def test_noise_grows_with_the_signal() -> None:
    k = 0.1
    params = _clean(noise_coefficient=k)
    sds = []
    for speed in (0.3, 1.0):
        out = _run(params, np.tile([speed, 0, 0, 0, 0, 0], (2000, 1)), seed=1)
        sds.append((out[:, 0].std(), abs(out[:, 0].mean())))
    (sd_low, mean_low), (sd_high, mean_high) = sds
    assert sd_high > 2.5 * sd_low
    assert sd_low / mean_low == pytest.approx(k, rel=0.15)
    assert sd_high / mean_high == pytest.approx(k, rel=0.15)


def test_cross_axis_leakage_moves_the_other_axes_by_the_leakage_fraction() -> None:
    out = _run(_clean(leakage=0.08), np.tile([1.0, 0, 0, 0, 0, 0], (10, 1)))[-1]
    assert np.linalg.norm(out[1:]) / abs(out[0]) == pytest.approx(0.08, rel=1e-6)
    none = _run(_clean(leakage=0.0), np.tile([1.0, 0, 0, 0, 0, 0], (10, 1)))[-1]
    assert np.all(none[1:] == 0.0)
    matrix = leakage_matrix(0.1, np.random.default_rng(3))
    assert np.allclose(np.diag(matrix), 1.0)


def test_hands_off_outputs_zero_and_the_next_onset_starts_from_rest() -> None:
    motor = MotorModel(MotorParams(), RATE_HZ, np.random.default_rng(0))
    for _ in range(20):
        motor.step(np.array([1.0, 0, 0, 0, 0, 0]), 1.0, True)
    assert np.all(motor.step(np.array([1.0, 0, 0, 0, 0, 0]), 1.0, False) == 0.0)
    first = motor.step(np.array([1.0, 0, 0, 0, 0, 0]), 1.0, True)
    assert 0 < np.linalg.norm(first) < 0.3 * MotorParams().preferred_deflection + 0.1


def test_bad_parameters_are_refused_with_the_name() -> None:
    with pytest.raises(OperatorModelError, match="preferred_deflection"):
        MotorParams(preferred_deflection=1.5)
    with pytest.raises(OperatorModelError, match="max_groups"):
        MotorParams(max_groups=4)
    with pytest.raises(ValueError, match="6 finite"):
        MotorModel(MotorParams(), RATE_HZ, np.random.default_rng(0)).step(np.array([np.nan] * 6), 1.0, True)
