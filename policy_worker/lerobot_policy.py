"""A LeRobot policy served by ``blendagger worker --policy-format lerobot``: ``Policy`` over a folder
written by LeRobot's ``save_pretrained`` (``config.json``, ``model.safetensors``) and its processor
pipelines (``policy_preprocessor.json``, ``policy_postprocessor.json``: normalisation with the
training dataset's statistics), loaded with LeRobot's own ``from_pretrained``.

Observation keys: the policy's input features (``observation.state``,
``observation.environment_state``, ``observation.images.<camera>``) are mapped to the station's
observation keys by the dimension names of the LeRobot dataset it was trained on
(``key[i]``, as ``blendagger export-lerobot`` writes them; ``--lerobot-dataset``); cameras are the
``<camera>_image`` keys. A request's history (T, *shape) is padded or cut to the policy's
``n_obs_steps`` as the project's own policy does, each step normalised by LeRobot's preprocessor,
and the chunk is LeRobot's ``generate_actions`` (its ``n_action_steps`` actions from the newest
observation), unnormalised by LeRobot's postprocessor and clipped to [-1, 1]. Diffusion policies
only (the chunk call is ``DiffusionModel.generate_actions``).

Confidence: LeRobot's policies expose no embedding, so C = 1 - u_hat comes from the project's
kNN over the policy's own observation vectors (``policy_worker.observation_confidence``), loaded
from ``<policy folder>/observation_knn`` when it exists. Without it C = 1, logged as a warning and
returned by :meth:`LeRobotPolicy.warning`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from policy_worker.errors import ConfigError, ObservationError
from policy_worker.lerobot_runtime import import_lerobot, split_state_names
from policy_worker.observation_confidence import ObservationConfidence, beside
from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

Array = npt.NDArray[Any]
log = logging.getLogger(__name__)
IMAGES_PREFIX: Final = "observation.images."
SUPPORTED_TYPES: Final = ("diffusion",)
FIXED_CONFIDENCE_WARNING: Final = (
    "confidence fixed at C = 1: the LeRobot policy exposes no embedding and its folder has no "
    "observation_knn (ObservationConfidence), so the arbitration sees a policy that is always confident"
)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


class LeRobotPolicy(Policy):
    """Chunks from a LeRobot diffusion policy (see the module docstring). Thread-safe (one lock)."""

    def __init__(
        self,
        policy: Any,
        preprocessor: Any,
        postprocessor: Any,
        vectors: dict[str, tuple[tuple[str, int], ...]],
        cameras: dict[str, str],
        confidence: ObservationConfidence | None,
        checkpoint_id: str,
        seed: int = 0,
    ) -> None:
        config = policy.config
        self._policy, self._pre, self._post = policy, preprocessor, postprocessor
        self._vectors, self._cameras = vectors, cameras
        self._confidence = confidence
        self._lock = threading.Lock()
        self._seed = seed
        shapes: dict[str, tuple[int, ...]] = {k: (n,) for parts in vectors.values() for k, n in parts}
        for name, key in cameras.items():
            c, h, w = config.input_features[name].shape
            shapes[key] = (int(h), int(w), int(c))
        self._spec = PolicySpec(
            action_dim=int(config.output_features["action"].shape[0]),
            horizon=int(config.n_action_steps),
            n_action_steps=int(config.n_action_steps),
            obs_history=int(config.n_obs_steps),
            observation_shapes=shapes,
            name=f"lerobot-{config.type}",
            checkpoint_id=checkpoint_id,
        )
        if confidence is None:
            log.warning(FIXED_CONFIDENCE_WARNING)

    @classmethod
    def load(cls, folder: Path, dataset_root: Path, device: str = "cpu") -> LeRobotPolicy:
        """The policy in ``folder``; observation names from the LeRobot dataset at ``dataset_root``."""
        import_lerobot()
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        folder = Path(folder)
        if not (folder / "config.json").is_file():
            raise ConfigError(
                f"{folder} is not a LeRobot policy folder (no config.json from save_pretrained)"
            )
        config = PreTrainedConfig.from_pretrained(folder)
        if config.type not in SUPPORTED_TYPES:
            raise ConfigError(f"LeRobot policy type {config.type!r}; valid: {', '.join(SUPPORTED_TYPES)}")
        config.device = device
        torch.manual_seed(0)
        policy = get_policy_class(config.type).from_pretrained(folder, config=config)
        policy.eval()
        overrides = {"device_processor": {"device": device}}
        pre, post = make_pre_post_processors(config, str(folder), preprocessor_overrides=overrides)
        features = LeRobotDatasetMetadata("blendagger/policy-dataset", root=dataset_root).features
        vectors: dict[str, tuple[tuple[str, int], ...]] = {}
        cameras: dict[str, str] = {}
        for name, feature in config.input_features.items():
            if name.startswith(IMAGES_PREFIX):
                cameras[name] = f"{name.removeprefix(IMAGES_PREFIX)}_image"
                continue
            parts = split_state_names(features.get(name, {}).get("names"))
            if not parts or sum(n for _, n in parts) != feature.shape[0]:
                raise ConfigError(
                    f"{dataset_root}: feature {name!r} has no key[i] dimension names (blendagger "
                    "export-lerobot writes them): cannot map it to station observation keys"
                )
            vectors[name] = tuple(parts)
        knn_dir = beside(folder)
        confidence = ObservationConfidence.load(knn_dir) if knn_dir.is_dir() else None
        return cls(policy, pre, post, vectors, cameras, confidence, f"lerobot:{folder.name}")

    @property
    def spec(self) -> PolicySpec:
        return self._spec

    def warning(self) -> str:
        """Why the confidence is not the policy's own ("" when it is kNN-derived)."""
        return FIXED_CONFIDENCE_WARNING if self._confidence is None else ""

    def _history(self, observation: Mapping[str, Array]) -> dict[str, Array]:
        """Per key (T_o, *shape), oldest first; ``ObservationError`` for a missing or bad key."""
        t_o, out = self._spec.obs_history, {}
        for key, shape in self._spec.observation_shapes.items():
            if key not in observation:
                raise ObservationError(
                    f"missing observation key {key!r}; needs {sorted(self._spec.observation_shapes)}"
                )
            value = np.asarray(observation[key])
            if value.ndim != len(shape) + 1 or value.shape[1:] != shape or len(value) < 1:
                raise ObservationError(f"observation {key!r} has shape {value.shape}, expected (T, *{shape})")
            if value.dtype.kind not in "fiub":
                raise ObservationError(f"observation {key!r} must be numeric")
            value = value[-t_o:]
            if len(value) < t_o:
                value = np.concatenate([np.repeat(value[:1], t_o - len(value), axis=0), value])
            out[key] = value
        return out

    def _frame(self, history: dict[str, Array], t: int) -> dict[str, Any]:
        """Step ``t`` of the history as LeRobot features (unbatched tensors, images (3, H, W) in [0, 1])."""
        import torch

        frame: dict[str, Any] = {}
        for name, parts in self._vectors.items():
            vector = np.concatenate([history[key][t] for key, _ in parts]).astype(np.float32)
            frame[name] = torch.from_numpy(vector)
        for name, key in self._cameras.items():
            image = np.asarray(history[key][t], np.float32).transpose(2, 0, 1) / 255.0
            frame[name] = torch.from_numpy(np.ascontiguousarray(image))
        return frame

    def infer_stacked(self, observation: Mapping[str, Array]) -> ActionChunk:
        import torch

        history = self._history(observation)
        t0 = time.perf_counter()
        config = self._policy.config
        with self._lock, torch.inference_mode():
            steps = [self._pre(self._frame(history, t)) for t in range(self._spec.obs_history)]
            batch = {name: torch.stack([s[name] for s in steps], dim=1) for name in self._vectors}
            if self._cameras:  # (1, T_o, n_cameras, 3, H, W), the order of config.image_features
                batch["observation.images"] = torch.stack(
                    [torch.stack([s[name] for s in steps], dim=1) for name in config.image_features], dim=-4
                )
            actions = self._policy.diffusion.generate_actions(batch)  # (1, T_a, A), normalised
            actions = self._post(actions)[0].cpu().numpy()
        t_policy = _ms(t0)
        newest = {key: value[-1] for key, value in history.items()}
        distance: float | None = None
        bounds: tuple[float, float] | None = None
        confidence = 1.0
        if self._confidence is not None:
            distance, bounds = self._confidence.distance(newest), self._confidence.bounds
            confidence = self._confidence.confidence(newest)
        return ActionChunk(
            actions=np.clip(actions.astype(np.float64), -1.0, 1.0),
            confidence=confidence,
            timings_ms={"policy_ms": t_policy, "total_ms": _ms(t0)},
            checkpoint_id=self._spec.checkpoint_id,
            knn_distance=distance,
            knn_bounds=bounds,
        )

    def infer(self, history: list[Observation]) -> ActionChunk:
        if not history:
            raise ObservationError("an observation history needs at least one step")
        keys = self._spec.observation_shapes
        return self.infer_stacked(
            {k: np.stack([np.asarray(o[k]) for o in history]) for k in keys if k in history[0]}
        )

    def uncertainty(self, observation: Observation) -> float:
        """u_hat of one observation (0 without an observation kNN: C = 1)."""
        return 0.0 if self._confidence is None else self._confidence.uncertainty(observation)

    def confidence(self, observation: Observation) -> float:
        return 1.0 - self.uncertainty(observation)

    def reset(self) -> None:
        import torch

        with self._lock:
            self._policy.reset()
            torch.manual_seed(self._seed)
