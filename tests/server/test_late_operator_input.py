"""Input whose page timestamp is older than the deadman counts as no input (issue 15, item 7).

The receive-time deadman alone cannot see a page that samples and sends late: these inputs arrive
just now but left the page long ago. With a clock offset from the page's link reports, the station
judges them by the page's clock, so the robot holds (teleoperation) or the policy acts (blending).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from robot_adapters.fake import FakeAdapter, FakeConfig
from server.core.episode_format import EpisodeSource
from server.core.episode_reader import read_episode
from server.core.protocol import InvalidField, OperatorInput, OperatorLinkReport
from server.station.link_quality import ClockOffset
from server.station.operator_session import ClientInfo, InputOutcome, OperatorSessions
from server.station.settings import BrokerConfig, LoopConfig, OperatorConfig, StationConfig
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy

PAGE_AHEAD_MS = 5_000.0  # the page's clock runs 5 s ahead of the station's


def push(seq: int, client_time_ms: float) -> OperatorInput:
    return OperatorInput(seq=seq, twist=(0.0, -0.8, 0.0, 0.0, 0.0, 0.0), client_time_ms=client_time_ms)


class WallClock:
    def __init__(self, start_s: float) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s


def test_clock_offset_is_the_least_delayed_report_less_half_the_least_round_trip() -> None:
    clock = ClockOffset(window=3)
    assert clock.offset_ms is None
    clock.add(client_time_ms=1000.0, rtt_ms=0.0, received_wall_ms=2005.0)  # no round trip yet
    assert clock.offset_ms is None
    clock.add(client_time_ms=2000.0, rtt_ms=20.0, received_wall_ms=3400.0)  # a delayed report
    assert clock.offset_ms == pytest.approx(1005.0 - 10.0)
    # A loaded page measures long round trips: they do not move the estimate while a short one is known.
    clock.add(client_time_ms=3000.0, rtt_ms=600.0, received_wall_ms=4010.0)
    assert clock.offset_ms == pytest.approx(995.0)
    for k in range(3):  # the window forgets the old samples
        clock.add(client_time_ms=5000.0 + k, rtt_ms=8.0, received_wall_ms=6204.0 + k)
    assert clock.offset_ms == pytest.approx(1204.0 - 4.0)


def test_late_input_is_no_input_by_the_page_clock() -> None:
    wall = WallClock(1_000.0)
    s = OperatorSessions(OperatorConfig(deadman_s=0.2), wall_clock=wall)
    s.connect(ClientInfo("a", "alice", "operator"))
    assert s.claim("a")

    def page_ms() -> float:
        return wall.now_s * 1000.0 + PAGE_AHEAD_MS

    # Without a link report there is no offset: a late timestamp cannot be judged, receive time rules.
    assert s.submit("a", push(0, page_ms() - 1_000.0), now_s=10.0) is InputOutcome.ACCEPTED
    assert s.latest_input(10.01).value is not None
    # The page reports (sent 2 ms before arrival, round trip 4 ms): the offset is known.
    s.report_link("a", OperatorLinkReport(client_time_ms=page_ms() - 2.0, rtt_ms=4.0))
    assert s.submit("a", push(1, page_ms() - 30.0), now_s=10.02) is InputOutcome.ACCEPTED
    fresh = s.latest_input(10.03)
    assert fresh.value is not None and not fresh.deadman_tripped
    # Sampled 0.9 s ago on the page, arriving now: the mailbox holds it, the loop sees no input.
    assert s.submit("a", push(2, page_ms() - 900.0), now_s=10.04) is InputOutcome.LATE
    late = s.latest_input(10.05)
    assert late.value is None and late.deadman_tripped and late.late_by_client_clock
    assert late.age_s == pytest.approx(0.91, abs=0.01)
    # 150 ms late on arrival: counts until its page-clock age passes the deadman, 50 ms later.
    assert s.submit("a", push(3, page_ms() - 150.0), now_s=10.06) is InputOutcome.ACCEPTED
    assert s.latest_input(10.08).value is not None
    assert s.latest_input(10.12).value is None and s.latest_input(10.12).late_by_client_clock
    (quality,) = s.link_qualities()
    assert quality.controller and quality.stale_inputs == 1 and quality.rtt_ms == 4.0
    assert quality.clock_offset_ms == pytest.approx(-PAGE_AHEAD_MS, abs=1e-6)
    assert quality.input_age_ms == pytest.approx(150.0, abs=1e-6)


def test_a_page_that_was_loaded_is_judged_by_its_least_delayed_round_trip() -> None:
    """Pongs handled late by a busy page inflate its median round trip; the offset uses the smallest,
    so once the page has recovered its fresh input counts again."""
    wall = WallClock(2_000.0)
    s = OperatorSessions(OperatorConfig(deadman_s=0.2), wall_clock=wall)
    s.connect(ClientInfo("a", "alice", "operator"))
    assert s.claim("a")
    page_ms = wall.now_s * 1000.0 + PAGE_AHEAD_MS
    s.report_link("a", OperatorLinkReport(client_time_ms=page_ms - 2.0, rtt_ms=600.0, rtt_min_ms=4.0))
    assert s.submit("a", push(0, page_ms - 20.0), now_s=1.0) is InputOutcome.ACCEPTED
    (quality,) = s.link_qualities()
    assert quality.rtt_ms == 600.0 and quality.input_age_ms == pytest.approx(20.0, abs=1e-6)


def test_a_link_report_is_validated() -> None:
    with pytest.raises(InvalidField, match="rtt_ms must be >= 0"):
        OperatorLinkReport(client_time_ms=1.0, rtt_ms=-1.0)
    with pytest.raises(InvalidField, match="view_level"):
        OperatorLinkReport(client_time_ms=1.0, rtt_ms=1.0, view_level=12)


@pytest.mark.parametrize(("mode", "holds"), [("teleop", True), ("blendagger", False)])
def test_late_pages_make_the_robot_hold_or_the_policy_act(tmp_path: Path, mode: str, holds: bool) -> None:
    """Ticks 10-20 get fresh input, 20-30 input sampled 1 s before it arrived: the loop records no
    human input for those, and the hold reason names the page's clock."""
    config = StationConfig(
        loop=LoopConfig(realtime=False),
        broker=BrokerConfig(synchronous=True),
        recorder_dir=tmp_path / "episodes",
        mode=mode,
    )
    policy = ScriptedPolicy(direction=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0))
    clock = [100.0]
    reasons: list[str] = []
    with Station(config, FakeAdapter(FakeConfig()), policy, clock=lambda: clock[0]) as station:
        station.sessions.connect(ClientInfo("c1", "alice", "operator"))
        assert station.sessions.claim("c1")

        def page_ms() -> float:
            return time.time() * 1000.0 + PAGE_AHEAD_MS

        station.sessions.report_link("c1", OperatorLinkReport(client_time_ms=page_ms(), rtt_ms=2.0))
        station.start_episode(
            episode_id="ep", task="reach", seed=1, source=EpisodeSource.COLLECTION, metadata={}
        )
        for t in range(30):
            if 10 <= t < 30:
                lateness_ms = 0.0 if t < 20 else 1_000.0
                station.submit_operator_input("c1", push(t, page_ms() - lateness_ms))
            station.loop.tick()
            reasons.append(station.snapshot().hold_reason)
            clock[0] += 1 / 30
        summary = station.stop_episode()
        station.sync_recorder()
    cols = read_episode(summary.path).columns
    assert cols["human_present"][10:20].all()
    assert not cols["human_present"][20:30].any()
    assert all("page's clock" in r for r in reasons[20:30])
    moving = float(abs(cols["executed_action"][21:30, :6]).max())  # teleop: zero velocity; else the policy's
    assert (moving == 0.0) is holds
