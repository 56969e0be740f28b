"""Operator sessions: lease, rate limit, latest-wins mailbox, deadman; settings validation."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.core.protocol import OperatorInput
from server.station.operator_session import (
    ClientInfo,
    InputOutcome,
    OperatorSessionError,
    OperatorSessions,
    TokenBucket,
    is_stale,
)
from server.station.settings import BrokerConfig, LoopConfig, OperatorConfig, ServerSettings, StationConfig


def value(seq: int, x: float = 0.5) -> OperatorInput:
    return OperatorInput(seq=seq, twist=(x, 0.0, 0.0, 0.0, 0.0, 0.0))


def sessions(**kwargs: float) -> OperatorSessions:
    s = OperatorSessions(OperatorConfig(**kwargs))  # type: ignore[arg-type]
    s.connect(ClientInfo("a", "alice", "operator"))
    s.connect(ClientInfo("b", "bob", "operator"))
    return s


def test_one_controller_at_a_time() -> None:
    s = sessions()
    assert s.claim("a") and not s.claim("b") and s.claim("a")
    assert s.controller_label() == "alice"
    assert s.submit("b", value(0), 0.0) is InputOutcome.NOT_CONTROLLER
    assert not s.release("b") and s.release("a")
    assert s.claim("b")
    with pytest.raises(OperatorSessionError, match="already connected"):
        s.connect(ClientInfo("a", "again", "operator"))
    with pytest.raises(OperatorSessionError, match="unknown client"):
        s.claim("zzz")


def test_latest_wins_and_old_seq_ignored() -> None:
    s = sessions()
    s.claim("a")
    assert s.submit("a", value(1, 0.1), 0.0) is InputOutcome.ACCEPTED
    assert s.submit("a", value(3, 0.3), 0.001) is InputOutcome.ACCEPTED
    assert s.submit("a", value(2, 0.2), 0.002) is InputOutcome.STALE_SEQ
    view = s.latest_input(0.01)
    assert view.value is not None and view.value.seq == 3 and not view.deadman_tripped


def test_deadman_after_configured_time() -> None:
    s = sessions(deadman_s=0.2)
    s.claim("a")
    s.submit("a", value(0), 10.0)
    assert s.latest_input(10.19).value is not None
    tripped = s.latest_input(10.21)
    assert tripped.value is None and tripped.deadman_tripped and tripped.age_s == pytest.approx(0.21)
    assert is_stale(0.0, 0.3, 0.2) and not is_stale(0.0, 0.2, 0.2)


def test_disconnect_ends_lease_and_drops_input_at_once() -> None:
    s = sessions()
    s.claim("a")
    s.submit("a", value(0), 0.0)
    s.disconnect("a")
    view = s.latest_input(0.001)
    assert view.value is None and not view.deadman_tripped and view.controller == ""
    assert s.n_clients == 1


def test_rate_limit_120_hz_with_burst() -> None:
    bucket = TokenBucket(rate_hz=120.0, burst=12)
    assert sum(bucket.allow(0.0) for _ in range(50)) == 12  # a burst, then refused
    # Sustained 240 Hz for one second: about 120 get through.
    allowed = sum(bucket.allow(1.0 + i / 240.0) for i in range(240))
    assert 118 <= allowed <= 133
    s = sessions(max_input_rate_hz=120.0, input_burst=2)
    s.claim("a")
    outcomes = [s.submit("a", value(i), 0.0) for i in range(5)]
    assert outcomes.count(InputOutcome.RATE_LIMITED) == 3


@pytest.mark.parametrize(
    "build",
    [
        lambda: LoopConfig(control_rate_hz=0.0),
        lambda: LoopConfig(spin_s=1.0),
        lambda: OperatorConfig(deadman_s=-1.0),
        lambda: OperatorConfig(input_burst=0),
        lambda: BrokerConfig(margin_ticks=-1),
        lambda: StationConfig(mode="nope"),
        lambda: StationConfig(flush_interval_s=2.0),
        lambda: StationConfig(station_id=""),
        lambda: ServerSettings(port=70000),
    ],
)
def test_configs_refuse_bad_values(build: object) -> None:
    with pytest.raises(ValueError):
        build()  # type: ignore[operator]


def test_config_defaults() -> None:
    config = StationConfig(recorder_dir=Path("x"))
    assert config.loop.period_s == pytest.approx(1 / 30)
    assert config.loop.overrun_s == pytest.approx(1 / 60)
    assert config.operator.max_input_rate_hz == 120.0 and config.operator.deadman_s == 0.2
