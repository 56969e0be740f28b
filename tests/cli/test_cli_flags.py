"""Flags over configs: precedence dataclass default < preset / recipe / profile / file < flag."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from policy_worker.cli import parse_train
from policy_worker.config import PRESETS, TrainConfig
from server.cli.experiment import AnalyzeCommand, parse_experiment
from server.cli.main import main
from server.experiment.config import profile


def test_train_defaults_are_the_presets_and_flags_override_them() -> None:
    base = ["--data-dirs", "d1", "d2", "--output-dir", "out"]
    small = parse_train(base)
    assert small.data_dirs == (Path("d1"), Path("d2")) and small.preset == "cpu-small"
    assert small.model == PRESETS["cpu-small"].model and small.num_steps == TrainConfig.num_steps
    paper = parse_train([*base, "--preset", "paper-sim"])
    assert (paper.optimizer, paper.lr, paper.batch_size) == ("adam", 1e-4, 128)
    assert paper.model == PRESETS["paper-sim"].model
    flagged = parse_train([*base, "--preset", "paper-sim", "--lr", "0.003", "--model.horizon", "32"])
    assert flagged.lr == 0.003 and flagged.model.horizon == 32 and flagged.optimizer == "adam"
    assert parse_train([*base, "--knn.k", "4", "--no-progress"]).knn.k == 4


def test_fine_tune_defaults_are_the_base_presets_recipe(tmp_path: Path) -> None:
    base = tmp_path / "base"
    base.mkdir()
    (base / "config.json").write_text(json.dumps({"info": {"preset": "paper-real"}}))
    argv = ["--data-dirs", "d", "--output-dir", "o", "--base-checkpoint", str(base)]
    recipe = parse_train(argv)
    chosen = PRESETS["paper-real"]
    assert (recipe.batch_size, recipe.epochs, recipe.lr) == (
        chosen.finetune_batch_size,
        chosen.finetune_epochs,
        chosen.finetune_lr,
    )
    assert recipe.iwr and recipe.optimizer == "adamw" and recipe.base_checkpoint == base
    steps = parse_train([*argv, "--num-steps", "3", "--no-iwr"])
    assert steps.num_steps == 3 and steps.epochs is None and not steps.iwr  # steps, not epochs


def test_train_refuses_before_importing_torch(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--output-dir", "o"]) == 2  # --data-dirs is required
    assert main(["train", "--data-dirs", "d", "--output-dir", "o", "--preset", "huge"]) == 2
    assert "unknown preset 'huge'; valid:" in capsys.readouterr().err
    assert main(["train", "--data-dirs", "d", "--output-dir", "o", "--optimizer", "sgd"]) == 2


def test_experiment_profile_then_file_then_flags(tmp_path: Path) -> None:
    cpu = parse_experiment(["--out", "x", "--profile", "cpu", "--rounds", "7"]).experiment
    assert cpu.rounds == 7 and cpu.eval_rollouts == profile("cpu").eval_rollouts and cpu.profile == "cpu"
    path = tmp_path / "exp.toml"
    path.write_text('profile = "smoke"\ntask = "door"\neval_rollouts = 5\n')
    from_file = parse_experiment(["--out", "x", "--config", str(path), "--training-seeds", "3", "4"])
    assert (from_file.experiment.task, from_file.experiment.eval_rollouts) == ("door", 5)
    assert from_file.experiment.training_seeds == (3, 4)
    assert parse_experiment(["--out", "x", "--config", str(path), "--task", "lift"]).experiment.task == "lift"


def test_experiment_and_analyze_flags_exit_2_on_bad_values(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "--out", "x", "--rounds", "0"]) == 2
    assert main(["experiment", "--out", "x", "--methods", "no_such_mode"]) == 2
    assert "unknown mode 'no_such_mode'" in capsys.readouterr().err
    assert main(["analyze", "--episodes", "e", "--out", "r", "--state.neighbours", "0"]) == 2


def test_analyze_flags_fill_the_metrics_config() -> None:
    from server.cli.dataclass_cli import parse

    argv = ["--episodes", "e", "--out", "r", "--training", "a", "--training", "b", "--joint-key", "q"]
    command = parse(AnalyzeCommand, [*argv, "--state.neighbours", "3"], "analyze")
    assert command.training == (Path("a"), Path("b")) and command.metrics.joint_key == "q"
    assert command.metrics.state.neighbours == 3 and command.block == "task"
