"""Collection episodes: the simulated operator corrects the policy through the server's loop.

Every tick the simulated operator (``robot_adapters.simulated_operator``) looks at the robot's
actual, blended motion and decides whether to push; its input goes into the station's operator
mailbox exactly as a browser's would, and the loop arbitrates it with the method's mode. So the
operator behaves the same under every mode, and every method's data is recorded by the same
recorder the server uses.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from server.core.episode_format import EpisodeSource
from server.core.episode_metadata import OPERATOR_PRESET, OPERATOR_SEED
from server.experiment.config import MethodSpec
from server.experiment.evaluate import run_sim_episode
from server.experiment.operator_choice import OperatorChoice
from server.experiment.sim_station import SimClock, completed_episode, fresh_episode_id, make_station
from server.station.operator_session import ClientInfo

OPERATOR_CLIENT = "simulated-operator"


def collect_episodes(
    *,
    task: str,
    checkpoint: Path,
    method: MethodSpec,
    seeds: list[int],
    out_dir: Path,
    max_ticks: int,
    operator_preset: str,
    operator_model: str = "scripted",
    metadata: dict[str, Any],
    id_prefix: str,
) -> list[dict[str, Any]]:
    """One episode per seed (skipping seeds already recorded); a summary per episode."""
    import numpy as np

    from robot_adapters.expert_registry import make_expert

    out_dir.mkdir(parents=True, exist_ok=True)
    clock = SimClock()
    station = make_station(task, checkpoint, method.mode, method.training_target, out_dir, seeds[0], clock)
    summaries: list[dict[str, Any]] = []
    try:
        station.sessions.connect(
            ClientInfo(client_id=OPERATOR_CLIENT, label="simulated operator", role="operator")
        )
        if not station.sessions.claim(OPERATOR_CLIENT):
            raise RuntimeError("the simulated operator could not take the control lease")
        expert = make_expert(station.adapter)
        rate_hz = station.config.loop.control_rate_hz
        operators = OperatorChoice(operator_model, operator_preset, expert, station.adapter, rate_hz)
        for index, seed in enumerate(seeds):
            if completed_episode(out_dir, f"{id_prefix}-s{seed}") is not None:
                continue
            operator = operators.for_episode(index, seed)

            def before_tick(last_tick: Any, seed: int = seed, operator: Any = operator) -> None:
                if last_tick is None:  # the adapter was just reset for this episode
                    expert.reset()
                    operator.reset(seed)
                    executed = np.zeros(7)
                else:
                    executed = last_tick.executed_action
                # Streamed every tick, zeros while hands are off, exactly as a browser does.
                station.submit_operator_input(OPERATOR_CLIENT, operator.step(executed))

            episode_id = fresh_episode_id(out_dir, f"{id_prefix}-s{seed}")
            summary = run_sim_episode(
                station,
                clock,
                episode_id,
                task,
                seed,
                EpisodeSource.COLLECTION,
                {
                    **metadata,
                    OPERATOR_PRESET: operator_preset,
                    OPERATOR_SEED: seed,
                    **operators.metadata(operator),
                },
                max_ticks,
                before_tick,
            )
            summaries.append(
                {
                    "episode_id": summary.episode_id,
                    "seed": seed,
                    "n_ticks": summary.n_ticks,
                    "success": summary.success,
                    "highest_subtask": summary.highest_subtask,
                    "operator_interventions": operator.n_interventions,
                    "operator_intervention_ticks": operator.total_intervention_ticks,
                }
            )
        station.sync_recorder()
    finally:
        station.close()
    return summaries
