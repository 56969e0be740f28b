"""Rendered camera demonstrations and a briefly trained ``cpu-visual`` checkpoint, made through
the commands a lab runs (``blendagger demos``, ``blendagger train``), for the visual tests."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Final

CAMERAS: Final = ("agentview", "robot0_eye_in_hand")
IMAGE_PX: Final = 84  # cpu-visual crops 76x76
IMAGE_KEYS: Final = tuple(f"{camera}_image" for camera in CAMERAS)
TRAIN_STEPS: Final = 6


def record_visual_demos(out: Path, episodes: int = 2) -> Path:
    """``blendagger demos --task lift --cameras agentview robot0_eye_in_hand`` at 84x84."""
    from robot_adapters.cli import demos_main

    os.environ.setdefault("MUJOCO_GL", "egl")
    size = str(IMAGE_PX)
    argv = ["--episodes", str(episodes), "--out", str(out), "--task", "lift", "--cameras", *CAMERAS]
    argv += ["--camera-height-px", size, "--camera-width-px", size]
    if demos_main(argv) != 0:
        raise RuntimeError("blendagger demos failed")
    return out


def train_visual(demos: Path, out: Path, steps: int = TRAIN_STEPS) -> Path:
    """``blendagger train --preset cpu-visual`` for a handful of steps."""
    from policy_worker.cli import train_main

    argv = ["--preset", "cpu-visual", "--data-dirs", str(demos), "--output-dir", str(out)]
    argv += ["--num-steps", str(steps), "--batch-size", "8", "--torch-threads", "1", "--no-progress"]
    if train_main(argv) != 0:
        raise RuntimeError("blendagger train failed")
    return out
