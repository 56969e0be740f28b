"""Experiment configuration: profiles, validation, seed plan."""

from __future__ import annotations

import json

import pytest

from server.experiment.config import (
    ExperimentConfig,
    ExperimentConfigError,
    SeedPlan,
    load_config,
    method_from_name,
    profile,
)


def test_profiles_have_the_papers_sizes():
    paper = profile("paper", "lift")
    assert (paper.n_demos, paper.rounds, paper.episodes_per_round, paper.eval_rollouts) == (50, 5, 10, 100)
    assert paper.training_seeds == (0, 1, 2)
    smoke = profile("smoke")
    assert smoke.rounds == 1 and smoke.episodes_per_round <= 2
    with pytest.raises(ExperimentConfigError, match="smoke, cpu, cpu-visual, paper"):
        profile("huge")


def test_the_paper_profile_trains_paper_sim_on_its_cameras():
    paper = profile("paper", "lift")
    assert paper.policy_preset == "paper-sim"
    assert paper.cameras == ("agentview", "birdview", "robot0_eye_in_hand")  # 2 external / 1 wrist
    assert paper.camera_size_px == 128
    visual = profile("cpu-visual", "lift")
    assert visual.policy_preset == "cpu-visual" and visual.cameras == ("agentview", "robot0_eye_in_hand")
    assert (visual.rounds, visual.n_demos) == (profile("cpu").rounds, profile("cpu").n_demos)
    assert profile("cpu").cameras == () and profile("cpu").policy_preset == "cpu-small"  # low-dim


def test_cameras_must_match_the_policy_preset():
    from dataclasses import replace

    cpu = profile("cpu")
    with pytest.raises(ExperimentConfigError, match="reads camera images"):
        replace(cpu, policy_preset="paper-sim")
    with pytest.raises(ExperimentConfigError, match="low-dim"):
        replace(cpu, cameras=("agentview",))
    with pytest.raises(ExperimentConfigError, match="valid: paper-sim, paper-real, cpu-small, cpu-visual"):
        replace(cpu, policy_preset="huge")
    with pytest.raises(ExperimentConfigError, match="crops 116x116"):
        replace(profile("paper"), camera_size_px=84)
    with pytest.raises(ExperimentConfigError, match="distinct"):
        replace(profile("cpu-visual"), cameras=("agentview", "agentview"))


def test_a_low_dim_config_is_stored_as_before_cameras_existed():
    """Folders of experiments run before the camera fields existed resume (same config.json)."""
    stored = profile("cpu").to_json()
    assert "cameras" not in stored and "camera_size_px" not in stored
    assert ExperimentConfig.from_json(stored) == profile("cpu")
    visual = profile("paper", "door")
    assert ExperimentConfig.from_json(json.loads(json.dumps(visual.to_json()))) == visual


def test_methods_and_validation():
    assert method_from_name("human_action_targets").training_target == "human"
    assert method_from_name("hg_dagger").mode == "hg_dagger"
    with pytest.raises(ExperimentConfigError, match="blendagger"):
        method_from_name("no_such_mode")
    with pytest.raises(ExperimentConfigError):
        profile("smoke", methods=("blendagger", "blendagger"))


def test_config_json_round_trip_and_overrides(tmp_path):
    config = profile("cpu", "door", ("blendagger", "hg_dagger", "human_action_targets"))
    assert ExperimentConfig.from_json(json.loads(json.dumps(config.to_json()))) == config
    path = tmp_path / "exp.toml"
    path.write_text('profile = "smoke"\ntask = "door"\nrounds = 2\nmethods = ["blendagger", "fixed_alpha"]\n')
    loaded = load_config(path)
    assert loaded.task == "door" and loaded.rounds == 2
    assert [m.name for m in loaded.methods] == ["blendagger", "fixed_alpha"]
    path.write_text('profile = "smoke"\nnonsense = 1\n')
    with pytest.raises(ExperimentConfigError):
        load_config(path)


def test_seed_ranges_are_disjoint():
    plan = SeedPlan()
    demos = set(plan.demo_seeds(50))
    collection = {s for r in range(1, 6) for s in plan.collection_seeds(r, 10)}
    evaluation = set(plan.evaluation_seeds(100))
    assert not demos & collection and not demos & evaluation and not collection & evaluation
    assert plan.collection_seeds(1, 3) == plan.collection_seeds(1, 3)  # same starts for every method


def config_from_args(*argv: str):
    from server.cli.experiment import parse_experiment

    return parse_experiment(["--out", "unused", *argv]).experiment


def test_cli_methods_override_a_config_file_only_when_given(tmp_path):
    from server.experiment.config import ABLATION_METHODS

    path = tmp_path / "config.json"
    path.write_text(json.dumps(profile("cpu", "door", ("hg_dagger",)).to_json()))
    from_file = config_from_args("--config", str(path))
    assert [m.name for m in from_file.methods] == ["hg_dagger"]
    added = config_from_args("--config", str(path), "--methods", "hg_dagger,ablations")
    assert [m.name for m in added.methods] == ["hg_dagger", *ABLATION_METHODS]
    assert added.task == "door" and added.rounds == 3
    default = config_from_args("--profile", "cpu", "--task", "lift")
    assert [m.name for m in default.methods] == ["blendagger", "hg_dagger"]


def test_resume_may_add_lineages_but_nothing_else(tmp_path):
    from dataclasses import replace

    from server.experiment.runner import ExperimentError, ExperimentRunner

    stored = profile("smoke", "lift", ("blendagger", "hg_dagger"))
    config_path = tmp_path / "config.json"
    ExperimentRunner(stored, tmp_path)._check_config(config_path)
    assert json.loads(config_path.read_text()) == stored.to_json()

    messages: list[str] = []
    more = profile("smoke", "lift", ("blendagger", "hg_dagger", "without_uncertainty"))
    ExperimentRunner(more, tmp_path, progress=messages.append)._check_config(config_path)
    assert any("adding lineages" in m and "without_uncertainty" in m for m in messages)
    assert json.loads(config_path.read_text()) == more.to_json()

    for changed in (
        replace(more, rounds=more.rounds + 1),  # another field
        profile("smoke", "lift", ("blendagger",)),  # dropping a stored lineage
        replace(more, methods=(replace(more.methods[0], training_target="human"), *more.methods[1:])),
    ):
        with pytest.raises(ExperimentError, match="another experiment's config"):
            ExperimentRunner(changed, tmp_path)._check_config(config_path)
    assert json.loads(config_path.read_text()) == more.to_json()
