"""Each operator page's link quality, and the clock offset that lets the station judge input by the
page's own timestamps.

Why: a page on a slow computer samples its devices late and sends late (a 2-core laptop drawing
the 3D view in software WebGL showed 2 s from key press to applied). The receive-time deadman of
:mod:`server.station.operator_session` cannot see that lateness: a frame that left the page 1 s
late but just arrived looks fresh. So an input is also judged by ``OperatorInput.client_time_ms``,
moved onto the station's clock with an offset estimated from the page's ``OperatorLinkReport``\\ s.

Clock offset (documented choice, Cristian's algorithm with two minimum filters): a report sent at
page time ``c`` (epoch ms) arrives at station wall time ``s``, so ``s - c = offset + d`` with ``d``
its one-way delay, and the page says its smallest recent ping round trip ``rtt``. Over the last
``OFFSET_WINDOW`` reports (a few dozen seconds, so clock drift is tracked) the estimate is
``min(s - c) - min(rtt) / 2``: the least delayed report, less half the least delayed round trip.
As the smallest one-way delay lies between 0 and the smallest round trip, the estimate is off by
at most ``min(rtt) / 2`` either way (a few ms on a LAN; a fully one-sided path is the worst
case). Minima, not medians or per-report pairs: a page whose main thread is loaded handles its
pongs late, and an inflated round trip paired with its report would make every later input look
that much older for the whole window, long after the page recovered (measured: 150 ms for 30 s
in tests/browser/test_slow_client.py before this choice). A page that never sends a report
(older pages, the simulated
operator) has no offset, and its input is judged by receive time only, as before. A page can lie
about its clock only to have its own input dropped sooner or judged as before (the receive-time
deadman always applies too): it cannot make stale input count.

Pure bookkeeping, time passed in; :class:`~server.station.operator_session.OperatorSessions`
holds one :class:`LinkState` per connected client under its lock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Final

from server.core.protocol import OperatorLinkReport

OFFSET_WINDOW: Final = 30  # reports (one a second from the page): the minimum filter's window


@dataclass(frozen=True)
class LinkQuality:
    """What the staff console shows per connected page (times in ms; None: not measured)."""

    client_id: str
    label: str
    role: str
    controller: bool
    rtt_ms: float | None  # the page's median ping round trip
    input_age_ms: float | None  # how old the newest input was on arrival, by the page's clock
    frame_delay_ms: float | None  # the page's animation-frame delay beyond its period
    event_loop_lag_ms: float | None  # the page's timer lag
    view_level: int | None  # the page's degradation step (0: full 3D view and cameras)
    clock_offset_ms: float | None  # station wall clock minus page clock
    stale_inputs: int  # inputs from this page that arrived already older than the deadman
    reports: int  # link reports received


class ClockOffset:
    """The minimum-filtered Cristian estimate of ``station clock - page clock`` (ms)."""

    def __init__(self, window: int = OFFSET_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self._apparent_ms: deque[float] = deque(maxlen=window)  # s - c: offset + one-way delay
        self._rtt_ms: deque[float] = deque(maxlen=window)

    def add(self, client_time_ms: float, rtt_ms: float, received_wall_ms: float) -> None:
        """One report: sent at ``client_time_ms`` (page clock), received at ``received_wall_ms``,
        with the page's smallest recent round trip ``rtt_ms`` (0: none measured yet)."""
        if client_time_ms <= 0.0 or not math.isfinite(client_time_ms):
            return  # a page without a clock: no sample
        self._apparent_ms.append(received_wall_ms - client_time_ms)
        if rtt_ms > 0.0:
            self._rtt_ms.append(rtt_ms)

    @property
    def offset_ms(self) -> float | None:
        """None until a round trip is known (input is then judged by receive time only)."""
        if not self._apparent_ms or not self._rtt_ms:
            return None
        return min(self._apparent_ms) - min(self._rtt_ms) / 2.0


class LinkState:
    """One client's link: its clock offset, its last report, and the lateness of its input."""

    def __init__(self) -> None:
        self.clock = ClockOffset()
        self.last_report: OperatorLinkReport | None = None
        self.reports = 0
        self.last_input_age_ms: float | None = None
        self.stale_inputs = 0

    def report(self, report: OperatorLinkReport, received_wall_ms: float) -> None:
        rtt_ms = report.rtt_min_ms if report.rtt_min_ms > 0 else report.rtt_ms
        self.clock.add(report.client_time_ms, rtt_ms, received_wall_ms)
        self.last_report = report
        self.reports += 1

    def input_age_ms(self, client_time_ms: float, received_wall_ms: float) -> float | None:
        """How old an input already was when it arrived, by the page's clock (None: no offset yet)."""
        offset = self.clock.offset_ms
        if offset is None or client_time_ms <= 0.0:
            return None
        age_ms = received_wall_ms - (client_time_ms + offset)
        self.last_input_age_ms = age_ms
        return age_ms

    def quality(self, client_id: str, label: str, role: str, controller: bool) -> LinkQuality:
        r = self.last_report
        return LinkQuality(
            client_id=client_id,
            label=label,
            role=role,
            controller=controller,
            rtt_ms=r.rtt_ms if r is not None and r.rtt_ms > 0 else None,
            input_age_ms=self.last_input_age_ms,
            frame_delay_ms=r.frame_delay_ms if r is not None else None,
            event_loop_lag_ms=r.event_loop_lag_ms if r is not None else None,
            view_level=r.view_level if r is not None else None,
            clock_offset_ms=self.clock.offset_ms,
            stale_inputs=self.stale_inputs,
            reports=self.reports,
        )
