"""The control loop's side of the station's cameras (loop thread only).

Each tick the loop takes every camera's newest frame from the :class:`CameraHub` (a pointer
per camera, no copy) and merges them into the adapter's observation under ``<name>_image``.
An episode's first tick reuses the frames of the reset observation the first chunk answered.
When any camera is stale the loop holds; :meth:`LoopCameras.went_stale` is True on the first
such tick of a stale spell, when the loop drops the policy's history (it holds stale frames).
Without a hub everything here is a no-op.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from server.station.camera_hub import CameraHub, CameraObservation, image_key


class LoopCameras:
    def __init__(self, hub: CameraHub | None) -> None:
        self.hub = hub
        self.frames: CameraObservation | None = None  # the latest tick's frames (None: no cameras)
        self._primed: CameraObservation | None = None  # the frames of the episode's reset observation
        self._stale_spell = False

    def start_refusal(self) -> str:
        """Why an episode may not start now ("" when every camera is fresh)."""
        if self.hub is None:
            return ""
        return self.hub.observation_images().reason

    def prime(self, observation: Mapping[str, Any]) -> dict[str, Any]:
        """The episode's reset observation with the frames its first chunk will answer."""
        self._stale_spell = False
        if self.hub is None:
            return dict(observation)
        self._primed = self.hub.observation_images()
        return {**observation, **self._primed.images}

    def observe(self, observation: Mapping[str, Any], primed: bool) -> dict[str, Any]:
        """This tick's observation: the adapter's plus the newest frames (the primed ones first)."""
        if self.hub is None:
            return dict(observation)
        if primed:
            self.frames = self._primed
            return dict(observation)  # the primed observation holds its frames already
        self.frames = self.hub.observation_images()
        return {**observation, **self.frames.images}

    def idle(self) -> None:
        """Read the frames outside an episode (for the snapshot, the metrics and the start check)."""
        if self.hub is not None:
            self.frames = self.hub.observation_images()

    @property
    def stale(self) -> bool:
        return self.frames is not None and bool(self.frames.stale)

    def went_stale(self) -> bool:
        """On a stale tick: True the first time of a stale spell."""
        first = not self._stale_spell
        self._stale_spell = True
        return first

    def fresh(self) -> None:
        """A tick with every frame fresh: the stale spell (if any) is over."""
        self._stale_spell = False

    def record_fields(self) -> tuple[dict[str, int], dict[str, float]]:
        """Per observation key: the frame's index and its age [s], for the tick record."""
        frames = self.frames
        if frames is None:
            return {}, {}
        index = {image_key(name): i for name, i in frames.frame_index.items()}
        ages = {image_key(name): age for name, age in frames.ages_s.items()}
        return index, ages

    def stats(self) -> tuple[tuple[tuple[str, float], ...], tuple[str, ...]]:
        """(camera, frame age [s]) pairs and the stale cameras, for the tick observer."""
        frames = self.frames
        if frames is None:
            return (), ()
        return tuple(frames.ages_s.items()), tuple(frames.stale)

    def banner(self) -> tuple[str, tuple[str, ...]]:
        """(why cameras are stale or failed, their names) for the snapshot."""
        frames = self.frames
        if frames is None:
            return "", ()
        return frames.reason, tuple(frames.stale)
