"""The simulation station the experiment runs through: the server's own ``Station`` (control
loop, chunk broker, arbitration, recorder) stepped as fast as possible on a simulated clock.

``LoopConfig(realtime=False)`` and ``BrokerConfig(synchronous=True)`` make a run a pure
function of its seeds; the clock advances one control period per tick, so operator timing
(reaction delay, the deadman) is in simulated time, however fast the machine is.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.core.arbitration import ArbitrationConfig, TrainingTarget
from server.core.episode_format import EPISODE_SUFFIX, read_header_footer
from server.station.settings import BrokerConfig, LoopConfig, StationConfig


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
    """A started ``Station`` with the MuJoCo adapter and the in-process diffusion policy."""
    import torch

    from policy_worker.local_policy import LocalDiffusionPolicy
    from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
    from server.station.station import Station

    torch.set_num_threads(1)  # batch-1 inference; more threads only contend on a shared CPU
    policy = LocalDiffusionPolicy.from_checkpoint(checkpoint, seed=seed)
    adapter = MujocoAdapter(MujocoConfig(task=task))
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
