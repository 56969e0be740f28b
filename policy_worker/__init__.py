"""Policy worker: diffusion policy, kNN uncertainty, IWR fine-tuning and the policy server.

Importing this package imports neither torch nor websockets; the torch side lives in
``policy_worker.model`` / ``training`` / ``local_policy`` / ``worker`` and the torch-free
websocket client in ``policy_worker.client`` (``RemotePolicy``). Entry points:

- ``policy_worker.training.train_policy(TrainConfig) -> Path`` and ``fine_tune(...) -> Path``
- ``policy_worker.local_policy.LocalDiffusionPolicy.from_checkpoint(path)``
- ``policy_worker.worker.PolicyWorker`` (``blendagger worker``)
- ``policy_worker.client.RemotePolicy(url)``
"""

from policy_worker.config import PRESETS, KnnConfig, ModelConfig, Preset, TrainConfig, preset
from policy_worker.errors import (
    CheckpointError,
    CheckpointPathError,
    ConfigError,
    DatasetError,
    ObservationError,
    PolicyClientError,
    PolicyConnectionError,
    PolicyTimeout,
    PolicyWorkerError,
    RemotePolicyError,
)

__all__ = [
    "PRESETS",
    "CheckpointError",
    "CheckpointPathError",
    "ConfigError",
    "DatasetError",
    "KnnConfig",
    "ModelConfig",
    "ObservationError",
    "PolicyClientError",
    "PolicyConnectionError",
    "PolicyTimeout",
    "PolicyWorkerError",
    "Preset",
    "RemotePolicyError",
    "TrainConfig",
    "preset",
]
