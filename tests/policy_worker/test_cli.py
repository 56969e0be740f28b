"""``blendagger train`` end to end, and the torch-free import surface."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from policy_worker.checkpoint import read_checkpoint_config
from server.cli.main import main
from server.core.episode_format import EpisodeSource
from tests.policy_worker.synthetic import write_episode


def test_package_and_client_import_without_torch() -> None:
    code = (
        "import sys, policy_worker, policy_worker.client, policy_worker.cli, policy_worker.dataset, "
        "policy_worker.knn; assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_train_then_fine_tune_from_the_cli(tmp_path: Path) -> None:
    demos, round1 = tmp_path / "demos", tmp_path / "round1"
    for i in range(2):
        write_episode(demos, f"demo-{i}", EpisodeSource.DEMO, i, n_ticks=20)
        write_episode(round1, f"coll-{i}", EpisodeSource.COLLECTION, 5 + i, 20, (3, 9))
    common = ["--num-steps", "3", "--batch-size", "8", "--no-progress"]
    assert main(["train", "--data-dirs", str(demos), "--output-dir", str(tmp_path / "base"), *common]) == 0
    args = ["train", "--data-dirs", str(demos), str(round1), "--output-dir", str(tmp_path / "ft")]
    assert main([*args, "--base-checkpoint", str(tmp_path / "base"), "--dr-setting", "real", *common]) == 0
    info = read_checkpoint_config(tmp_path / "ft")["info"]
    assert info["iwr"] is True and info["dr_setting"] == "real"
    assert info["d_i"] == 2 * 7 and info["d_r"] == 2 * 20  # real setting: D_R = demos only
    assert info["base_checkpoint_id"] == read_checkpoint_config(tmp_path / "base")["checkpoint_id"]


def test_worker_niceness_is_bounded_and_up_lowers_the_co_located_worker(tmp_path: Path) -> None:
    import pytest

    from policy_worker.worker_command import parse_worker
    from server.cli.commands import WORKER_NICENESS, start_worker

    assert parse_worker(["--checkpoint", "c"]).nice == 0
    assert parse_worker(["--checkpoint", "c", "--nice", "5"]).nice == 5
    with pytest.raises(SystemExit):
        parse_worker(["--checkpoint", "c", "--nice", "20"])
    assert 0 < WORKER_NICENESS < 20
    worker = start_worker(tmp_path / "no-checkpoint", 1, None, tmp_path)  # fails to load, exits
    assert worker.wait(timeout=120) != 0
    assert list(worker.args)[-2:] == ["--nice", str(WORKER_NICENESS)]
