"""``blendagger replay``: the arbitration re-run, open-loop, over recorded episodes.

Replays every episode under ``--mode`` (one or more; default each episode's recorded mode) with
the paper's parameters or ``--beta --delta --lambda --deadzone``, and C as recorded or
re-normalised from the recorded ``knn_distance`` (``--confidence-percentiles LO HI`` of the
recorded distances, ``--confidence-bounds LO HI`` in distance units, or ``--confidence-fit``, a
logistic fit of interventions on the distance). Writes into ``--out``: ``replay_<episode>.png``
(recorded vs replayed alpha per group), ``replay_<mode>.csv`` and ``recorded.csv`` (one table
per mode), ``replay.md`` (the tables, a faithfulness check, and C during and outside
interventions per method). Never imports torch.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import tyro

from server.cli.dataclass_cli import parse
from server.core.arbitration import ArbitrationConfig, ArbitrationError
from server.core.arbitration_record import recorded_arbitration

_PAPER = ArbitrationConfig()  # without flags or a recorded record: the paper's parameters

if TYPE_CHECKING:
    from server.analysis.replay import ConfidenceMapping
    from server.core.episode_format import Episode


@dataclass(frozen=True)
class ReplayCommand:
    """Re-run the arbitration over recorded episodes under another mode or parameter set (open-loop:
    the robot would have moved differently) and write a figure per episode and a table per mode."""

    episodes: Path
    """folder of recorded episodes (searched recursively)"""
    out: Path = Path("replay")
    """output folder (created)"""
    mode: Annotated[tuple[str, ...], tyro.conf.arg(name="mode")] = ()
    """arbitration modes to replay (several allowed; default: each episode's recorded mode)"""
    beta: float | None = None
    """sigmoid slope beta (default: the episode's recorded value, else the paper's)"""
    delta: float | None = None
    """sigmoid centre offset delta (default: as recorded, else the paper's)"""
    ema_lambda: Annotated[float | None, tyro.conf.arg(name="lambda")] = None
    """EMA weight lambda of the previous alpha, in [0, 1) (default: as recorded, else the paper's)"""
    deadzone: float | None = None
    """group norm at or below which human input counts as zero, in [0, 1) (default: as recorded, else
    the paper's)"""
    confidence_percentiles: tuple[float, float] | None = None
    """re-normalise C: bounds at these percentiles (0-100) of the recorded knn distances"""
    confidence_bounds: tuple[float, float] | None = None
    """re-normalise C: these (lo, hi) k-th-neighbour distances map to C = 1 and C = 0"""
    confidence_fit: bool = False
    """re-normalise C: C = 1 - P(intervening | distance), a logistic fit on the episodes"""


class ReplayCommandError(ValueError):
    """A flag or input the replay refuses (printed as one line)."""


def parse_replay(argv: Sequence[str]) -> ReplayCommand:
    return parse(ReplayCommand, argv, prog="blendagger replay", description=ReplayCommand.__doc__)


def replay_main(argv: Sequence[str]) -> int:
    from server.analysis.exceptions import AnalysisError

    command = parse_replay(argv)
    try:
        lines = run_replay(command)
    except (ReplayCommandError, AnalysisError, ArbitrationError) as exc:
        print(f"blendagger replay: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        print(
            f"blendagger replay: {exc.name} is needed (pip install 'blendagger[analysis]')", file=sys.stderr
        )
        return 2
    for line in lines:
        print(line)
    return 0


def recorded_config(episode: Episode) -> ArbitrationConfig:
    """The parameters ``episode`` was recorded with (its header), else the paper's."""
    return recorded_arbitration(episode.header.metadata) or _PAPER


def _arbitration_config(command: ReplayCommand, episode: Episode) -> ArbitrationConfig:
    """The replay's parameters for ``episode``: the flags given, the recorded values for the rest
    (``ArbitrationConfig`` checks them; the DoF groups are the recorded ones, else the default)."""
    base = recorded_config(episode)
    return replace(
        base,
        beta=base.beta if command.beta is None else command.beta,
        delta=base.delta if command.delta is None else command.delta,
        ema_lambda=base.ema_lambda if command.ema_lambda is None else command.ema_lambda,
        deadzone=base.deadzone if command.deadzone is None else command.deadzone,
    )


def _describe_flags(command: ReplayCommand) -> str:
    given = [
        f"{name} {value:g}"
        for name, value in (
            ("beta", command.beta),
            ("delta", command.delta),
            ("lambda", command.ema_lambda),
            ("deadzone", command.deadzone),
        )
        if value is not None
    ]
    recorded = "the other parameters as each episode recorded them (the paper's where it did not)"
    return ", ".join([*given, recorded]) if given else "each episode's recorded parameters (else the paper's)"


def _confidence_mapping(command: ReplayCommand, episodes: list[Episode]) -> tuple[ConfidenceMapping, str]:
    """The C mapping the flags ask for, and a note when it cannot apply (no recorded distance)."""
    from server.analysis import replay

    chosen = [
        command.confidence_percentiles is not None,
        command.confidence_bounds is not None,
        command.confidence_fit,
    ]
    if sum(chosen) > 1:
        raise ReplayCommandError(
            "choose at most one of --confidence-percentiles, --confidence-bounds, --confidence-fit"
        )
    if command.confidence_percentiles is not None:
        low_pct, high_pct = command.confidence_percentiles
        if not 0.0 <= low_pct < high_pct <= 100.0:  # checked before any distance is looked for
            raise ReplayCommandError(
                f"confidence percentiles need 0 <= LO < HI <= 100, got {low_pct:g} {high_pct:g}"
            )
    if command.confidence_bounds is not None:
        low, high = command.confidence_bounds
        return replay.LinearConfidence(low, high, "--confidence-bounds"), ""
    if not any(chosen):
        return replay.RecordedConfidence(), ""
    distances = replay.recorded_distances(episodes)
    if distances.size == 0:
        return replay.RecordedConfidence(), replay.NO_DISTANCE_NOTE
    if command.confidence_percentiles is not None:
        low_pct, high_pct = command.confidence_percentiles
        return replay.linear_from_percentiles(distances, low_pct, high_pct), ""
    d = [e.columns["knn_distance"][e.columns["policy_available"]] for e in episodes]
    flags = [e.any_intervening[e.columns["policy_available"]] for e in episodes]
    return replay.fit_logistic(np.concatenate(d), np.concatenate(flags)), ""


def _load(folder: Path) -> list[Episode]:
    from server.core.episode_format import EpisodeFormatError
    from server.core.episode_reader import iter_episodes

    if not folder.is_dir():
        raise ReplayCommandError(f"--episodes {folder}: not a folder")
    try:
        episodes = [e for e in iter_episodes(folder, images=False) if e.n_ticks]
    except (EpisodeFormatError, OSError) as exc:
        raise ReplayCommandError(f"--episodes {folder}: {exc}") from exc
    if not episodes:
        raise ReplayCommandError(f"--episodes {folder}: no episode with ticks found")
    return episodes


def run_replay(command: ReplayCommand) -> list[str]:
    """Replay, write the figures and tables; returns the lines to print."""
    from server.analysis import confidence_report as conf
    from server.analysis import replay_report as report
    from server.analysis.replay import OPEN_LOOP, RecordedConfidence, as_recorded, replay_episode
    from server.core.arbitration import mode_from_name

    names = command.mode or ()
    modes = [mode_from_name(name) for name in names]  # unknown names fail before any reading
    episodes = _load(command.episodes)
    if not modes:
        modes = [mode_from_name(name) for name in sorted({e.header.mode for e in episodes})]
    mapping, mapping_note = _confidence_mapping(command, episodes)
    out = command.out
    out.mkdir(parents=True, exist_ok=True)

    recordings = [as_recorded(e) for e in episodes]
    for episode in episodes:  # a malformed flag or record fails before anything is written
        _arbitration_config(command, episode)
    check = [
        replay_episode(e, mode_from_name(e.header.mode), recorded_config(e), RecordedConfidence())
        for e in episodes
    ]
    replays = {
        mode.name: [replay_episode(e, mode, _arbitration_config(command, e), mapping) for e in episodes]
        for mode in modes
    }
    unrecorded = sum(recorded_arbitration(e.header.metadata) is None for e in episodes)
    params = f"{_describe_flags(command)}; {mapping.describe()}"
    md = [
        f"# Counterfactual replay ({OPEN_LOOP})",
        "",
        f"The arbitration re-run over the recorded inputs of {len(episodes)} episodes from "
        f"`{command.episodes}`: {params}. **Open-loop**: the robot would have moved differently "
        "under another mode, so these are the arbitration's answers to what was recorded, not "
        "what a study under these settings would have produced.",
        "",
    ]
    if mapping_note:
        md += [f"_Note: {mapping_note}._", ""]
    recorded_rows = report.table(recordings, recordings)
    md += report.markdown_table("Recorded", recorded_rows)
    report.write_csv(out / "recorded.csv", recorded_rows)
    check_rows = report.table(check, recordings)
    md += report.markdown_table(
        f"Faithfulness check ({OPEN_LOOP}): each episode's recorded mode and recorded parameters, C as "
        f"recorded (max abs delta alpha is 0 when replay is faithful; {unrecorded} of {len(episodes)} "
        "episodes recorded no parameters and were checked with the paper's)",
        check_rows,
    )
    lines = [
        f"{OPEN_LOOP} replay of {len(episodes)} episodes ({params})",
        f"faithfulness check (each episode's recorded mode and parameters, C as recorded; "
        f"{unrecorded} without recorded parameters): "
        f"max |delta alpha| vs recorded {check_rows[-1].max_alpha_change:.4g}",
    ]
    if mapping_note:
        lines.append(f"note: {mapping_note}")
    for name, rows in ((m, report.table(replays[m], recordings)) for m in replays):
        md += report.markdown_table(f"Mode {name} ({OPEN_LOOP} replay; {params})", rows)
        path = out / f"replay_{report.slug(name)}.csv"
        report.write_csv(path, rows)
        pooled = rows[-1]
        alpha = "-" if pooled.alpha_during.n == 0 else f"{pooled.alpha_during.mean:.3f}"
        lines.append(
            f"{name}: mean alpha during interventions {alpha} over {pooled.intervention_steps} steps, "
            f"max |delta alpha| vs recorded {pooled.max_alpha_change:.4f}; table {path}"
        )
    md += conf.markdown(conf.confidence_report(episodes))
    for i, (episode, recording) in enumerate(zip(episodes, recordings, strict=True)):
        figure = out / f"replay_{report.slug(episode.header.episode_id)}.png"
        mine = [replays[m][i] for m in replays]
        report.write_figure(figure, recording, mine, episode.header.group_names)
    (out / "replay.md").write_text("\n".join(md), encoding="utf-8")
    lines.append(f"report: {out / 'replay.md'} ({len(episodes)} figures)")
    return lines
