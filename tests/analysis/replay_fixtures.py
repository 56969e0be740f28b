"""Episodes recorded through the real station and control loop, for the replay tests.

A ``FakeAdapter`` robot, a policy (the scripted one, or a tiny trained diffusion policy whose
confidence comes from its real kNN index) and an operator script that pushes, disagrees, varies
its magnitude and holds the gripper control, so every branch of the arbitration is exercised.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from robot_adapters.fake import FakeAdapter, FakeConfig
from server.core.arbitration import ArbitrationConfig
from server.core.episode_format import EpisodeSource
from server.core.policy import ActionChunk, Observation, Policy
from server.core.protocol import OperatorInput
from server.station.operator_session import ClientInfo, InputOutcome
from server.station.settings import BrokerConfig, LoopConfig, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

Twist = tuple[float, float, float, float, float, float]
# tick -> (twist, gripper, gripper held) while the operator pushes, None while hands off
OperatorScript = Callable[[int], tuple[Twist, float, bool] | None]


def mixed_operator(t: int) -> tuple[Twist, float, bool] | None:
    """Hands off, then a disagreeing push on xy, a small z nudge inside and outside the deadzone,
    a rotation with the gripper held, an agreeing push, hands off again."""
    if 10 <= t < 22:
        return (0.0, -0.8, 0.0, 0.0, 0.0, 0.0), 0.0, False
    if 22 <= t < 26:
        return (0.0, 0.0, 0.01 if t < 24 else 0.3, 0.0, 0.0, 0.0), 0.0, False
    if 30 <= t < 38:
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.6), 1.0, True
    if 42 <= t < 50:
        return (0.2 + 0.05 * (t - 42), 0.05, 0.0, 0.0, 0.0, 0.0), -1.0, False
    return None


def record_episode(
    directory: Path,
    policy: Policy,
    episode_id: str,
    *,
    mode: str = "blendagger",
    arbitration: ArbitrationConfig | None = None,
    operator: OperatorScript = mixed_operator,
    n_ticks: int = 60,
    seed: int = 3,
    source: EpisodeSource = EpisodeSource.COLLECTION,
) -> Path:
    """One episode of ``n_ticks`` through the station's control loop (non-real-time, synchronous broker)."""
    config = StationConfig(
        mode=mode,
        arbitration=arbitration or ArbitrationConfig(),
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True),
        recorder_dir=directory,
    )
    clock = [100.0]
    with Station(config, FakeAdapter(FakeConfig()), policy, clock=lambda: clock[0]) as station:
        station.sessions.connect(ClientInfo("c1", "alice", "operator"))
        assert station.sessions.claim("c1")
        station.start_episode(episode_id=episode_id, task="reach", seed=seed, source=source, metadata={})
        seq = 0
        for t in range(n_ticks):
            command = operator(t)
            if command is not None:
                twist, gripper, held = command
                seq += 1
                value = OperatorInput(seq=seq, twist=twist, gripper=gripper, gripper_active=held)
                assert station.submit_operator_input("c1", value) is InputOutcome.ACCEPTED
            else:  # hands off: releasing clears the latest input; the lease is taken back at once
                station.sessions.release("c1")
                station.sessions.claim("c1")
            station.loop.tick()
            clock[0] += 1 / 30
        summary = station.stop_episode()
        station.sync_recorder()
    assert summary.path is not None
    return summary.path


def record_demos(directory: Path, n: int = 6) -> Path:
    """Autonomous episodes of the scripted reaching policy, as base demonstrations."""
    for i in range(n):
        record_episode(
            directory,
            ScriptedPolicy(toward_goal=True),
            f"demo-{i}",
            mode="autonomous",
            operator=lambda _t: None,
            n_ticks=50,
            seed=100 + i,
            source=EpisodeSource.DEMO,
        )
    return directory


LOW, HIGH = 0.5, 2.0  # the bounds DistancePolicy normalises with


class DistancePolicy(ScriptedPolicy):
    """The scripted policy reporting a k-th-neighbour distance that grows chunk by chunk, and the
    confidence the worker would derive from it with bounds (LOW, HIGH)."""

    def infer(self, history: list[Observation]) -> ActionChunk:
        chunk = super().infer(history)
        distance = 0.3 + 0.25 * self.n_infer
        confidence = 1.0 - float(np.clip((distance - LOW) / (HIGH - LOW), 0.0, 1.0))
        return ActionChunk(
            chunk.actions, confidence, chunk.timings_ms, chunk.checkpoint_id, distance, (LOW, HIGH)
        )


def tiny_trained_policy(root: Path) -> Policy:
    """A ``cpu-small`` diffusion policy trained for a few steps on scripted Fake demos, in-process."""
    from policy_worker.local_policy import LocalDiffusionPolicy

    return LocalDiffusionPolicy.from_checkpoint(tiny_checkpoint(root))


def tiny_checkpoint(root: Path) -> Path:
    """A ``cpu-small`` checkpoint trained for 4 small steps on 3 scripted Fake demos: its actions are
    poor, its kNN index and calibration are real (all the confidence tests need)."""
    from policy_worker.training import base_config, train_policy

    demos = record_demos(root / "demos", 3)
    config = base_config(
        "cpu-small",
        (demos,),
        root / "ckpt",
        num_steps=4,
        batch_size=8,
        seed=1,
        progress=False,
        torch_threads=1,
    )
    return train_policy(config)


def write_v1_fixture(path: Path) -> Path:
    """The stored format-1 episode of the episode-format tests (recorded before ``knn_distance``)."""
    fixture = Path(__file__).parents[1] / "server" / "fixtures" / "episode_format_v1.json"
    path.write_bytes(bytes.fromhex(json.loads(fixture.read_text())["hex"]))
    return path
