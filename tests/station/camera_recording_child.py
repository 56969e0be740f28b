"""A station that records an episode with its two fake cameras until it is killed (for the
``kill -9`` test): ``python -m tests.station.camera_recording_child OUT_DIR``.

The station is ``examples/stations/xarm_fake.toml`` on its own scripted policy (the xArm holds
still), recording into OUT_DIR. Once the episode's header is on disk it prints ``recording
<path>`` and ticks until the process dies.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

from server.cli.station_build import build_adapter, build_cameras, build_policy
from server.cli.station_file import load_station_file
from server.core.episode_format import EpisodeSource
from server.station.station import Station

STATION_FILE = Path(__file__).resolve().parents[2] / "examples" / "stations" / "xarm_fake.toml"


def main(out_dir: Path) -> int:
    setup = load_station_file(STATION_FILE)
    setup = dataclasses.replace(
        setup,
        policy="scripted",
        station=dataclasses.replace(setup.station, recorder_dir=out_dir),
    )
    adapter = build_adapter(setup)
    station = Station(
        setup.station,
        adapter,
        build_policy(setup, adapter, None),
        cameras=build_cameras(setup, adapter),
    )
    station.start()
    station.start_episode(
        episode_id="killed", task="lift", seed=0, source=EpisodeSource.DEMO, metadata={"test": "kill -9"}
    )
    print(f"recording {station.recorder.path_for('killed')}", flush=True)
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
