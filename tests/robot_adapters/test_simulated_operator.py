"""The simulated operator: intervenes on drift, stays out when the expert drives."""

from __future__ import annotations

import numpy as np
import pytest

from robot_adapters.fake import FakeAdapter, FakeConfig
from robot_adapters.reference_policies import DriftingPolicy, FakeReachExpert
from robot_adapters.simulated_operator import (
    GROUPS,
    PRESETS,
    OperatorProfile,
    SimulatedOperator,
    divergence,
    profile_from_name,
)
from server.core.arbitration import ArbitrationConfig, ArbitrationState, arbitrate, mode_from_name

MODES = ("blendagger", "hg_dagger", "fixed_alpha", "without_uncertainty")


def _loop(mode: str, drifting: bool, preset: str = "expert", seed: int = 0, ticks: int = 240) -> dict:
    config = ArbitrationConfig()
    adapter = FakeAdapter(FakeConfig(start_noise_m=0.0))
    adapter.connect()
    adapter.reset(seed=3)
    expert = FakeReachExpert(adapter)
    policy = DriftingPolicy(FakeReachExpert(adapter), good_steps=10, seed=seed) if drifting else expert
    operator = SimulatedOperator(FakeReachExpert(adapter), PRESETS[preset], seed=seed)
    state = ArbitrationState.initial(config.groups)
    executed = np.zeros(7)
    first = None
    twists = []
    closest_m = np.inf
    for tick in range(ticks):
        command = operator.step(executed)
        twists.append(command.twist)
        if operator.intervening and first is None:
            first = tick
        human = operator.human_action(command)
        result = arbitrate(
            human,
            policy.act(),
            policy.confidence({}),
            state,
            mode_from_name(mode),
            config,
            human_gripper_active=command.gripper_active,
        )
        state = result.state
        executed = adapter.command(result.blended).action
        closest_m = min(closest_m, float(np.linalg.norm(adapter.goal_position_m - adapter.ee_position_m)))
        if adapter.progress().success:
            break
    return {
        "operator": operator,
        "success": adapter.progress().success,
        "first": first,
        "twists": np.array(twists),
        "closest_m": closest_m,
        "adapter": adapter,
    }


@pytest.mark.parametrize("mode", MODES)
def test_stays_out_when_the_expert_drives(mode: str) -> None:
    run = _loop(mode, drifting=False)
    assert run["success"]
    assert run["operator"].n_interventions == 0
    assert np.all(run["twists"] == 0)


@pytest.mark.parametrize("mode", MODES)
def test_intervenes_when_a_bad_policy_drifts_and_rescues_the_task(mode: str) -> None:
    run = _loop(mode, drifting=True)
    operator = run["operator"]
    assert operator.n_interventions >= 1
    assert 10 < run["first"] < 10 + 45  # within 1.5 s of the drift starting at tick 10
    # Blending keeps part of the drifting policy, so only the takeover mode must finish; every
    # mode must bring the robot far closer to the goal than the policy alone (see below).
    # fixed alpha = 0.5 settles where half the operator's P-command balances half the drift.
    assert run["closest_m"] < (0.07 if mode == "fixed_alpha" else 0.03)
    if mode == "hg_dagger":
        assert run["success"]


def test_without_the_operator_the_drifting_policy_fails() -> None:
    adapter = FakeAdapter(FakeConfig(start_noise_m=0.0))
    adapter.connect()
    adapter.reset(seed=3)
    policy = DriftingPolicy(FakeReachExpert(adapter), good_steps=10)
    closest_m = np.inf
    for _ in range(240):
        adapter.command(policy.act())
        closest_m = min(closest_m, float(np.linalg.norm(adapter.goal_position_m - adapter.ee_position_m)))
    assert not adapter.progress().success
    assert closest_m > 0.05


def test_deterministic_for_a_seed_and_seed_dependent() -> None:
    a = _loop("blendagger", drifting=True, seed=1)["twists"]
    b = _loop("blendagger", drifting=True, seed=1)["twists"]
    c = _loop("blendagger", drifting=True, seed=2)["twists"]
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_novice_reacts_later_than_expert() -> None:
    expert = _loop("hg_dagger", drifting=True, preset="expert")
    novice = _loop("hg_dagger", drifting=True, preset="novice")
    assert novice["first"] > expert["first"]


def test_axis_dominance_and_deadzone() -> None:
    run = _loop("hg_dagger", drifting=True, preset="novice")
    twists = run["twists"]
    active_groups = np.array([[np.any(t[list(g)] != 0) for g in GROUPS] for t in twists])
    assert active_groups.sum(axis=1).max() <= PRESETS["novice"].max_groups
    nonzero = np.abs(twists[twists != 0])
    assert nonzero.size > 0 and nonzero.min() >= PRESETS["novice"].deadzone
    assert np.all(np.abs(twists) <= 1.0)


def test_stall_triggers_intervention() -> None:
    adapter = FakeAdapter(FakeConfig(start_noise_m=0.0))
    adapter.connect()
    adapter.reset(seed=3)
    profile = OperatorProfile(divergence_threshold=50.0, stall_s=1.0)  # divergence can't trigger
    operator = SimulatedOperator(FakeReachExpert(adapter), profile)
    ticks = 0
    while not operator.intervening and ticks < 120:
        operator.step(np.zeros(7))  # the robot never moves
        ticks += 1
    assert operator.intervening and operator.last_reason == "stall"
    assert 30 <= ticks <= 30 + 10


def test_divergence_and_profile_validation() -> None:
    plan = np.array([1.0, 0, 0, 0, 0, 0, 0])
    assert divergence(plan, plan) == 0.0
    assert divergence(plan, -plan) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="preset"):
        profile_from_name("wizard")
    with pytest.raises(ValueError, match="max_groups"):
        OperatorProfile(max_groups=0)
    assert profile_from_name("novice", gain=0.5).gain == 0.5


def test_inputs_keep_counting_across_episodes_so_the_server_keeps_accepting_them():
    # Regression: reset() used to restart seq at 0, and the server's mailbox ignores an input
    # older than the last accepted one, so every episode after the first lost its operator.
    from server.station.operator_session import ClientInfo, InputOutcome, OperatorSessions
    from server.station.settings import OperatorConfig

    sessions = OperatorSessions(OperatorConfig())
    sessions.connect(ClientInfo("sim", "simulated operator", "operator"))
    assert sessions.claim("sim")
    adapter = FakeAdapter(FakeConfig(start_noise_m=0.0))
    adapter.connect()
    operator = SimulatedOperator(FakeReachExpert(adapter), seed=0)
    now_s, seqs = 0.0, []
    for episode in range(3):
        adapter.reset(seed=episode)
        operator.reset(episode)
        for _ in range(20):
            command = operator.step(np.zeros(7))
            seqs.append(command.seq)
            now_s += 1 / 30
            assert sessions.submit("sim", command, now_s) is InputOutcome.ACCEPTED
    assert seqs == sorted(set(seqs))
