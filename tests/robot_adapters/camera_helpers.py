"""Helpers shared by the camera tests: poll a camera as a fast consumer, wait for a state."""

from __future__ import annotations

import time
from collections.abc import Callable

from robot_adapters.cameras import Frame, ThreadedCamera


def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        time.sleep(0.01)


def collect(camera: ThreadedCamera, duration_s: float, poll_s: float = 0.002) -> list[tuple[Frame, float]]:
    """Distinct frames seen by a fast consumer, each with its age when first seen."""
    seen: list[tuple[Frame, float]] = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        frame = camera.latest()
        if frame is not None and (not seen or frame.index != seen[-1][0].index):
            seen.append((frame, frame.age_s()))
        time.sleep(poll_s)
    return seen
