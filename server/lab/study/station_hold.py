"""Who holds the station during a study: the busy rule of ``server.lab.study.runner``.

One participant holds the station from their first operator link or trial until they are done or
excluded, or until they have been away ``grace_s`` (no participant call and not holding the
operator lease); anyone else gets :class:`StationBusy` (409). Not thread-safe on its own: the
runner calls it under its lock.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from server.lab.db import Conflict

BUSY_MESSAGE: Final = "The robot is in use by another participant. Please try again later."
DEFAULT_BUSY_GRACE_S: Final = 90.0


class StationBusy(Conflict):
    """Another participant holds the station."""

    def __init__(self, retry_after_s: float) -> None:
        super().__init__(BUSY_MESSAGE)
        self.retry_after_s = retry_after_s


@dataclass
class _Holder:
    participant_id: int
    pseudonym: str
    last_seen_s: float


class StationHold:
    """The current holder and the grace rule; ``station.sessions`` tells who holds the lease."""

    def __init__(
        self, station: Any, grace_s: float = DEFAULT_BUSY_GRACE_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.station = station
        self.grace_s = grace_s
        self._clock = clock
        self._holder: _Holder | None = None

    def touch(self, participant_id: int) -> None:
        """A call of the holder refreshes their presence."""
        if self._holder is not None and self._holder.participant_id == participant_id:
            self._holder.last_seen_s = self._clock()

    def busy_for(self, participant_id: int) -> bool:
        holder = self._holder
        return holder is not None and holder.participant_id != participant_id and not self._gone()

    def pseudonym(self) -> str | None:
        return None if self._holder is None or self._gone() else self._holder.pseudonym

    def claim(self, participant_id: int, pseudonym: str) -> None:
        """Hold the station for this participant; :class:`StationBusy` if someone else holds it."""
        if self.busy_for(participant_id):
            raise StationBusy(self.grace_s)
        self._holder = _Holder(participant_id, pseudonym, self._clock())

    def release(self, participant_id: int) -> None:
        if self._holder is not None and self._holder.participant_id == participant_id:
            self._holder = None

    def _gone(self) -> bool:
        holder = self._holder
        if holder is None:
            return True
        sessions = getattr(self.station, "sessions", None)
        controls = sessions is not None and sessions.controller_label() == holder.pseudonym
        return not controls and self._clock() - holder.last_seen_s > self.grace_s
