"""``blendagger operator-fit --episodes DIR``: a person's delay, deflection and noise from recorded input.

Reads every episode under DIR (simulated or recorded through the browser) and prints what
``server.analysis.operator_fit`` estimated; ``--json FILE`` also writes it as JSON. Torch-free.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro

from server.analysis.operator_fit import FitConfig, OperatorFit
from server.cli.dataclass_cli import parse


@dataclass(frozen=True)
class OperatorFitCommand:
    """Estimate the operator's reaction delay, neuromuscular lag, deflection distribution and
    signal-dependent noise from the recorded human input of episodes, with the behaviour
    statistics (alpha during interventions, responsiveness) per arbitration mode."""

    episodes: Path
    """folder of episodes (searched recursively)"""
    json_out: Annotated[Path | None, tyro.conf.arg(name="json")] = None
    """also write the fit as JSON to this file"""
    per_participant: bool = False
    """fit each participant (episode metadata) on their own episodes; the JSON maps participant
    to fit"""
    fit: Annotated[FitConfig, tyro.conf.arg(name="")] = field(default_factory=FitConfig)
    """the estimator's settings"""


def _value(value: float | None, unit: str, digits: int = 3) -> str:
    return "not identifiable" if value is None else f"{value:.{digits}f}{unit}"


def format_fit(fit: OperatorFit) -> str:
    """The fit as lines of text."""
    lines = [
        f"{fit.n_episodes} episodes with human input, {fit.n_interventions} hands-on runs, "
        f"{fit.control_rate_hz:g} Hz",
        f"reaction delay       {_value(fit.reaction_delay_s, ' s')}",
        f"neuromuscular lag    {_value(fit.lag_time_constant_s, ' s')}",
        f"noise coefficient    {_value(fit.noise_coefficient, ' (SD / magnitude)')}",
    ]
    d = fit.deflection
    if d is None:
        lines.append("deflection           not identifiable")
    else:
        lines.append(
            f"deflection |h|       mean {d.mean:.3f} sd {d.sd:.3f} p10 {d.p10:.3f} p50 {d.p50:.3f} "
            f"p90 {d.p90:.3f}; at the stop {100 * d.at_stop:.1f}% of {d.n} ticks ({d.source} episodes)"
        )
    for mode, (n, mean, sd) in sorted(fit.alpha_by_mode.items()):
        response = fit.responsiveness_s_by_mode.get(mode)
        lines.append(
            f"{mode:<20} alpha during interventions {mean:.2f} +/- {sd:.2f} (n={n}); "
            f"responsiveness {_value(response, ' s', 2)}"
        )
    lines += [f"note: {note}" for note in fit.notes]
    return "\n".join(lines)


def operator_fit_main(argv: Sequence[str]) -> int:
    from server.analysis.exceptions import AnalysisError
    from server.analysis.operator_fit import fit_folder, fit_folder_per_participant

    command = parse(OperatorFitCommand, argv, "blendagger operator-fit")
    payload: dict[str, object]
    try:
        if command.per_participant:
            fits = fit_folder_per_participant(command.episodes, command.fit)
            print("\n\n".join(f"participant {person}\n{format_fit(fit)}" for person, fit in fits.items()))
            payload = {person: fit.to_json() for person, fit in fits.items()}
        else:
            fit = fit_folder(command.episodes, command.fit)
            print(format_fit(fit))
            payload = fit.to_json()
    except AnalysisError as exc:
        print(f"operator-fit: {exc}", file=sys.stderr)
        return 2
    if command.json_out is not None:
        command.json_out.parent.mkdir(parents=True, exist_ok=True)
        command.json_out.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"written: {command.json_out}")
    return 0
