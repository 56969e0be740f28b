"""Small synthetic episodes for the analysis tests, written with the real ``EpisodeWriter``.

A collection episode runs the real arbitration (``server.core.arbitration.arbitrate``) tick by tick:
a scripted policy pushes +x, an operator pushes +y during given tick spans, and the joint angles
integrate the executed action through a fixed linear map, so everything the analysis reads is
what the server would have recorded.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.core.arbitration import ArbitrationConfig, ArbitrationState, arbitrate, mode_from_name
from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
from server.core.episode_writer import EpisodeWriter

Array = npt.NDArray[Any]

RATE_HZ = 30.0
GROUPS = ("xy", "z", "rot")
JOINT_MAP = np.random.default_rng(7).uniform(-0.5, 0.5, size=(7, 6))  # (7 joints, 6 arm dims)


def header(
    episode_id: str,
    source: EpisodeSource,
    mode: str = "blendagger",
    task: str = "lift",
    seed: int | None = None,
    metadata: dict[str, Any] | None = None,
) -> EpisodeHeader:
    return EpisodeHeader(
        episode_id=episode_id,
        source=source,
        task=task,
        mode=mode,
        action_dim=7,
        group_names=GROUPS,
        observation_shapes={"robot0_joint_pos": (7,), "camera": (4, 4, 3)},
        control_rate_hz=RATE_HZ,
        seed=seed,
        metadata=metadata or {},
    )


def write_columns(path: Path, head: EpisodeHeader, columns: dict[str, Array], footer: EpisodeFooter) -> Path:
    """Write an episode whose per-tick values come from (T, ...) arrays; missing ones are zeros."""
    n = columns["joints"].shape[0]
    zeros7, zeros3 = np.zeros(7), np.zeros(3)
    writer = EpisodeWriter(path / f"{head.episode_id}.episode", head)
    for t in range(n):

        def col(name: str, default: Any, t: int = t) -> Any:
            return columns[name][t] if name in columns else default

        writer.append(
            TickRecord(
                tick=t,
                t_monotonic_s=t / RATE_HZ,
                t_wall_s=1000.0 + t / RATE_HZ,
                observation={"robot0_joint_pos": columns["joints"][t], "camera": np.zeros((4, 4, 3))},
                human_action=col("human", zeros7),
                human_present=bool(col("intervening", np.zeros(3, bool)).any()),
                policy_action=col("policy", zeros7),
                policy_available=True,
                blended_action=col("executed", zeros7),
                executed_action=col("executed", zeros7),
                training_target=col("executed", zeros7),
                similarity=np.ones(3),
                magnitude=col("magnitude", zeros3),
                alpha_target=col("alpha", np.ones(3)),
                alpha=col("alpha", np.ones(3)),
                intervening=col("intervening", np.zeros(3, bool)),
                confidence=0.5,
            )
        )
    writer.close(footer)
    return writer.path


def arbitrated_columns(
    n_ticks: int,
    spans: Sequence[tuple[int, int]],
    mode: str,
    start: Array | None = None,
    confidence: float = 0.9,
) -> dict[str, Array]:
    """Run the real arbitration: the policy pushes +x, the operator +y inside ``spans``."""
    config = ArbitrationConfig()
    arbitration_mode = mode_from_name(mode)
    state = ArbitrationState.initial(config.groups)
    joints = np.zeros(7) if start is None else start.copy()
    out: dict[str, list[Array]] = {
        k: [] for k in ("human", "policy", "executed", "alpha", "intervening", "magnitude", "joints")
    }
    for t in range(n_ticks):
        policy = np.array([0.6, 0.0, 0.1, 0.0, 0.0, 0.0, -1.0])
        human_on = any(a <= t < b for a, b in spans)
        human = np.array([0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0]) if human_on else None
        result = arbitrate(human, policy, confidence, state, arbitration_mode, config)
        state = result.state
        out["human"].append(np.zeros(7) if human is None else human)
        out["policy"].append(policy)
        out["executed"].append(result.blended)
        out["alpha"].append(result.alpha)
        out["intervening"].append(result.intervening)
        out["magnitude"].append(result.magnitude)
        out["joints"].append(joints.copy())
        joints = joints + JOINT_MAP @ result.blended[:6] / RATE_HZ
    return {k: np.asarray(v) for k, v in out.items()}


def demo_columns(n_ticks: int, start: Array | None = None) -> dict[str, Array]:
    """A demonstration that moves +x then +y (what the operator's corrections aim for)."""
    joints = np.zeros(7) if start is None else start.copy()
    rows, actions = [], []
    for t in range(n_ticks):
        action = (
            np.array([0.6, 0.0, 0.1, 0, 0, 0, -1.0])
            if t < n_ticks // 2
            else np.array([0.0, 0.8, 0, 0, 0, 0, 0])
        )
        rows.append(joints.copy())
        actions.append(action)
        joints = joints + JOINT_MAP @ action[:6] / RATE_HZ
    return {"joints": np.asarray(rows), "executed": np.asarray(actions), "human": np.asarray(actions)}
