"""Autonomous evaluation: N seeded rollouts of a policy on a robot adapter, success and subtask rates.

The policy runs alone (no operator, no arbitration): every ``n_action_steps`` ticks it is asked
for a chunk from the last ``obs_history`` observations, and the chunk's actions are commanded
one per tick until the next request. A rollout ends when the adapter reports success or after
``max_ticks``. Rollout ``i`` resets the adapter with seed ``seed + i``, so two evaluations with
the same seed see the same initial states. Torch-free: any ``server.core.policy.Policy`` works.

With a :class:`RolloutRecording` each rollout is also written as an ``EVALUATION`` episode (mode
``autonomous``: no human input, alpha 1 in every group, the policy's action executed), so an
evaluation can be audited and analysed like any other episode.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robot_adapters.base import RobotAdapter
from server.core.arbitration import DofGroups
from server.core.episode_format import EPISODE_SUFFIX, EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_metadata import ADAPTER
from server.core.episode_writer import EpisodeWriter
from server.core.policy import Observation, Policy

ProgressCallback = Callable[[float, str], None]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RolloutConfig:
    n_rollouts: int = 10
    seed: int = 0
    max_ticks: int = 600  # 20 s at 30 Hz

    def __post_init__(self) -> None:
        if self.n_rollouts < 1:
            raise ValueError(f"n_rollouts must be >= 1, got {self.n_rollouts}")
        if self.max_ticks < 1:
            raise ValueError(f"max_ticks must be >= 1, got {self.max_ticks}")


@dataclass(frozen=True)
class RolloutRecording:
    """Where and how to record evaluation rollouts as episodes."""

    directory: Path
    task: str
    id_prefix: str = "eval"
    groups: DofGroups = field(default_factory=DofGroups)
    metadata: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RolloutResult:
    seed: int
    success: bool
    highest_subtask: int
    n_ticks: int
    episode_path: str | None = None  # the recorded EVALUATION episode, when recording


@dataclass(frozen=True)
class EvaluationSummary:
    n_rollouts: int
    n_subtasks: int
    success_rate: float
    subtask_rates: tuple[float, ...]  # [k-1]: fraction of rollouts that reached subtask k
    mean_highest_subtask: float
    rollouts: tuple[RolloutResult, ...]

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["subtask_rates"] = list(self.subtask_rates)
        data["rollouts"] = [asdict(r) for r in self.rollouts]
        return data


def run_rollouts(
    policy: Policy,
    adapter: RobotAdapter,
    config: RolloutConfig,
    progress: ProgressCallback | None = None,
    recording: RolloutRecording | None = None,
) -> EvaluationSummary:
    """Run ``config.n_rollouts`` seeded rollouts on a connected adapter and summarise them."""
    results: list[RolloutResult] = []
    for index in range(config.n_rollouts):
        seed = config.seed + index
        writer = None if recording is None else _writer(recording, adapter, seed, index)
        try:
            results.append(_rollout(policy, adapter, seed, config.max_ticks, writer))
        except BaseException:
            if writer is not None:
                writer.abandon()  # kept, and read as interrupted
            raise
        if progress is not None:
            done = len(results)
            rate = sum(r.success for r in results) / done
            progress(done / config.n_rollouts, f"rollout {done}/{config.n_rollouts}: success rate {rate:.2f}")
    return summarise(results, adapter.spec.n_subtasks)


def summarise(results: list[RolloutResult], n_subtasks: int) -> EvaluationSummary:
    if not results:
        raise ValueError("no rollouts to summarise")
    n = len(results)
    highest = np.array([r.highest_subtask for r in results])  # (n,)
    return EvaluationSummary(
        n_rollouts=n,
        n_subtasks=n_subtasks,
        success_rate=sum(r.success for r in results) / n,
        subtask_rates=tuple(float(np.mean(highest >= k)) for k in range(1, n_subtasks + 1)),
        mean_highest_subtask=float(highest.mean()),
        rollouts=tuple(results),
    )


def _rollout(
    policy: Policy, adapter: RobotAdapter, seed: int, max_ticks: int, writer: EpisodeWriter | None
) -> RolloutResult:
    spec = policy.spec
    policy.reset()
    observation: Observation = adapter.reset(seed=seed)
    history: deque[Observation] = deque([observation] * spec.obs_history, maxlen=spec.obs_history)
    chunk: FloatArray | None = None  # (horizon, A)
    confidence = 1.0
    step = 0
    ticks = 0
    for ticks in range(1, max_ticks + 1):
        if chunk is None or step >= min(spec.n_action_steps, len(chunk)):
            reply = policy.infer(list(history))
            chunk, confidence = np.asarray(reply.actions, dtype=np.float64), reply.confidence
            step = 0
        action = chunk[step]  # (A,)
        step += 1
        if np.isfinite(action).all():
            executed = np.asarray(adapter.command(np.clip(action, -1.0, 1.0)).action, dtype=np.float64)
        else:  # a broken policy output holds the robot and is recorded as zeros
            adapter.hold()
            action = executed = np.zeros_like(action)
        if writer is not None:
            writer.append(_tick(ticks - 1, observation, action, executed, confidence, writer.header))
            if writer.due(time.monotonic()):
                writer.flush(time.monotonic())
        observation = adapter.observe()
        history.append(observation)
        if adapter.progress().success:
            break
    adapter.hold()
    final = adapter.progress()
    path = None
    if writer is not None:
        reason = "success" if final.success else "timeout"
        writer.close(EpisodeFooter(ticks, time.time(), reason, final.success, final.highest_subtask))
        path = str(writer.path)
    return RolloutResult(seed, final.success, final.highest_subtask, ticks, path)


def _writer(recording: RolloutRecording, adapter: RobotAdapter, seed: int, index: int) -> EpisodeWriter:
    spec = adapter.spec
    episode_id = f"{recording.id_prefix}-{index:03d}-seed{seed}"
    header = EpisodeHeader(
        episode_id=episode_id,
        source=EpisodeSource.EVALUATION,
        task=recording.task,
        mode="autonomous",
        action_dim=recording.groups.action_dim,
        group_names=recording.groups.names,
        observation_shapes=dict(spec.observation_shapes),
        control_rate_hz=spec.scaling.control_rate_hz,
        seed=seed,
        created_unix_s=time.time(),
        metadata={ADAPTER: spec.name, **recording.metadata},
    )
    return EpisodeWriter(recording.directory / f"{episode_id}{EPISODE_SUFFIX}", header)


def _tick(
    index: int,
    observation: Observation,
    action: FloatArray,
    executed: FloatArray,
    confidence: float,
    header: EpisodeHeader,
) -> TickRecord:
    n_groups = len(header.group_names)
    zeros_g = np.zeros(n_groups)
    return TickRecord(
        tick=index,
        t_monotonic_s=time.monotonic(),
        t_wall_s=time.time(),
        observation={k: np.asarray(observation[k]) for k in header.observation_shapes},
        human_action=np.zeros(header.action_dim),
        human_present=False,
        policy_action=action,
        policy_available=True,
        blended_action=action,
        executed_action=executed,
        training_target=action,
        similarity=zeros_g,
        magnitude=zeros_g,
        alpha_target=np.ones(n_groups),
        alpha=np.ones(n_groups),
        intervening=np.zeros(n_groups, dtype=bool),
        confidence=float(confidence),
    )
