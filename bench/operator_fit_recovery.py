"""How well ``operator-fit`` recovers known people: a grid of synthetic people, or a folder.

Synthetic: for every reaction delay x (lag, noise) pair on the grid, one person on the fake
reach robot (``robot_adapters.operator_model.synthetic``), 2 HG-DAgger + 2 BlenDAgger episodes of
450 ticks, repeated ``--repeats`` times on other seeds; the fit per person against the truth.
``--gain`` sets the person's intent gain per metre: 50 saturates the intended speed (far
targets), 4 does not (the speed falls as the hand nears the target, as on the robosuite tasks).

Folder: ``--episodes DIR`` fits each participant of a folder of recorded episodes (an experiment's
``methods/`` folder) and, for simulated people whose id is ``<group>-<seed>-<index>``, prints
the truth from ``sample_person`` beside the fit.

    .venv/bin/python bench/operator_fit_recovery.py [--repeats 3] [--gain 50]
    .venv/bin/python bench/operator_fit_recovery.py --episodes var/experiments/E/methods
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot_adapters.operator_model import IntentParams, MotorParams, PersonParams  # noqa: E402
from robot_adapters.operator_model.population import sample_person  # noqa: E402
from robot_adapters.operator_model.synthetic import record_fake_episode  # noqa: E402
from server.analysis.operator_fit import OperatorFit, fit_folder, fit_folder_per_participant  # noqa: E402

DELAYS_S = (0.1, 0.15, 0.2, 0.233, 0.267, 0.3, 0.333, 0.4)
LAG_NOISE = ((0.1, 0.1), (0.15, 0.15))
RATE_HZ = 30.0


def _ticks(seconds: float | None) -> int | None:
    return None if seconds is None else round(seconds * RATE_HZ)


def synthetic(repeats: int, gain: float) -> None:
    errors: list[int | None] = []
    header = ("delay truth [ticks]", "lag truth [s]", "repeat", "delay fit [ticks]", "lag fit [s]", "noise")
    print("| " + " | ".join(header) + " |")
    print("| --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(repeats):
            for delay in DELAYS_S:
                for lag, noise in LAG_NOISE:
                    person = PersonParams(
                        f"synthetic-{delay}-{lag}-{repeat}",
                        "custom",
                        IntentParams(gain_per_m=gain),
                        MotorParams(
                            reaction_delay_s=delay, lag_time_constant_s=lag, preferred_deflection=0.45,
                            deflection_sd=0.1, noise_coefficient=noise, leakage=0.05,
                        ),
                    )  # fmt: skip
                    out = Path(tmp) / person.participant_id
                    for mode in ("hg_dagger", "blendagger"):
                        for seed in range(2):
                            record_fake_episode(person, mode, seed + 10 * repeat, out)
                    fit = fit_folder(out)
                    fitted = _ticks(fit.reaction_delay_s)
                    truth = _ticks(delay)
                    errors.append(None if fitted is None or truth is None else fitted - truth)
                    lag_fit = fit.lag_time_constant_s or float("nan")
                    noise_fit = fit.noise_coefficient or float("nan")
                    row = (truth, lag, repeat, fitted, f"{lag_fit:.3f}", f"{noise} / {noise_fit:.3f}")
                    print("| " + " | ".join(map(str, row)) + " |")
    _summary(errors)


def _summary(errors: list[int | None]) -> None:
    known = [e for e in errors if e is not None]
    print(
        f"\ndelay: {len(known)} of {len(errors)} identified; "
        f"within 1 tick {sum(abs(e) <= 1 for e in known)}, "
        f"within 3 ticks (0.1 s) {sum(abs(e) <= 3 for e in known)}; "
        f"mean |error| {sum(map(abs, known)) / max(1, len(known)):.2f} ticks"
    )


def folder(directory: Path) -> None:
    fits: dict[str, OperatorFit] = fit_folder_per_participant(directory)
    errors: list[int | None] = []
    print("| participant | delay truth / fit [s] | lag truth / fit [s] | noise truth / fit |")
    print("| --- | --- | --- | --- |")
    for participant, fit in fits.items():
        parts = participant.split("-")
        truth = None
        if len(parts) == 3 and parts[1].isdigit() and parts[2].isdigit():
            truth = sample_person(parts[0], int(parts[2]), int(parts[1])).motor
        t = "?" if truth is None else f"{truth.reaction_delay_s:.3f}"
        tl = "?" if truth is None else f"{truth.lag_time_constant_s:.3f}"
        tn = "?" if truth is None else f"{truth.noise_coefficient:.3f}"
        fitted = "not identifiable" if fit.reaction_delay_s is None else f"{fit.reaction_delay_s:.3f}"
        print(
            f"| {participant} | {t} / {fitted} | {tl} / {fit.lag_time_constant_s or float('nan'):.3f} "
            f"| {tn} / {fit.noise_coefficient or float('nan'):.3f} |"
        )
        if truth is not None:
            fitted_ticks = _ticks(fit.reaction_delay_s)
            truth_ticks = _ticks(truth.reaction_delay_s)
            errors.append(None if fitted_ticks is None or truth_ticks is None else fitted_ticks - truth_ticks)
    if errors:
        _summary(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--episodes", type=Path, help="a folder of recorded episodes instead of the grid")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gain", type=float, default=50.0)
    args = parser.parse_args()
    if args.episodes:
        folder(args.episodes)
    else:
        synthetic(args.repeats, args.gain)


if __name__ == "__main__":
    main()
