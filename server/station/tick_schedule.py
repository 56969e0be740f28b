"""The control loop's real-time schedule: deadlines on a monotonic clock, sleep then spin.

Each deadline is one period after the previous one. :meth:`TickSchedule.wait` sleeps until
``spin_s`` before the deadline and busy-waits the rest (``realtime=False``: no waiting, lateness
0). A tick more than ``resync_s`` late skips the missed deadlines (counted, never run in a
burst); :meth:`TickSchedule.reanchor` restarts the schedule from now (after a slow reset).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from server.station.settings import LoopConfig


class TickSchedule:
    """Deadlines of a periodic loop (seconds on ``clock``); one instance per run."""

    def __init__(self, config: LoopConfig, clock: Callable[[], float]) -> None:
        self._config = config
        self._clock = clock
        self._deadline_s = clock()

    def reanchor(self) -> None:
        """The next deadline is now."""
        self._deadline_s = self._clock()

    def wait(self) -> tuple[float, float, int]:
        """Wait for the next deadline: (now [s], lateness after the deadline [s], deadlines missed)."""
        config = self._config
        if config.realtime:
            remaining_s = self._deadline_s - self._clock()
            if remaining_s > config.spin_s:
                time.sleep(remaining_s - config.spin_s)
            while self._clock() < self._deadline_s:
                pass
        now_s = self._clock()
        lateness_s = now_s - self._deadline_s if config.realtime else 0.0
        missed = 0
        if lateness_s > config.resync_s:
            missed = math.floor(lateness_s / config.period_s)
            self._deadline_s += missed * config.period_s
            lateness_s = now_s - self._deadline_s
        return now_s, lateness_s, missed

    def advance(self) -> None:
        """Move on to the deadline one period later (after the tick ran)."""
        self._deadline_s += self._config.period_s
