"""What ``blendagger worker`` serves and to whom: :class:`WorkerConfig` (torch-free, so the CLI's
help and the supervisor in ``server.cli`` build it without importing the model)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from policy_worker.config import check_device_name
from policy_worker.errors import ConfigError
from server.core import protocol as p
from server.core.worker_auth import WORKER_API_KEY_ENV, is_loopback_host


@dataclass(frozen=True)
class WorkerConfig:
    """How ``blendagger worker`` serves a checkpoint, and to whom."""

    checkpoint: Path
    """Checkpoint directory served at start."""
    host: str = "127.0.0.1"
    """Address to bind; a non-loopback one needs an API key."""
    port: int = 8765
    """TCP port; 0: any free port (PolicyWorker.port tells which)."""
    api_key: str | None = None
    """Key clients must present (ps shows it: prefer api_key_file or $BLENDAGGER_WORKER_API_KEY)."""
    api_key_file: Path | None = None
    """File holding the key (one line; keep it 0600): keeps the key off the command line."""
    allow_unauthenticated: bool = False
    """Serve without a key (then loopback hosts only); without this flag a missing key is an error."""
    allowed_origins: tuple[str, ...] = ()
    """Browser Origin values allowed to connect; any other handshake with an Origin header gets 403."""
    checkpoint_roots: tuple[Path, ...] = ()
    """Folders load may read from (relative paths: under the first); default: the checkpoint's parent."""
    device: str = "cpu"
    """Torch device of the model."""
    infer_threads: int = 2
    """Threads that run inference (a FIFO queue in front of them)."""
    max_frame_bytes: int = p.DEFAULT_MAX_FRAME_BYTES
    """Largest request frame accepted, in bytes."""
    max_connections: int = 8
    """Open websocket connections at most; more are refused with HTTP 503."""
    max_in_flight_per_connection: int = 1
    """Requests one connection may have running; its further frames wait unread (backpressure)."""
    served_checkpoint_file: Path | None = None
    """File the worker rewrites (atomically) with the path it serves, at start and after every load:
    a supervisor restarts a crashed worker with the checkpoint it last served (hot loads included)."""
    policy_format: Literal["blendagger", "lerobot"] = "blendagger"
    """What --checkpoint holds: a blendagger train checkpoint, or a LeRobot policy folder
    (save_pretrained; policy_worker/lerobot_policy.py; needs --lerobot-dataset)."""
    lerobot_dataset: Path | None = None
    """The LeRobot dataset a lerobot policy was trained on (its feature names map station keys)."""

    def __post_init__(self) -> None:
        check_device_name(self.device)
        if not 0 <= self.port <= 65535:
            raise ConfigError("port must be in [0, 65535]")
        if self.infer_threads < 1:
            raise ConfigError("infer_threads must be >= 1")
        if self.api_key is not None and not self.api_key:
            raise ConfigError("api_key must be non-empty when set")
        if self.api_key is not None and self.api_key_file is not None:
            raise ConfigError("give api_key or api_key_file, not both")
        if self.max_connections < 1 or self.max_in_flight_per_connection < 1:
            raise ConfigError("max_connections and max_in_flight_per_connection must be >= 1")
        if any(not origin.strip() for origin in self.allowed_origins):
            raise ConfigError("allowed_origins must be non-empty strings like 'https://lab.example'")
        if (self.policy_format == "lerobot") != (self.lerobot_dataset is not None):
            raise ConfigError("--policy-format lerobot and --lerobot-dataset DIR go together")

    @property
    def load_roots(self) -> tuple[Path, ...]:
        """The folders ``load`` may read checkpoints from."""
        return self.checkpoint_roots or (Path(self.checkpoint).parent,)


def resolve_api_key(config: WorkerConfig, environ: Mapping[str, str]) -> str | None:
    """The key the worker enforces: ``api_key``, ``api_key_file``'s content or ``environ``'s.

    ``None`` only with ``allow_unauthenticated`` on a loopback host; ``ConfigError`` otherwise.
    """
    key = config.api_key
    if key is None and config.api_key_file is not None:
        try:
            key = Path(config.api_key_file).read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise ConfigError(f"cannot read api_key_file {config.api_key_file}: {exc}") from exc
        if not key:
            raise ConfigError(f"api_key_file {config.api_key_file} is empty")
    if key is None:
        key = environ.get(WORKER_API_KEY_ENV, "").strip() or None
    if key is not None:
        return key
    if not config.allow_unauthenticated:
        raise ConfigError(
            "the policy worker requires an API key: give --api-key-file FILE or set "
            f"${WORKER_API_KEY_ENV} (blendagger up does both sides), or pass --allow-unauthenticated "
            "to serve loopback clients without one"
        )
    if not is_loopback_host(config.host):
        raise ConfigError(
            f"refusing to serve {config.host!r} without an API key: an unauthenticated worker binds to "
            "loopback only (127.0.0.1, ::1, localhost); set an API key to serve other hosts"
        )
    return None


def write_served_checkpoint(path_file: Path, checkpoint: Path) -> None:
    """Atomically replace ``path_file``'s content with ``checkpoint``'s absolute path."""
    path_file.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path_file.parent, prefix=".served-")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(f"{Path(checkpoint).resolve()}\n")
        os.replace(tmp, path_file)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_served_checkpoint(path_file: Path) -> Path | None:
    """The checkpoint a worker last served, or None when the file is missing or empty."""
    try:
        text = path_file.read_text(encoding="utf-8").strip()
    except OSError:
        return None
    return Path(text) if text else None
