"""A small synthetic reaching task with a known expert, recorded in the server's episode format."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_writer import EpisodeWriter

GROUPS = ("xy", "z", "rpy")
STEP_M = 0.015  # position change per unit action per tick (m)


def expert_action(pos: npt.NDArray[Any], goal: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """(3,), (3,) -> (7,): move towards the goal; the gripper closes over the last 50 cm."""
    action = np.zeros(7)
    action[:3] = np.clip((goal - pos) * 4.0, -1.0, 1.0)
    action[6] = np.clip(1.0 - 4.0 * np.linalg.norm(goal - pos), -1.0, 1.0)
    return action


def expert_chunk(pos: npt.NDArray[Any], goal: npt.NDArray[Any], horizon: int = 16) -> npt.NDArray[Any]:
    """The expert's next ``horizon`` actions from ``pos``: (horizon, 7)."""
    out = []
    p = pos.copy()
    for _ in range(horizon):
        a = expert_action(p, goal)
        out.append(a)
        p = p + STEP_M * a[:3]
    return np.array(out)


def write_episode(
    directory: Path,
    name: str,
    source: EpisodeSource,
    seed: int,
    n_ticks: int = 50,
    intervene: tuple[int, int] | None = None,
    image_hw: int | None = None,
) -> Path:
    """One episode from a random start to a random goal; ``intervene`` = (first, last) tick."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.3, 0.3, 3)
    goal = rng.uniform(-0.3, 0.3, 3)
    shapes: dict[str, tuple[int, ...]] = {"robot0_eef_pos": (3,), "object-state": (3,)}
    if image_hw is not None:
        shapes["agentview_image"] = (image_hw, image_hw, 3)
    header = EpisodeHeader(
        episode_id=name,
        source=source,
        task="reach",
        mode="blendagger",
        action_dim=7,
        group_names=GROUPS,
        observation_shapes=shapes,
        control_rate_hz=30.0,
        seed=seed,
    )
    path = directory / f"{name}.episode"
    writer = EpisodeWriter(path, header)
    for t in range(n_ticks):
        action = expert_action(pos, goal)
        inter = intervene is not None and intervene[0] <= t <= intervene[1]
        obs: dict[str, npt.NDArray[Any]] = {"robot0_eef_pos": pos.copy(), "object-state": goal.copy()}
        if image_hw is not None:
            obs["agentview_image"] = rng.integers(0, 255, (image_hw, image_hw, 3), dtype=np.uint8)
        writer.append(
            TickRecord(
                tick=t,
                t_monotonic_s=t / 30.0,
                t_wall_s=t / 30.0,
                observation=obs,
                human_action=action if inter else np.zeros(7),
                human_present=inter,
                policy_action=action,
                policy_available=True,
                blended_action=action,
                executed_action=action,
                training_target=action,
                similarity=np.ones(3),
                magnitude=np.zeros(3),
                alpha_target=np.ones(3),
                alpha=np.ones(3),
                intervening=np.array([inter, False, False]),
                confidence=1.0,
            )
        )
        pos = pos + STEP_M * action[:3]
    writer.close(EpisodeFooter(n_ticks=n_ticks, ended_unix_s=0.0, reason="success", success=True))
    return path


def write_demos(directory: Path, n: int, seed: int = 0, **kwargs: object) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        write_episode(directory, f"demo-{i:03d}", EpisodeSource.DEMO, seed * 1000 + i, **kwargs)  # type: ignore[arg-type]
    return directory
