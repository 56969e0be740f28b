"""The simulation station the experiment runs through: the server's own ``Station`` (control
loop, chunk broker, arbitration, recorder) stepped as fast as possible on a simulated clock.

``LoopConfig(realtime=False)`` and ``BrokerConfig(synchronous=True)`` make a run a pure
function of its seeds; the clock advances one control period per tick, so operator timing
(reaction delay, the deadman) is in simulated time, however fast the machine is.

Cameras: the station renders exactly the cameras the checkpoint reads. A policy trained on
``<camera>_image`` keys of (H, W, 3) gets a MuJoCo adapter rendering those cameras at H x W in
the same step as the physics (so a run stays deterministic), and every episode records them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from server.core.arbitration import ArbitrationConfig, TrainingTarget
from server.core.episode_format import EPISODE_SUFFIX
from server.core.episode_reader import read_header_footer
from server.station.settings import BrokerConfig, LoopConfig, StationConfig

IMAGE_SUFFIX: Final = "_image"  # robot_adapters.mujoco_sim names a rendered camera's key so


class SimCameraError(ValueError):
    """A checkpoint reads images the simulation cannot render as recorded."""


@dataclass(frozen=True)
class SimCameras:
    """Rendered cameras of a simulated station: names and one image size [px]."""

    names: tuple[str, ...] = ()
    height_px: int = 84
    width_px: int = 84

    @staticmethod
    def for_observations(shapes: Mapping[str, tuple[int, ...]]) -> SimCameras:
        """The cameras whose ``<name>_image`` (H, W, 3) keys ``shapes`` holds (a policy's spec)."""
        images = {k: tuple(v) for k, v in shapes.items() if len(v) == 3 and v[2] == 3}
        if not images:
            return SimCameras()
        names = []
        for key in sorted(images):
            if not key.endswith(IMAGE_SUFFIX) or key == IMAGE_SUFFIX:
                raise SimCameraError(f"image key {key!r} is not a rendered camera's (<camera>{IMAGE_SUFFIX})")
            names.append(key.removesuffix(IMAGE_SUFFIX))
        sizes = {shape[:2] for shape in images.values()}
        if len(sizes) != 1:
            raise SimCameraError(
                f"the simulation renders every camera at one size; the policy reads {images}"
            )
        ((height, width),) = sizes
        return SimCameras(tuple(names), int(height), int(width))


def mujoco_config(task: str, cameras: SimCameras, seed: int = 0) -> Any:
    """The ``MujocoConfig`` of ``task`` rendering ``cameras`` (none: no renderer at all)."""
    from robot_adapters.mujoco_sim import MujocoConfig

    return MujocoConfig(
        task=task,
        seed=seed,
        cameras=cameras.names,
        camera_height_px=cameras.height_px,
        camera_width_px=cameras.width_px,
    )


@dataclass
class SimClock:
    """Monotonic simulated time in seconds, advanced by the caller."""

    now_s: float = 0.0

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> None:
        self.now_s += dt_s


def station_config(mode: str, training_target: str, recorder_dir: Path) -> StationConfig:
    return StationConfig(
        station_id="sim",
        mode=mode,
        arbitration=ArbitrationConfig(training_target=TrainingTarget(training_target)),
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True),
        recorder_dir=recorder_dir,
        max_episode_ticks=None,  # the runner ends episodes itself (success or after max_ticks)
    )


def make_station(
    task: str,
    checkpoint: Path,
    mode: str,
    training_target: str,
    recorder_dir: Path,
    seed: int,
    clock: SimClock,
) -> Any:
    """A started ``Station`` with the MuJoCo adapter (rendering the cameras the checkpoint
    reads) and the in-process diffusion policy."""
    import torch

    from policy_worker.local_policy import LocalDiffusionPolicy
    from robot_adapters.mujoco_sim import MujocoAdapter
    from server.station.station import Station

    torch.set_num_threads(1)  # batch-1 inference; more threads only contend on a shared CPU
    policy = LocalDiffusionPolicy.from_checkpoint(checkpoint, seed=seed)
    cameras = SimCameras.for_observations(policy.spec.observation_shapes)
    adapter = MujocoAdapter(mujoco_config(task, cameras))
    config = station_config(mode, training_target, recorder_dir)
    station = Station(config, adapter, policy, clock=clock)
    station.start()
    return station


def completed_episode(directory: Path, episode_id: str) -> Path | None:
    """The closed (not interrupted) episode file for ``episode_id`` or its retries, if any."""
    candidates = [directory / f"{episode_id}{EPISODE_SUFFIX}"]
    candidates += sorted(directory.glob(f"{episode_id}-retry*{EPISODE_SUFFIX}"))
    for path in (p for p in candidates if p.exists()):
        _header, footer = read_header_footer(path)
        if footer is not None and footer.reason != "interrupted":
            return path
    return None


def fresh_episode_id(directory: Path, episode_id: str) -> str:
    """``episode_id``, or ``episode_id-retryN`` when an interrupted attempt holds the name
    (recorded data is never overwritten)."""
    candidate, attempt = episode_id, 1
    while (directory / f"{candidate}{EPISODE_SUFFIX}").exists():
        attempt += 1
        candidate = f"{episode_id}-retry{attempt}"
    return candidate
