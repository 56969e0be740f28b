"""Operator sessions: the control lease, input rate limiting, the latest-input mailbox, the deadman.

The websocket handlers call :class:`OperatorSessions` (thread-safe); the control loop only reads
the mailbox through :meth:`OperatorSessions.latest_input`. No FastAPI here.

Deadman (documented choice): when the controlling operator's newest input is older than
``OperatorConfig.deadman_s``, the loop gets *no input* for that tick, exactly as if the operator
let go of the device. The arbitration then sees zero human input: in the blending modes alpha
returns to the policy through the EMA (in HG-DAgger at once), so the robot keeps executing the
policy rather than a stale human command; in pure teleoperation zero input means zero velocity
(the robot holds). The snapshot's ``deadman_tripped`` and ``hold_reason`` tell the page.

Session end: a client whose operator session was revoked (:meth:`OperatorSessions.end`) or whose
``ClientInfo.expires_unix_s`` has passed loses the lease and its input at once, and can neither
claim nor steer again: the loop sees no input from the very tick of expiry, the same "no input"
as a deadman trip or a disconnect, whatever the websocket handler is doing.

Late pages: an input is also judged by the page's own timestamp (``OperatorInput.client_time_ms``
on the station's clock, offset from :mod:`server.station.link_quality`): one that was already
older than ``deadman_s`` when it arrived, or whose page-clock age passes it, is no input either
(``InputView.late_by_client_clock``; ``InputOutcome.LATE`` counts it on arrival). A page that sends
no ``OperatorLinkReport`` has no offset and is judged by receive time only.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from server.core.protocol import OperatorInput, OperatorLinkReport
from server.station.link_quality import LinkQuality, LinkState
from server.station.settings import OperatorConfig


class OperatorSessionError(RuntimeError):
    """Base of operator-session errors."""


@dataclass(frozen=True)
class TimedInput:
    """An operator input and the server's monotonic receive time (s)."""

    client_id: str
    value: OperatorInput
    received_s: float
    late_s: float = 0.0  # how old it already was on arrival, by the page's clock (0: unknown)


class InputOutcome(enum.Enum):
    ACCEPTED = "accepted"
    NOT_CONTROLLER = "not_controller"  # watchers may not steer
    RATE_LIMITED = "rate_limited"
    STALE_SEQ = "stale_seq"  # an older seq than the last accepted: ignored
    SESSION_ENDED = "session_ended"  # the client's operator session was revoked or has expired
    LATE = "late"  # older than the deadman by the page's clock on arrival: taken as no input


class TokenBucket:
    """A token bucket: ``rate_hz`` sustained, ``burst`` at once. Time is passed in (s)."""

    def __init__(self, rate_hz: float, burst: int) -> None:
        self.rate_hz = rate_hz
        self.burst = float(burst)
        self._tokens = float(burst)
        self._last_s: float | None = None

    def allow(self, now_s: float) -> bool:
        if self._last_s is not None:
            self._tokens = min(self.burst, self._tokens + (now_s - self._last_s) * self.rate_hz)
        self._last_s = now_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


def is_stale(received_s: float, now_s: float, deadman_s: float) -> bool:
    """The deadman rule: an input older than ``deadman_s`` counts as no input."""
    return now_s - received_s > deadman_s


@dataclass(frozen=True)
class ClientInfo:
    """A connected page. ``expires_unix_s``: wall-clock end of its operator session (s since epoch)."""

    client_id: str
    label: str
    role: str  # "operator" | "staff"
    expires_unix_s: float = math.inf  # staff and simulated operators never expire


@dataclass(frozen=True)
class InputView:
    """What the loop reads each tick."""

    value: OperatorInput | None  # None: no controller, no input yet, or deadman tripped
    deadman_tripped: bool
    age_s: float  # age of the newest input (inf when there is none); by the page's clock if older
    controller: str  # label of the lease holder ("" for nobody)
    late_by_client_clock: bool = False  # tripped by the page's timestamp, not by receive time


class OperatorSessions:
    """Connected clients, the single control lease, and the latest-input mailbox."""

    def __init__(self, config: OperatorConfig, wall_clock: Callable[[], float] = time.time) -> None:
        """``wall_clock``: seconds since the epoch, the clock of ``ClientInfo.expires_unix_s``."""
        self.config = config
        self._wall_clock = wall_clock
        self._lock = threading.Lock()
        self._clients: dict[str, ClientInfo] = {}
        self._ended: set[str] = set()  # connected clients whose session was revoked
        self._buckets: dict[str, TokenBucket] = {}
        self._controller: str | None = None
        self._latest: TimedInput | None = None
        self._links: dict[str, LinkState] = {}

    # ---------------------------------------------------------------- clients and lease

    def connect(self, info: ClientInfo) -> None:
        with self._lock:
            if info.client_id in self._clients:
                raise OperatorSessionError(f"client id {info.client_id!r} is already connected")
            self._clients[info.client_id] = info
            self._buckets[info.client_id] = TokenBucket(
                self.config.max_input_rate_hz, self.config.input_burst
            )
            self._links[info.client_id] = LinkState()

    def disconnect(self, client_id: str) -> None:
        """Forget a client; a controller's lease ends and its input is dropped at once."""
        with self._lock:
            self._clients.pop(client_id, None)
            self._buckets.pop(client_id, None)
            self._links.pop(client_id, None)
            self._ended.discard(client_id)
            if self._controller == client_id:
                self._controller = None
                self._latest = None

    def end(self, client_id: str) -> None:
        """The client's session was revoked: its lease ends, its input is dropped, it may not steer
        or claim again. It stays listed until :meth:`disconnect` (its socket is being closed)."""
        with self._lock:
            if client_id not in self._clients:
                return
            self._ended.add(client_id)
            if self._controller == client_id:
                self._controller = None
                self._latest = None

    def _may_control_locked(self, client_id: str) -> bool:
        info = self._clients.get(client_id)
        if info is None or client_id in self._ended:
            return False
        return info.expires_unix_s == math.inf or self._wall_clock() < info.expires_unix_s

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def claim(self, client_id: str) -> bool:
        """Take the lease if nobody holds it (or the caller already does)."""
        with self._lock:
            if client_id not in self._clients:
                raise OperatorSessionError(f"unknown client {client_id!r}")
            if not self._may_control_locked(client_id):
                return False
            if self._controller in (None, client_id):
                self._controller = client_id
                return True
            return False

    def release(self, client_id: str) -> bool:
        with self._lock:
            if self._controller != client_id:
                return False
            self._controller = None
            self._latest = None
            return True

    def revoke(self) -> None:
        """Take the lease away from whoever holds it (staff action, emergency stop)."""
        with self._lock:
            self._controller = None
            self._latest = None

    def controller_id(self) -> str | None:
        with self._lock:
            return self._controller

    def controller_label(self) -> str:
        with self._lock:
            return self._label_locked()

    def _label_locked(self) -> str:
        if self._controller is None:
            return ""
        info = self._clients.get(self._controller)
        return info.label if info is not None else ""

    # ---------------------------------------------------------------- input mailbox

    def submit(self, client_id: str, value: OperatorInput, now_s: float) -> InputOutcome:
        """Post an input (latest wins). ``now_s`` is the monotonic receive time."""
        with self._lock:
            bucket = self._buckets.get(client_id)
            if bucket is None:
                raise OperatorSessionError(f"unknown client {client_id!r}")
            if not self._may_control_locked(client_id):
                if self._controller == client_id:
                    self._controller = None
                    self._latest = None
                return InputOutcome.SESSION_ENDED
            if not bucket.allow(now_s):
                return InputOutcome.RATE_LIMITED
            if self._controller != client_id:
                return InputOutcome.NOT_CONTROLLER
            latest = self._latest
            if latest is not None and latest.client_id == client_id and value.seq < latest.value.seq:
                return InputOutcome.STALE_SEQ
            link = self._links[client_id]
            late_ms = link.input_age_ms(value.client_time_ms, self._wall_clock() * 1000.0)
            late_s = max(0.0, late_ms / 1000.0) if late_ms is not None else 0.0
            # Latest wins even when late: the page's newest word is that it lags, so the loop
            # must not go on using an older input as if it were current.
            self._latest = TimedInput(client_id, value, now_s, late_s)
            if late_s > self.config.deadman_s:
                link.stale_inputs += 1
                return InputOutcome.LATE
            return InputOutcome.ACCEPTED

    def report_link(self, client_id: str, report: OperatorLinkReport) -> None:
        """A page's link report: its round trip (for the clock offset), frame delay and view level."""
        with self._lock:
            link = self._links.get(client_id)
            if link is None:
                raise OperatorSessionError(f"unknown client {client_id!r}")
            link.report(report, self._wall_clock() * 1000.0)

    def link_qualities(self) -> list[LinkQuality]:
        """Every connected page's link quality, controller first."""
        with self._lock:
            rows = [
                self._links[cid].quality(cid, info.label, info.role, cid == self._controller)
                for cid, info in self._clients.items()
                if cid in self._links
            ]
        return sorted(rows, key=lambda q: (not q.controller, q.label))

    def latest_input(self, now_s: float) -> InputView:
        """The controller's newest input, or ``None`` if there is none or it is stale.

        A controller whose session has expired loses the lease here, on the loop's tick."""
        with self._lock:
            if self._controller is not None and not self._may_control_locked(self._controller):
                self._controller = None
                self._latest = None
            latest = self._latest
            label = self._label_locked()
        if latest is None:
            return InputView(None, False, float("inf"), label)
        age_s = now_s - latest.received_s
        if is_stale(latest.received_s, now_s, self.config.deadman_s):
            return InputView(None, True, age_s, label)
        if latest.late_s > 0.0 and is_stale(latest.received_s - latest.late_s, now_s, self.config.deadman_s):
            return InputView(None, True, age_s + latest.late_s, label, late_by_client_clock=True)
        return InputView(latest.value, False, age_s, label)
