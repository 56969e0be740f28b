"""Shared fixtures: synthetic demos and small trained checkpoints (built once per session)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.policy_worker.synthetic import write_demos
from tests.policy_worker.visual import record_visual_demos, train_visual

LEARNING_STEPS = 1200


@pytest.fixture(scope="package", autouse=True)
def one_torch_thread() -> Iterator[None]:
    """One torch thread: on a shared 2-core machine two threads make every op wait for both."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_demos(tmp_path_factory.mktemp("demos"), 20)


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory, demo_dir: Path):  # type: ignore[no-untyped-def]
    """The cpu-small policy trained on 20 demos of the reaching task."""
    from policy_worker.training import base_config, run_training

    out = tmp_path_factory.mktemp("trained") / "ckpt"
    config = base_config(
        "cpu-small", (demo_dir,), out, num_steps=LEARNING_STEPS, progress=False, torch_threads=1
    )
    return run_training(config)


def _quick(tmp_path_factory: pytest.TempPathFactory, demo_dir: Path, seed: int) -> Path:
    from policy_worker.training import base_config, train_policy

    out = tmp_path_factory.mktemp(f"quick{seed}") / "ckpt"
    config = base_config(
        "cpu-small", (demo_dir,), out, num_steps=20, seed=seed, progress=False, torch_threads=1
    )
    return train_policy(config)


@pytest.fixture(scope="session")
def quick_checkpoints(tmp_path_factory: pytest.TempPathFactory, demo_dir: Path) -> tuple[Path, Path]:
    """Two different briefly trained checkpoints (for the worker and hot reload)."""
    return _quick(tmp_path_factory, demo_dir, 1), _quick(tmp_path_factory, demo_dir, 2)


@pytest.fixture(scope="session")
def visual_demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two Lift demonstrations with two rendered 84x84 cameras (``blendagger demos --cameras``)."""
    return record_visual_demos(tmp_path_factory.mktemp("visual-demos"))


@pytest.fixture(scope="session")
def visual_checkpoint(tmp_path_factory: pytest.TempPathFactory, visual_demo_dir: Path) -> Path:
    """``cpu-visual`` trained for a handful of steps on ``visual_demo_dir``."""
    return train_visual(visual_demo_dir, tmp_path_factory.mktemp("visual") / "ckpt")
