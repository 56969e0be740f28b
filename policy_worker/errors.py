"""The policy worker's one exception tree (torch-free)."""

from __future__ import annotations


class PolicyWorkerError(Exception):
    """Base of every error raised by ``policy_worker``."""


class ConfigError(PolicyWorkerError, ValueError):
    """A configuration value is invalid; the message lists the valid choices."""


class DatasetError(PolicyWorkerError):
    """Episodes are missing, empty or inconsistent with each other."""


class CheckpointError(PolicyWorkerError):
    """A checkpoint directory is missing files or was written by an incompatible version."""


class CheckpointPathError(CheckpointError):
    """A checkpoint path lies outside the worker's checkpoint roots (after resolving symlinks and ``..``)."""


class ObservationError(PolicyWorkerError, ValueError):
    """An observation has a missing key or a wrong shape for the loaded policy."""


class PolicyClientError(PolicyWorkerError):
    """Base of the errors the websocket client raises."""


class PolicyConnectionError(PolicyClientError):
    """The worker could not be reached, refused the API key, or closed the connection."""


class PolicyTimeout(PolicyClientError):
    """The worker did not answer within the client's timeout."""


class RemotePolicyError(PolicyClientError):
    """The worker answered with a typed ``ErrorMessage``; ``code`` says which."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.remote_message = message
