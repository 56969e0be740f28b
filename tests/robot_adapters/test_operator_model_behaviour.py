"""Operator model v2, the person: adaptation, one release rule for every method, seeds, population."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest

from robot_adapters.fake import FakeAdapter, FakeConfig
from robot_adapters.operator_model import (
    Adaptation,
    AdaptationParams,
    DecisionInputs,
    DecisionParams,
    FakeReachIntent,
    InterventionDecision,
    SimulatedPerson,
    population,
    sample_person,
)
from robot_adapters.operator_model.synthetic import WanderingPolicy
from robot_adapters.simulated_operator import OperatorProfile, SimulatedOperator
from server.core.arbitration import ArbitrationConfig, ArbitrationState, arbitrate, mode_from_name
from server.experiment.config import ExperimentConfig, ExperimentConfigError, profile
from server.experiment.operator_choice import OperatorChoice

RATE_HZ = 30.0


def test_adaptation_pushes_harder_while_the_robot_lags_and_eases_off_when_it_follows() -> None:
    delay = 6
    adaptation = Adaptation(AdaptationParams(), RATE_HZ, delay)
    command = np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
    lagging = [adaptation.update(command, 0.3 * command) for _ in range(60)]
    assert lagging[delay - 1] == 1.0  # nothing seen yet within the reaction delay
    assert np.all(np.diff(lagging) >= 0) and lagging[-1] > 1.5
    following = [adaptation.update(command, command) for _ in range(90)]
    assert following[-1] < following[delay]  # eases off ...
    assert following[-1] >= 1.0 and following[-1] < 1.1  # ... back towards its own choice
    overshoot = [adaptation.update(command, 1.8 * command) for _ in range(60)]
    assert overshoot[-1] < 1.0  # a robot that moves more than asked: push less


def _inputs(executed: npt.NDArray[np.float64], position: float, phase: int = 0) -> DecisionInputs:
    return DecisionInputs(
        intent_twist=np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0]),
        executed=executed,
        position_m=np.array([position, 0.0, 0.0]),
        waypoint_m=np.array([0.3, 0.0, 0.0]),
        phase=phase,
        tolerance_m=0.01,
    )


def _decisions(executed_while_on: str) -> list[bool]:
    """The same task states; only what the robot executed while the person pushed differs
    (HG-DAgger: exactly the person's command; blended: half of it plus the policy's drift)."""
    decision = InterventionDecision(DecisionParams(), RATE_HZ)
    drift = np.array([0.0, 0.8, 0.0, 0.0, 0.0, 0.0])
    command = np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0])
    out = []
    for tick in range(200):
        position = min(0.3, 0.002 * max(0, tick - 20))  # the state: the same in both runs
        if decision.intervening:
            executed = command if executed_while_on == "gated" else 0.5 * command + 0.5 * drift
        else:
            executed = drift
        out.append(decision.update(_inputs(executed, position)))
    return out


def test_the_release_rule_is_the_same_whatever_was_executed() -> None:
    gated, blended = _decisions("gated"), _decisions("blended")
    assert any(gated) and not all(gated[gated.index(True) :])  # it intervened and let go
    assert gated == blended


def test_the_old_operator_lets_go_sooner_when_the_executed_action_is_its_command() -> None:
    """The asymmetry v2 removes: v1 compares its plan with the executed action."""

    class Plan:
        def act(self) -> npt.NDArray[np.float64]:
            return np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])

    releases = {}
    for kind in ("gated", "blended"):
        old = SimulatedOperator(Plan(), OperatorProfile(noise_std=0.0), RATE_HZ)
        drift = np.array([0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0])
        executed = drift
        released = None
        for tick in range(300):
            command = old.step(executed)
            if old.intervening:
                twist = np.array([*command.twist, 0.0])
                executed = twist if kind == "gated" else 0.5 * twist + 0.5 * drift
            else:
                if old.n_interventions and released is None:
                    released = tick
                executed = drift
        releases[kind] = released
    assert releases["gated"] is not None and releases["gated"] != releases["blended"]


def _closed_loop(
    mode: str, person_index: int = 0, seed: int = 0, ticks: int = 240
) -> tuple[list[tuple[float, ...]], SimulatedPerson]:
    adapter = FakeAdapter(FakeConfig(start_noise_m=0.1, seed=seed))
    adapter.connect()
    adapter.reset(seed=seed)
    person = sample_person("expert", person_index)
    operator = SimulatedPerson(FakeReachIntent(adapter, person.intent), person, RATE_HZ, seed)
    policy = WanderingPolicy(adapter, seed)
    config = ArbitrationConfig()
    state = ArbitrationState.initial(config.groups)
    executed = np.zeros(7)
    twists = []
    for _ in range(ticks):
        command = operator.step(executed)
        twists.append(command.twist)
        result = arbitrate(
            operator.human_action(command), policy.act(), 0.9, state, mode_from_name(mode), config,
            command.gripper_active,
        )  # fmt: skip
        state = result.state
        executed = adapter.command(result.blended).action
    return twists, operator


def test_a_person_is_deterministic_for_a_seed_and_varies_with_it() -> None:
    first, op = _closed_loop("blendagger", seed=1)
    again, _ = _closed_loop("blendagger", seed=1)
    other, _ = _closed_loop("blendagger", seed=2)
    assert op.n_interventions > 0
    assert first == again
    assert first != other


def test_the_population_is_seeded_and_varied() -> None:
    experts = population("expert", 8)
    assert len({p.participant_id for p in experts}) == 8
    assert population("expert", 8) == experts
    assert population("expert", 8, seed=1) != experts
    for trait in ("preferred_deflection", "reaction_delay_s", "noise_coefficient"):
        values = [getattr(p.motor, trait) for p in experts]
        assert np.std(values) > 0
    novices = population("novice", 8)
    assert np.mean([p.motor.reaction_delay_s for p in novices]) > np.mean(
        [p.motor.reaction_delay_s for p in experts]
    )
    assert {p.group for p in novices} == {"novice"}
    assert len({p.intent.gain_per_m for p in experts}) == 8  # each person plans with their own gains
    with pytest.raises(ValueError, match="valid: expert, novice"):
        sample_person("pilot", 0)


def test_the_experiment_config_offers_v2_and_old_configs_still_read() -> None:
    config = replace(profile("smoke"), operator_model="population", operator_preset="novice")
    assert ExperimentConfig.from_json(config.to_json()) == config
    assert "operator_model" not in profile("smoke").to_json()  # old experiments resume unchanged
    with pytest.raises(ExperimentConfigError, match="operator_model"):
        replace(profile("smoke"), operator_model="v3")


def test_population_episodes_meet_the_same_people_and_keep_the_input_sequence() -> None:
    adapter = FakeAdapter(FakeConfig())
    adapter.connect()
    adapter.reset(seed=0)
    choice = OperatorChoice("population", "expert", None, adapter, RATE_HZ)
    first = choice.for_episode(0, 100)
    for _ in range(5):
        first.step(np.zeros(7))
    second = choice.for_episode(1, 101)
    assert second.seq == first.seq == 5
    assert choice.metadata(first) == {"participant": "expert-0-0"}
    assert choice.for_episode(4, 104).person == first.person  # POPULATION_SIZE people, cycled
    with pytest.raises(ValueError, match="valid: expert, novice"):
        OperatorChoice("population", "pilot", None, adapter, RATE_HZ)


def test_the_scripted_operator_stays_the_default_and_one_object_across_episodes() -> None:
    from robot_adapters.reference_policies import FakeReachExpert

    adapter = FakeAdapter(FakeConfig())
    adapter.connect()
    adapter.reset(seed=0)
    assert profile("smoke").operator_model == "scripted"
    choice = OperatorChoice("scripted", "novice", FakeReachExpert(adapter), adapter, RATE_HZ)
    first = choice.for_episode(0, 100)
    assert isinstance(first, SimulatedOperator) and choice.for_episode(1, 101) is first
    assert first.profile.reaction_delay_s == 0.6  # the old novice preset
    assert choice.metadata(first) == {}


def test_a_gripper_doing_the_opposite_of_the_persons_wish_makes_them_step_in() -> None:
    """Nothing to move but the fingers (letting go of the can inside the cupboard): a robot still
    holding on is divergence; a gripper command on the wished side, or undecided, is not."""

    def first_onset(intent_gripper: float, executed_gripper: float) -> int | None:
        decision = InterventionDecision(DecisionParams(), RATE_HZ)
        for tick in range(60):
            still = DecisionInputs(np.zeros(6), np.zeros(6), np.zeros(3), np.zeros(3), 0, 0.01,
                                   intent_gripper, executed_gripper)  # fmt: skip
            if decision.update(still):
                return tick
        return None

    onset = first_onset(-1.0, 1.0)  # wants it open, the robot keeps it closed
    assert onset is not None and onset >= round(DecisionParams().decision_time_s * RATE_HZ)
    assert first_onset(1.0, -0.9) is not None
    assert first_onset(-1.0, -1.0) is None and first_onset(1.0, 0.9) is None
    assert first_onset(-1.0, 0.3) is None  # not clearly opposite


def test_a_plan_in_stages_is_handed_back_after_a_stage_not_at_every_step() -> None:
    """A person whose plan groups its steps into stages lets go after a stage: reaching a
    via-point (the step advances) does not end the intervention. Without stages, it does."""
    from robot_adapters.operator_model import Intent

    class ViaPoints:
        """Four steps along x (a via-point every 5 cm); stage 0 ends at the last, 20 cm."""

        name = "via-points"

        def __init__(self, staged: bool) -> None:
            self.staged, self.x = staged, 0.0

        def reset(self) -> None:
            self.x = 0.0

        def plan(self) -> Intent:
            step = min(int(self.x / 0.05), 3)
            twist = np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0])
            waypoint = np.array([0.05 * (step + 1), 0.0, 0.0])
            goal = np.array([0.2, 0.0, 0.0]) if self.staged else None
            stage = (0 if self.x < 0.2 else 1) if self.staged else None
            return Intent(twist, -1.0, np.array([self.x, 0.0, 0.0]), waypoint, step, 0.01, stage, goal)

    def hand_at_release(staged: bool) -> list[float]:
        plan = ViaPoints(staged)
        operator = SimulatedPerson(plan, sample_person("expert", 0), RATE_HZ, seed=0)
        drift = np.array([0.0, 0.8, 0.0, 0.0, 0.0, 0.0, -1.0])
        executed, released, was = drift, [], False
        for _ in range(600):
            command = operator.step(executed)
            if operator.intervening:
                plan.x = min(plan.x + 0.002, 0.25)  # the person's push moves the hand along x
                executed = np.array([*command.twist, -1.0])
            else:
                executed = drift  # the policy drifts sideways and makes no progress
            if was and not operator.intervening:
                released.append(plan.x)
            was = operator.intervening
        return released

    unstaged, staged = hand_at_release(False), hand_at_release(True)
    assert unstaged and unstaged[0] < 0.1, unstaged  # handed back at the first or second via-point
    # With stages: once most of the stage was done (the release fraction of its distance left).
    release_fraction = DecisionParams().release_fraction
    assert staged and staged[0] >= 0.2 * (1 - release_fraction) - 0.01, staged
