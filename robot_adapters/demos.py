"""Record base demonstrations with the scripted experts, in the project's episode format.

Only successful episodes are kept: an attempt that fails within the task's horizon is
discarded (never written) and the next seed is tried, up to ``max_attempts``. A kept episode
has source ``DEMO`` and arbitration mode ``autonomous``: the expert drives as the "policy"
(``policy_action`` = expert action, alpha = 1, no intervention), ``training_target`` and
``executed_action`` are what the adapter actually sent after the safety clamp.
"""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_adapters.base import with_simulator
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from server.core.arbitration import DofGroups
from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_metadata import EXPERT, ROBOTS, SUCCESSFUL_ONLY
from server.core.episode_writer import EpisodeWriter


class DemoError(RuntimeError):
    """Too few successful demonstrations within the allowed attempts."""


@dataclass(frozen=True)
class Attempt:
    seed: int
    success: bool
    highest_subtask: int
    ticks: list[TickRecord]


def run_expert_episode(
    adapter: MujocoAdapter, expert: Any, seed: int, max_steps: int | None = None
) -> Attempt:
    """One expert rollout from ``reset(seed)``; stops at success or after the horizon."""
    groups = DofGroups()
    n_groups = groups.count
    obs = adapter.reset(seed)
    expert.reset()
    rate = adapter.spec.scaling.control_rate_hz
    ticks: list[TickRecord] = []
    for tick in range(max_steps or adapter.horizon_steps):
        action = expert.act()
        state = adapter.simulator_state()  # when ``obs`` was read: the command moves it
        sent = adapter.command(action)
        ticks.append(
            TickRecord(
                tick=tick,
                t_monotonic_s=tick / rate,
                t_wall_s=time.time(),
                observation=obs,
                human_action=np.zeros(7),
                human_present=False,
                policy_action=np.asarray(action, dtype=np.float64),
                policy_available=True,
                blended_action=np.asarray(action, dtype=np.float64),
                executed_action=sent.action,
                training_target=sent.action,
                similarity=np.ones(n_groups),
                magnitude=np.zeros(n_groups),
                alpha_target=np.ones(n_groups),
                alpha=np.ones(n_groups),
                intervening=np.zeros(n_groups, dtype=bool),
                confidence=1.0,
                holding=sent.refused,
                sim_state=state,
            )
        )
        obs = adapter.observe()
        if adapter.progress().success:
            break
    progress = adapter.progress()
    return Attempt(seed, progress.success, progress.highest_subtask, ticks)


def write_episode(path: Path, adapter: MujocoAdapter, attempt: Attempt, expert_name: str) -> Path:
    spec = adapter.spec
    header = EpisodeHeader(
        episode_id=path.stem,
        source=EpisodeSource.DEMO,
        task=adapter.task.name if adapter.task else adapter.config.task,
        mode="autonomous",
        action_dim=7,
        group_names=DofGroups().names,
        observation_shapes=dict(spec.observation_shapes),
        control_rate_hz=spec.scaling.control_rate_hz,
        seed=attempt.seed,
        created_unix_s=time.time(),
        metadata={EXPERT: expert_name, ROBOTS: adapter.config.robots, SUCCESSFUL_ONLY: True},
    )
    header = with_simulator(header, adapter.simulator_model())  # the reset's model (no hard resets)
    writer = EpisodeWriter(path, header)
    for tick in attempt.ticks:
        writer.append(tick)
    writer.close(
        EpisodeFooter(
            n_ticks=len(attempt.ticks),
            ended_unix_s=time.time(),
            reason="success" if attempt.success else "timeout",
            success=attempt.success,
            highest_subtask=attempt.highest_subtask,
        )
    )
    return path


def record_demos(
    task: str,
    episodes: int,
    out_dir: Path,
    seed: int = 0,
    robots: str = "Panda",
    max_attempts: int | None = None,
    config: MujocoConfig | None = None,
) -> list[Path]:
    """Record ``episodes`` successful expert demonstrations of ``task`` into ``out_dir``.

    Seeds ``seed, seed + 1, ...`` are tried in order; failed attempts are skipped. Raises
    ``DemoError`` when ``max_attempts`` (default ``2 * episodes + 5``) run out first.
    """
    from robot_adapters.expert_registry import make_expert

    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    out_dir = Path(out_dir)
    limit = max_attempts or 2 * episodes + 5
    adapter = MujocoAdapter(config or MujocoConfig(task=task, robots=robots, seed=seed))
    paths: list[Path] = []
    with adapter:
        expert = make_expert(adapter)
        for attempt_index in range(limit):
            if len(paths) == episodes:
                break
            attempt = run_expert_episode(adapter, expert, seed + attempt_index)
            if not attempt.success:
                continue
            name = f"demo_{task}_s{attempt.seed:05d}_{uuid.uuid4().hex[:8]}.episode"
            paths.append(write_episode(out_dir / name, adapter, attempt, expert.name))
    if len(paths) < episodes:
        raise DemoError(
            f"only {len(paths)} of {episodes} demonstrations of {task!r} succeeded in {limit} attempts"
        )
    return paths
