"""Scripted experts: a small CI share of the success figure (the full one: bench/adapters_experts.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from robot_adapters.demos import record_demos, run_expert_episode
from robot_adapters.expert_registry import make_expert
from robot_adapters.experts import ExpertError, LiftExpert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from server.cli.main import SUBCOMMANDS
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode

pytest.importorskip("robosuite")


@pytest.fixture(scope="module")
def lift() -> Iterator[MujocoAdapter]:
    with MujocoAdapter(MujocoConfig(task="lift")) as adapter:
        yield adapter


@pytest.mark.parametrize("seed", [100, 101, 102])
def test_lift_expert_succeeds(lift: MujocoAdapter, seed: int) -> None:
    attempt = run_expert_episode(lift, make_expert(lift), seed)
    assert attempt.success and attempt.highest_subtask == 2


@pytest.mark.parametrize(("task", "seed"), [("door", 100), ("pick_place_can", 100)])
def test_other_experts_succeed(task: str, seed: int) -> None:
    with MujocoAdapter(MujocoConfig(task=task)) as adapter:
        attempt = run_expert_episode(adapter, make_expert(adapter), seed)
        assert attempt.success
        assert attempt.highest_subtask == adapter.spec.n_subtasks


def test_expert_is_a_policy(lift: MujocoAdapter) -> None:
    expert = LiftExpert(lift)
    obs = lift.reset(0)
    chunk = expert.infer([obs])
    assert chunk.actions.shape == (1, 7) and chunk.confidence == 1.0
    assert np.all(np.abs(chunk.actions) <= 1.0)
    assert expert.spec.observation_shapes == lift.spec.observation_shapes


def test_make_expert_refuses_unknown_tasks() -> None:
    class NoTask:
        task = None

    with pytest.raises(ExpertError, match="lift"):
        make_expert(NoTask())


def test_record_demos_keeps_successful_episodes(tmp_path: Path) -> None:
    paths = record_demos("lift", 2, tmp_path, seed=7)
    assert len(paths) == 2
    for path in paths:
        episode = read_episode(path)
        assert episode.header.source is EpisodeSource.DEMO and episode.header.task == "lift"
        assert episode.footer is not None and episode.footer.success
        columns = episode.columns
        np.testing.assert_array_equal(columns["training_target"], columns["executed_action"])
        assert np.all(columns["alpha"] == 1.0) and not columns["intervening"].any()
        assert episode.observation["robot0_eef_pos"].shape == (episode.n_ticks, 3)


def test_demos_cli_is_registered() -> None:
    from robot_adapters.cli import parse_demos

    command = parse_demos(["--task", "lift", "--episodes", "3", "--out", "/tmp/x", "--robots", "XArm7"])
    assert (command.episodes, command.sim.task, command.sim.robots) == (3, "lift", "XArm7")
    assert SUBCOMMANDS["demos"][1] == "robot_adapters.cli:demos_main"


@pytest.mark.parametrize("mode", ["blendagger", "hg_dagger"])
def test_simulated_operator_on_lift(lift: MujocoAdapter, mode: str) -> None:
    from robot_adapters.reference_policies import DriftingPolicy
    from robot_adapters.simulated_operator import SimulatedOperator
    from server.core.arbitration import ArbitrationConfig, ArbitrationState, arbitrate, mode_from_name

    config = ArbitrationConfig()
    counts = {}
    for drifting in (False, True):
        lift.reset(5)
        driver = DriftingPolicy(LiftExpert(lift), good_steps=20) if drifting else LiftExpert(lift)
        operator = SimulatedOperator(LiftExpert(lift), seed=0)
        state = ArbitrationState.initial(config.groups)
        executed = np.zeros(7)
        for _ in range(150):
            command = operator.step(executed)
            result = arbitrate(
                operator.human_action(command),
                driver.act(),
                1.0 if not drifting else 0.3,
                state,
                mode_from_name(mode),
                config,
                human_gripper_active=command.gripper_active,
            )
            state = result.state
            executed = lift.command(result.blended).action
        counts[drifting] = operator.n_interventions
    assert counts[False] == 0
    assert counts[True] >= 1
