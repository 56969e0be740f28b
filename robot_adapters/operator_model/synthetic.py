"""Episodes of a known simulated person on the fake robot: ground truth for ``operator-fit``.

The fake adapter (``robot_adapters.fake``, a kinematic reach-and-close task) runs under the
real arbitration (``server.core.arbitration``) with a policy that wanders: the reach expert's
action plus a slowly varying (Ornstein-Uhlenbeck) disturbance, so the person has something to
correct and, under blending, a robot that sometimes lags their command. Every tick is recorded
with the real episode writer, so the files are what a station records.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import numpy.typing as npt

from robot_adapters.fake import FakeAdapter, FakeConfig
from robot_adapters.operator_model.intent import FakeReachIntent
from robot_adapters.operator_model.person import PersonParams
from robot_adapters.operator_model.simulated_person import SimulatedPerson
from server.core import episode_metadata as meta
from server.core.arbitration import ArbitrationConfig, ArbitrationState, arbitrate, mode_from_name
from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_writer import EpisodeWriter

Array = npt.NDArray[np.float64]


class WanderingPolicy:
    """Reach-expert action + an OU disturbance of SD ``wander`` and time constant ``tau_s``."""

    def __init__(self, adapter: FakeAdapter, seed: int, wander: float = 0.6, tau_s: float = 1.0) -> None:
        self.adapter = adapter
        self.rng = np.random.default_rng(seed)
        self.wander = wander
        self.decay = float(np.exp(-1.0 / (30.0 * tau_s)))
        self.disturbance = np.zeros(6)

    def act(self) -> Array:
        state = self.adapter.privileged_state()
        error = np.asarray(state["goal_pos"]) - np.asarray(state["ee_pos"])
        action = np.zeros(7)
        action[:3] = np.clip(error * 8.0, -1.0, 1.0)
        shock = self.rng.normal(0.0, self.wander * np.sqrt(1.0 - self.decay**2), 6)
        self.disturbance = self.decay * self.disturbance + shock
        action[:6] += self.disturbance
        action[6] = 1.0 if np.linalg.norm(error) < 0.015 else -1.0
        return np.clip(action, -1.0, 1.0)


def record_fake_episode(
    person: PersonParams,
    mode: str,
    seed: int,
    out_dir: Path,
    n_ticks: int = 450,
    confidence: float = 0.9,
    wander: float = 0.6,
) -> Path:
    """One episode of ``person`` under arbitration ``mode`` on the fake robot; its path."""
    adapter = FakeAdapter(FakeConfig(start_noise_m=0.1, seed=seed))
    adapter.connect()
    observation = adapter.reset(seed=seed)
    config = ArbitrationConfig()
    arbitration_mode = mode_from_name(mode)
    policy = WanderingPolicy(adapter, seed, wander)
    operator = SimulatedPerson(FakeReachIntent(adapter, person.intent), person, 30.0, seed)
    episode_id = f"{person.participant_id}-{mode}-s{seed}"
    header = EpisodeHeader(
        episode_id=episode_id,
        source=EpisodeSource.COLLECTION,
        task="fake_reach",
        mode=mode,
        action_dim=7,
        group_names=config.groups.names,
        observation_shapes={k: tuple(np.asarray(v).shape) for k, v in observation.items()},
        control_rate_hz=30.0,
        seed=seed,
        created_unix_s=time.time(),
        metadata=meta.provenance(method=mode, participant=person.participant_id),
    )
    writer = EpisodeWriter(out_dir / f"{episode_id}.episode", header)
    state = ArbitrationState.initial(config.groups)
    executed = np.zeros(7)
    for tick in range(n_ticks):
        command = operator.step(executed)
        human = operator.human_action(command)
        action = policy.act()
        result = arbitrate(human, action, confidence, state, arbitration_mode, config, command.gripper_active)
        state = result.state
        executed = np.asarray(adapter.command(result.blended).action, dtype=np.float64)
        writer.append(
            TickRecord(
                tick=tick,
                t_monotonic_s=tick / 30.0,
                t_wall_s=header.created_unix_s + tick / 30.0,
                observation=observation,
                human_action=np.zeros(7) if human is None else human,
                human_present=human is not None,
                policy_action=action,
                policy_available=True,
                blended_action=result.blended,
                executed_action=executed,
                training_target=result.training_target,
                similarity=result.similarity,
                magnitude=result.magnitude,
                alpha_target=result.alpha_target,
                alpha=result.alpha,
                intervening=result.intervening,
                confidence=confidence,
            )
        )
        observation = adapter.observe()
    writer.close(EpisodeFooter(n_ticks=n_ticks, ended_unix_s=time.time(), reason="timeout"))
    adapter.close()
    return writer.path
