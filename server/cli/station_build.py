"""The adapter and the policy a :class:`~server.cli.station_setup.StationSetup` names.

Backends are chosen with ``match`` and imported inside the case that needs them, so a station
on the fake adapter never imports robosuite and the server never imports torch.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from robot_adapters.base import RobotAdapter
from robot_adapters.xarm_config import XArmConfig
from server.cli.station_cameras import build_camera_hub
from server.cli.station_setup import StationSetup, StationSetupError
from server.core.policy import Policy
from server.station.camera_hub import CameraHub


def build_adapter(setup: StationSetup) -> RobotAdapter:
    """The (not yet connected) adapter of ``setup``."""
    match setup.adapter:
        case "fake":
            from robot_adapters.fake import FakeAdapter

            return FakeAdapter(setup.fake)
        case "mujoco":
            from robot_adapters.mujoco_sim import MujocoAdapter

            return MujocoAdapter(setup.mujoco)
        case "xarm" | "xarm_fake":
            from robot_adapters.xarm import XArmAdapter

            return XArmAdapter(xarm_config(setup))
    raise StationSetupError(
        "adapter", f"unknown adapter {setup.adapter!r}; valid: fake, mujoco, xarm, xarm_fake"
    )


def xarm_config(setup: StationSetup) -> XArmConfig:
    """The ``[xarm]`` config of ``setup``; for ``xarm_fake`` with the SDK fake as its factory
    (one simulated arm, so a reconnect finds it where it was) unless a test set one."""
    if setup.xarm is None:
        raise StationSetupError("xarm.ip", f"required for adapter {setup.adapter!r}")
    config = setup.xarm
    if setup.adapter == "xarm_fake" and config.api_factory is None:
        from robot_adapters.xarm_sdk_fake import FakeArmFactory

        config = dataclasses.replace(config, api_factory=FakeArmFactory(is_radian=True, dof=config.dof))
    return config


def build_policy(setup: StationSetup, adapter: Any, api_key: str | None) -> Policy:
    """The policy of ``setup`` for ``adapter``: the worker's client, or the scripted expert.

    The MuJoCo expert reads the task's objects, so the adapter is connected first.
    """
    match setup.policy:
        case "worker":
            from policy_worker.client import RemotePolicy

            if setup.worker.url is None:
                raise StationSetupError("worker.url", "required when policy is 'worker'")
            if setup.worker.protocol == "openpi":
                return openpi_policy(setup, adapter, api_key)
            return RemotePolicy(setup.worker.url, api_key=api_key, timeout_s=setup.worker.timeout_s)
        case "scripted" if setup.adapter == "fake":
            from robot_adapters.reference_policies import FakeReachExpert

            return FakeReachExpert(adapter)
        case "scripted" if setup.adapter == "mujoco":
            from robot_adapters.expert_registry import make_expert

            adapter.connect()
            return make_expert(adapter)
        case "scripted" if setup.adapter in ("xarm", "xarm_fake"):
            from robot_adapters.hold_still_policy import HoldStillPolicy
            from robot_adapters.xarm_state import FINGER_OPEN_M

            return HoldStillPolicy(adapter.spec.observation_shapes, FINGER_OPEN_M)
    raise StationSetupError("policy", f"no {setup.policy!r} policy for adapter {setup.adapter!r}")


def openpi_policy(setup: StationSetup, adapter: Any, api_key: str | None) -> Policy:
    """``worker.protocol = "openpi"``: the openpi server at ``worker.url``; C from
    ``worker.confidence_knn`` when set."""
    from policy_worker.errors import CheckpointError
    from policy_worker.openpi_policy import OpenPiPolicy

    link, knn = setup.worker, None
    assert link.url is not None
    if link.confidence_knn is not None:
        from policy_worker.observation_confidence import ObservationConfidence

        try:
            knn = ObservationConfidence.load(link.confidence_knn)
        except CheckpointError as exc:
            raise StationSetupError("worker.confidence_knn", str(exc)) from None
    return OpenPiPolicy(
        link.url,
        setup.station.arbitration.groups.action_dim,
        link.openpi,
        api_key=api_key,
        confidence=knn,
        observation_shapes=dict(adapter.spec.observation_shapes),
        timeout_s=link.timeout_s,
    )


def build_cameras(setup: StationSetup, adapter: RobotAdapter | None) -> CameraHub | None:
    """The (not yet started) cameras of ``setup``; MuJoCo cameras render ``adapter``'s simulation."""
    return build_camera_hub(setup.cameras, setup.station.camera_stale_s, adapter)
