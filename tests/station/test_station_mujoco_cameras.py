"""A simulated station's cameras take the real stations' path: ``[[cameras]] backend = "mujoco"``
renders robosuite's cameras through ``MujocoFrameSource`` on their own capture threads (not
robosuite's per-step rendering), and the frames are observations recorded as JPEG."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")
os.environ.setdefault("MUJOCO_GL", "egl")

from robot_adapters.cameras import StampUnreadable, read_stamp
from server.cli.station_build import build_adapter, build_cameras, build_policy
from server.cli.station_file import setup_from_table
from server.cli.station_setup import checked
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.station.station import Station


def test_mujoco_cameras_render_into_the_episode(tmp_path: Path) -> None:
    setup = checked(
        setup_from_table(
            {
                "adapter": "mujoco",
                "policy": "scripted",
                "mode": "autonomous",
                "recorder_dir": str(tmp_path / "episodes"),
                # software rendering on a shared 2-core machine takes 40-300 ms a frame
                "camera_stale_limit_s": 3.0,
                "cameras": [
                    {"name": "agentview", "backend": "mujoco", "width_px": 64, "height_px": 64, "fps": 10.0},
                    {
                        "name": "wrist",
                        "backend": "mujoco",
                        "mujoco_camera": "robot0_eye_in_hand",
                        "width_px": 64,
                        "height_px": 64,
                        "fps": 10.0,
                    },
                ],
            }
        )
    )
    assert setup.mujoco.cameras == ()  # robosuite renders nothing per step
    adapter = build_adapter(setup)
    policy = build_policy(setup, adapter, None)
    with Station(setup.station, adapter, policy, cameras=build_cameras(setup, adapter)) as station:
        station.start_episode(episode_id="mj", task="lift", seed=0, source=EpisodeSource.DEMO, metadata={})
        time.sleep(1.5)
        summary = station.stop_episode()
    episode = read_episode(summary.path)
    assert episode.header.camera_keys == ("agentview_image", "wrist_image")
    for key in episode.header.camera_keys:
        frames = episode.observation[key]  # (T, 64, 64, 3)
        assert frames.shape == (episode.n_ticks, 64, 64, 3)
        assert frames[-1].std() > 10  # a rendered scene, not a blank buffer
        with pytest.raises(StampUnreadable):
            read_stamp(frames[-1])  # and not a fake camera's frame
        assert np.all(np.diff(episode.image_frame_index[key]) >= 0)
    assert not np.array_equal(
        episode.observation["agentview_image"][-1], episode.observation["wrist_image"][-1]
    )
