"""operator-fit recovers a synthetic person's delay, lag, noise and deflection from their episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_adapters.operator_model import IntentParams, MotorParams, PersonParams
from robot_adapters.operator_model.synthetic import record_fake_episode
from server.analysis.exceptions import AnalysisError
from server.analysis.operator_fit import fit_folder
from server.cli.main import main

TRUTH = PersonParams(
    "synthetic-0",
    "custom",
    IntentParams(gain_per_m=50.0),  # far targets: the person pushes at their chosen deflection
    MotorParams(
        reaction_delay_s=0.233, lag_time_constant_s=0.1, preferred_deflection=0.45, deflection_sd=0.1,
        noise_coefficient=0.1, leakage=0.05,
    ),
)  # fmt: skip


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synthetic-person")
    for mode in ("hg_dagger", "blendagger"):
        for seed in range(2):
            record_fake_episode(TRUTH, mode, seed, out)
    return out


def test_operator_fit_recovers_the_known_parameters_within_the_stated_error(episodes: Path) -> None:
    fit = fit_folder(episodes)
    motor = TRUTH.motor
    assert fit.n_episodes == 4
    assert fit.reaction_delay_s is not None and abs(fit.reaction_delay_s - motor.reaction_delay_s) <= 0.1
    assert fit.lag_time_constant_s == pytest.approx(motor.lag_time_constant_s, rel=0.3)
    assert fit.noise_coefficient == pytest.approx(motor.noise_coefficient, rel=0.3)
    assert fit.deflection is not None and fit.deflection.source == "gated"
    assert abs(fit.deflection.mean - motor.preferred_deflection) <= 0.05
    assert fit.deflection.at_stop < 0.01
    assert set(fit.alpha_by_mode) == {"blendagger", "hg_dagger"}
    assert fit.alpha_by_mode["blendagger"][1] > fit.alpha_by_mode["hg_dagger"][1]


def test_the_command_prints_the_fit_and_writes_json(
    episodes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "fit.json"
    assert main(["operator-fit", "--episodes", str(episodes), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "reaction delay" in printed and "blendagger" in printed
    assert '"noise_coefficient"' in out.read_text()


def test_without_human_input_nothing_is_identifiable(tmp_path: Path) -> None:
    with pytest.raises(AnalysisError, match="not a folder"):
        fit_folder(tmp_path / "missing")
    with pytest.raises(AnalysisError, match="no episode with recorded human input"):
        fit_folder(tmp_path)
    assert main(["operator-fit", "--episodes", str(tmp_path)]) == 2


def test_gated_episodes_alone_leave_the_delay_unidentified(tmp_path: Path) -> None:
    record_fake_episode(TRUTH, "hg_dagger", 0, tmp_path, n_ticks=300)
    fit = fit_folder(tmp_path)
    assert fit.reaction_delay_s is None
    assert any("not identifiable" in note for note in fit.notes)
    assert np.isfinite(fit.noise_coefficient or np.nan)


def test_each_participant_is_fitted_on_their_own_episodes(episodes: Path, tmp_path: Path) -> None:
    """Two people in one folder: the pooled fit says it mixes them; ``--per-participant`` recovers
    each one's delay and lag."""
    import dataclasses
    import json
    import shutil

    slow = dataclasses.replace(
        TRUTH,
        participant_id="synthetic-1",
        motor=dataclasses.replace(TRUTH.motor, reaction_delay_s=0.4, lag_time_constant_s=0.15),
    )
    folder = tmp_path / "two-people"
    shutil.copytree(episodes, folder)
    for mode in ("hg_dagger", "blendagger"):
        for seed in range(2):
            record_fake_episode(slow, mode, seed, folder)
    pooled = fit_folder(folder)
    assert any("2 participants pooled" in note for note in pooled.notes)
    out = tmp_path / "fits.json"
    assert main(["operator-fit", "--episodes", str(folder), "--per-participant", "--json", str(out)]) == 0
    fits = json.loads(out.read_text())
    assert sorted(fits) == ["synthetic-0", "synthetic-1"]
    for person in (TRUTH, slow):
        fit = fits[person.participant_id]
        assert fit["n_episodes"] == 4 and not any("pooled" in note for note in fit["notes"])
        assert abs(fit["reaction_delay_s"] - person.motor.reaction_delay_s) <= 0.1
        assert fit["lag_time_constant_s"] == pytest.approx(person.motor.lag_time_constant_s, rel=0.3)


def test_the_delay_ignores_the_jumps_of_new_corrections(monkeypatch: pytest.MonkeyPatch) -> None:
    """The adaptation moves log|u| by a few per cent a tick, ``delay`` ticks after the robot's lag;
    a new intermittent correction jumps it by tens of per cent, here tied to the lag at another
    delay (as a new intended speed is on a long task). The fit finds the adaptation's delay."""
    from server.analysis import operator_fit

    rng = np.random.default_rng(0)
    delay, jump_delay, n = 7, 15, 600
    series = []
    for _ in range(12):
        lag = np.convolve(rng.normal(0.0, 1.0, n + 40), np.ones(5) / 5, mode="same")[20:-20]  # smooth
        push = np.full(n, np.nan)
        push[delay:] = 0.02 * lag[:-delay] + rng.normal(0.0, 0.01, n - delay)
        jumps = rng.choice(np.arange(jump_delay, n - 1), size=n // 15, replace=False)
        push[jumps] += 0.6 * lag[jumps - jump_delay]
        push[-1] = np.nan
        series.append((lag, push))
    config = operator_fit.FitConfig()
    assert operator_fit.delay_from_series(series, config, 1 / 30) == pytest.approx(delay / 30)
    # With the jumps kept the estimate is the jumps' delay: what the test above guards against.
    monkeypatch.setattr(operator_fit, "_without_jumps", lambda lag, push: (lag, push))
    assert operator_fit.delay_from_series(series, config, 1 / 30) == pytest.approx(jump_delay / 30)
