"""The in-process diffusion policy: ``server.core.policy.Policy`` over a loaded checkpoint."""

from __future__ import annotations

import logging
import threading
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from policy_worker.checkpoint import LoadedCheckpoint, load_checkpoint
from policy_worker.device import torch_device
from policy_worker.errors import ObservationError
from server.core.policy import ActionChunk, Observation, Policy, PolicySpec

Array = npt.NDArray[Any]
log = logging.getLogger(__name__)


def _traced_unet(checkpoint: LoadedCheckpoint) -> Any:
    """The U-Net traced with TorchScript for batch 1 (about 2x less Python overhead per DDIM step
    on a CPU); ``None`` (eager) if tracing fails or the traced copy disagrees with eager."""
    model, config = checkpoint.model, checkpoint.config
    device = next(model.parameters()).device
    x = torch.randn(1, config.horizon, config.action_dim, device=device)
    t = torch.tensor([3], device=device)
    cond = torch.randn(1, _cond_dim(model), device=device)
    try:
        with torch.inference_mode(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # deprecation and tracer notices; checked below instead
            trace: Any = torch.jit.trace  # untyped
            traced = trace(model.unet, (x, t, cond), check_trace=False)
            x2, t2, cond2 = torch.randn_like(x), torch.tensor([70], device=device), torch.randn_like(cond)
            if torch.allclose(traced(x2, t2, cond2), model.unet(x2, t2, cond2), atol=1e-5):
                return traced
        log.warning("the traced U-Net disagrees with the eager one; using eager")
    except (RuntimeError, TypeError) as exc:  # pragma: no cover - depends on the torch build
        log.warning("TorchScript tracing failed, using the eager U-Net: %s", exc)
    return None


def _cond_dim(model: Any) -> int:
    return int(model.encoder.out_features * model.config.obs_history)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


class LocalDiffusionPolicy(Policy):
    """Chunks by DDIM from the EMA weights; confidence from the checkpoint's kNN index.

    Thread-safe (one lock around the model). ``infer`` accepts a history shorter than T_o at an
    episode start and pads it by repeating the oldest observation, as training pads.
    """

    def __init__(self, checkpoint: LoadedCheckpoint, seed: int = 0, trace: bool = True) -> None:
        self.checkpoint = checkpoint
        self._lock = threading.Lock()
        self._seed = seed
        self._generator = torch.Generator().manual_seed(seed)
        layout, config = checkpoint.layout, checkpoint.config
        self._spec = PolicySpec(
            action_dim=config.action_dim,
            horizon=config.horizon,
            n_action_steps=config.n_action_steps,
            obs_history=config.obs_history,
            observation_shapes=layout.shapes,
            name=checkpoint.policy_name,
            checkpoint_id=checkpoint.checkpoint_id,
        )
        self._device = next(checkpoint.model.parameters()).device
        self._unet = _traced_unet(checkpoint) if trace else None

    @classmethod
    def from_checkpoint(cls, path: Path, device: str = "cpu", seed: int = 0) -> LocalDiffusionPolicy:
        """Load ``path`` onto ``device`` (``cpu``, ``cuda``, ``cuda:N``; ``ConfigError`` if absent)."""
        return cls(load_checkpoint(Path(path), str(torch_device(device))), seed)

    @property
    def spec(self) -> PolicySpec:
        return self._spec

    def _tensors(self, stacked: Mapping[str, Array]) -> dict[str, torch.Tensor]:
        """Per key (..., *shape) -> the model's batch: ``low_dim`` and ``image/<key>``."""
        layout = self.checkpoint.layout
        out: dict[str, torch.Tensor] = {}
        if layout.low_dim_keys:
            low = np.concatenate([np.asarray(stacked[k], np.float32) for k in layout.low_dim_keys], axis=-1)
            out["low_dim"] = torch.from_numpy(low).to(self._device)
        for key in layout.image_keys:
            images = np.require(
                stacked[key], np.uint8, ["C_CONTIGUOUS", "WRITEABLE"]
            )  # copies only if needed
            out[f"image/{key}"] = torch.from_numpy(images).to(self._device)
        return out

    def check(self, observation: Mapping[str, Array], lead: tuple[int, ...]) -> None:
        """Raise ``ObservationError`` unless every key is there with shape (*lead, *shape)."""
        for key, shape in self._spec.observation_shapes.items():
            if key not in observation:
                raise ObservationError(
                    f"missing observation key {key!r}; needs {sorted(self._spec.observation_shapes)}"
                )
            got = tuple(np.shape(observation[key]))
            if got != (*lead, *shape):
                raise ObservationError(f"observation {key!r} has shape {got}, expected {(*lead, *shape)}")
            if np.asarray(observation[key]).dtype.kind not in "fiub":
                raise ObservationError(f"observation {key!r} must be numeric")

    def infer_stacked(self, observation: Mapping[str, Array]) -> ActionChunk:
        """``observation[key]`` (T, *shape), oldest first, 1 <= T; the last T_o steps are used."""
        t_o = self._spec.obs_history
        missing = sorted(set(self._spec.observation_shapes) - set(observation))
        if missing:
            raise ObservationError(
                f"missing observation keys {missing}; needs {sorted(self._spec.observation_shapes)}"
            )
        first = observation[next(iter(self._spec.observation_shapes))]
        n = int(np.shape(first)[0]) if np.ndim(first) else 0
        if n < 1:
            raise ObservationError("an observation history needs at least one step, oldest first")
        self.check(observation, (n,))
        stacked = {}
        for key in self._spec.observation_shapes:
            arr = np.asarray(observation[key])[-t_o:]
            if len(arr) < t_o:  # pad at the start by repeating the oldest step
                arr = np.concatenate([np.repeat(arr[:1], t_o - len(arr), axis=0), arr])
            stacked[key] = arr[None]
        t0 = time.perf_counter()
        model = self.checkpoint.model
        with self._lock, torch.inference_mode():
            batch = self._tensors(stacked)
            features = model.encoder(model.normalize_obs(batch))  # (1, T_o, F)
            t_enc = _ms(t0)
            t1 = time.perf_counter()
            actions = model.sample_from_features(features, self._generator, self._unet)[0].cpu().numpy()
            t_den = _ms(t1)
            embedding = features[:, -1].cpu().numpy()
        t2 = time.perf_counter()
        knn = self.checkpoint.knn
        distance = knn.kth_distance(embedding)  # (1,)
        u_hat = float(knn.normalise(distance)[0])
        timings = {"encode_ms": t_enc, "denoise_ms": t_den, "knn_ms": _ms(t2), "total_ms": _ms(t0)}
        return ActionChunk(
            actions=np.clip(actions.astype(np.float64), -1.0, 1.0),
            confidence=1.0 - u_hat,
            timings_ms=timings,
            checkpoint_id=self._spec.checkpoint_id,
            knn_distance=float(distance[0]),
            knn_bounds=knn.bounds,
        )

    def infer(self, history: list[Observation]) -> ActionChunk:
        if not history:
            raise ObservationError("an observation history needs at least one step")
        for observation in history:
            self.check(observation, ())
        stacked = {k: np.stack([np.asarray(o[k]) for o in history]) for k in self._spec.observation_shapes}
        return self.infer_stacked(stacked)

    def uncertainty(self, observation: Observation) -> float:
        """u_hat of one observation (no history)."""
        self.check(observation, ())
        model = self.checkpoint.model
        with self._lock, torch.inference_mode():
            batch = self._tensors(
                {k: np.asarray(observation[k])[None] for k in self._spec.observation_shapes}
            )
            embedding = model.embed(batch).cpu().numpy()
        return float(self.checkpoint.knn.uncertainty(embedding)[0])

    def confidence(self, observation: Observation) -> float:
        return 1.0 - self.uncertainty(observation)

    def reset(self) -> None:
        with self._lock:
            self._generator = torch.Generator().manual_seed(self._seed)
