"""The xArm station through the whole server: a station file with ``adapter = "xarm_fake"``, the
real app (``create_app``, its REST API over a ``TestClient``), the real 30 Hz control loop on
its thread, the xArm adapter on the SDK fake (``robot_adapters.xarm_sdk_fake``, on the wall
clock) and a scripted policy. Faults are injected into the fake from this thread, as the SDK's
report thread delivers them beside the loop's.

Covered: an episode over REST (ticks recorded, the file readable, each recorded command the
one the fake received); a controller error, a lost link (cable out, reconnect refused, cable
back, recovery), the REST emergency stop and the control box's e-stop button (each: the loop
holds, the snapshot says why, the episode ends as the station's only fault policy says,
reason ``adapter_fault`` or ``emergency_stop``, no motion until cleared); a command outside the
workspace box (clamped at the face, the controller's fence never reached); the speed caps; a
teleoperated episode on the station file's own scripted policy (the xArm holds still).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from robot_adapters.xarm import XArmAdapter
from robot_adapters.xarm_sdk_fake import FakeArmFactory, FakeXArmAPI, SdkCall
from server.cli.station_build import build_adapter, build_policy
from server.cli.station_file import load_station_file
from server.core.episode_format import Episode
from server.core.episode_reader import read_episode
from server.core.policy import Policy
from server.core.protocol import Ack, OperatorAction, OperatorCommand, OperatorInput, encode
from server.lab.app import create_app
from server.station.loop_types import TickObserver
from server.station.station import Station
from tests.server.fakes import ScriptedPolicy
from tests.server.test_app import recv_until

STAFF = "xarm-station-staff-token-0123456789"
HEADERS = {"Authorization": f"Bearer {STAFF}"}
MAX_LINEAR_MM_S = 100.0
MAX_ANGULAR_RAD_S = 0.5


@dataclass
class XArmStation:
    client: TestClient
    station: Station
    factory: FakeArmFactory
    policy: Policy

    @property
    def api(self) -> FakeXArmAPI:
        return self.factory.api

    def state(self) -> dict[str, Any]:
        reply = self.client.get("/api/station", headers=HEADERS)
        assert reply.status_code == 200, reply.text
        state: dict[str, Any] = reply.json()
        return state

    def start(self, episode_id: str) -> Any:
        return self.client.post(
            "/api/station/episode/start", json={"episode_id": episode_id}, headers=HEADERS
        )

    def stop(self) -> dict[str, Any]:
        reply = self.client.post("/api/station/episode/stop", json={}, headers=HEADERS)
        assert reply.status_code == 200, reply.text
        summary: dict[str, Any] = reply.json()
        return summary

    def wait(self, condition: Callable[[dict[str, Any]], bool], timeout_s: float = 10.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.state()
            if condition(state):
                return state
            time.sleep(0.02)
        raise AssertionError(f"station state not reached within {timeout_s} s: {self.state()}")

    def run_ticks(self, n: int) -> dict[str, Any]:
        return self.wait(lambda s: s["episode_state"] == "running" and s["episode_tick"] >= n)

    def episode(self, episode_id: str) -> Episode:
        assert self.station.sync_recorder()
        return read_episode(self.station.recorder.path_for(episode_id))


def _station_file(tmp_path: Path, xarm: str = "", mode: str = "autonomous") -> Path:
    path = tmp_path / "xarm_station.toml"
    path.write_text(
        f'adapter = "xarm_fake"\npolicy = "scripted"\nmode = "{mode}"\n'
        f'recorder_dir = "{tmp_path / "episodes"}"\nvar_dir = "{tmp_path / "var"}"\n'
        "[loop]\ncontrol_rate_hz = 30.0\n"
        f'[xarm]\nip = "192.168.1.210"\ndof = 6\ncontrol_rate_hz = 30.0\n'
        f"max_linear_mm_s = {MAX_LINEAR_MM_S}\nmax_angular_rad_s = {MAX_ANGULAR_RAD_S}\n{xarm}",
        encoding="utf-8",
    )
    return path


@pytest.fixture
def make_station(tmp_path: Path) -> Iterator[Callable[..., XArmStation]]:
    clients: list[TestClient] = []

    def make(
        direction: Sequence[float] | None = (0.5, 0, 0, 0, 0, 0, -1.0),
        xarm: str = "",
        mode: str = "autonomous",
    ) -> XArmStation:
        """``direction`` None: the station file's own policy (scripted: the xArm holds still)."""
        setup = load_station_file(_station_file(tmp_path, xarm, mode))
        assert setup.xarm is not None
        factory = FakeArmFactory(is_radian=True, dof=setup.xarm.dof)
        setup = dataclasses.replace(setup, xarm=dataclasses.replace(setup.xarm, api_factory=factory))
        adapter = build_adapter(setup)
        assert isinstance(adapter, XArmAdapter)
        shapes = dict(adapter.spec.observation_shapes)
        policy = (
            build_policy(setup, adapter, None)
            if direction is None
            else ScriptedPolicy(direction, observation_shapes=shapes)
        )
        holder: list[Station] = []

        def station_factory(observer: TickObserver) -> Station:  # as ``blendagger serve`` builds it
            holder.append(Station(setup.station, adapter, policy, observer=observer))
            return holder[0]

        settings = dataclasses.replace(setup.server, staff_token=STAFF)
        client = TestClient(create_app(settings, station_factory))
        client.__enter__()
        clients.append(client)
        return XArmStation(client, holder[0], factory, policy)

    yield make
    for client in clients:
        client.__exit__(None, None, None)


def _twists(calls: list[SdkCall], after_s: float = -math.inf) -> list[list[float]]:
    return [c.args[0] for c in calls if c.name == "vc_set_cartesian_velocity" and c.t_s >= after_s]


def _moving(twists: list[list[float]]) -> list[list[float]]:
    return [t for t in twists if any(t)]


def test_an_episode_over_rest_records_what_the_arm_was_sent(make_station: Callable[..., XArmStation]) -> None:
    xarm = make_station()
    assert xarm.state()["hold_reason"] == "no episode running"
    assert xarm.start("ep-1").status_code == 200
    xarm.run_ticks(30)
    summary = xarm.stop()
    assert summary["reason"] == "stopped" and summary["n_ticks"] >= 30
    episode = xarm.episode("ep-1")
    assert episode.footer is not None and episode.footer.reason == "stopped"
    assert episode.n_ticks == summary["n_ticks"]
    assert episode.header.metadata["adapter"] == "xarm6"
    assert episode.observation["robot0_joint_pos"].shape == (episode.n_ticks, 6)
    executed = episode.columns["executed_action"]  # (T, 7)
    assert bool(episode.columns["policy_available"][5:].all())
    np.testing.assert_allclose(executed[5:, 0], 0.5)
    # Each recorded command is one velocity the fake received, in order (holds send zeros).
    sent = np.asarray(_moving(_twists(xarm.api.calls)))  # (n, 6) mm/s, rad/s
    scale = np.array([MAX_LINEAR_MM_S] * 3 + [MAX_ANGULAR_RAD_S] * 3)
    recorded = executed[np.any(executed[:, :6] != 0, axis=1), :6] * scale
    np.testing.assert_allclose(sent[: len(recorded)], recorded)
    x, t = episode.observation["robot0_eef_pos"][:, 0], episode.columns["t_monotonic_s"]
    assert x[-1] - x[5] == pytest.approx(0.05 * (t[-1] - t[5]), abs=0.005)  # 0.5 of 100 mm/s


def test_a_controller_error_holds_says_why_and_ends_the_episode(
    make_station: Callable[..., XArmStation],
) -> None:
    xarm = make_station()
    assert xarm.start("ep-error").status_code == 200
    xarm.run_ticks(10)
    t_error = xarm.api.raise_error(22)  # from the report thread: a self-collision
    position = xarm.api.position_mm  # the controller stopped the arm here
    state = xarm.wait(lambda s: s["episode_state"] == "idle")
    assert "xArm controller error 22 (Self-Collision Error)" in state["hold_reason"] and state["holding"]
    episode = xarm.episode("ep-error")
    assert episode.footer is not None and episode.footer.reason == "adapter_fault"
    # The report reaches the adapter just after the controller stops, so one command already under
    # way may still be sent (the controller refuses it); after that, only zero velocities.
    assert len(_moving(_twists(xarm.api.calls, after_s=t_error))) <= 1
    time.sleep(0.3)
    np.testing.assert_array_equal(xarm.api.position_mm, position)
    # The next episode's reset clears the error and the arm moves again.
    assert xarm.start("ep-after-error").status_code == 200
    xarm.run_ticks(10)
    assert xarm.state()["hold_reason"] == "" and xarm.api.error_code == 0
    assert xarm.api.position_mm[0] > position[0]


def test_a_lost_link_holds_then_reconnects_and_recovers(make_station: Callable[..., XArmStation]) -> None:
    xarm = make_station(xarm="reconnect_attempts = 1\nreconnect_delay_s = 0.05\n")
    assert xarm.start("ep-link").status_code == 200
    xarm.run_ticks(10)
    opened = xarm.factory.n_opened
    xarm.api.drop_connection(cable_out=True)
    state = xarm.wait(lambda s: s["episode_state"] == "idle")
    assert "connection is lost and 1 reconnect attempt(s) failed" in state["hold_reason"]
    assert xarm.factory.n_opened > opened  # the loop tried to reconnect on its own
    episode = xarm.episode("ep-link")
    assert episode.footer is not None and episode.footer.reason == "adapter_fault"
    refused = xarm.start("ep-cable-out")
    assert refused.status_code == 409 and "connect socket failed" in refused.json()["detail"]
    xarm.api.restore_connection()
    assert xarm.start("ep-cable-back").status_code == 200
    before = xarm.api.position_mm
    xarm.run_ticks(10)
    assert xarm.api.connected and xarm.api.arm.fence_on and xarm.api.mode == 5  # configured afresh
    assert xarm.api.position_mm[0] > before[0]
    assert xarm.stop()["n_ticks"] >= 10


def test_the_emergency_stop_holds_until_cleared(make_station: Callable[..., XArmStation]) -> None:
    xarm = make_station()
    assert xarm.start("ep-estop").status_code == 200
    xarm.run_ticks(10)
    reply = xarm.client.post("/api/station/emergency-stop", headers=HEADERS)
    assert reply.status_code == 200
    t_stop = xarm.api.clock()
    state = xarm.wait(lambda s: s["episode_state"] == "estopped")
    assert state["hold_reason"] == "emergency stop"
    assert xarm.api.state == 4 and "emergency_stop" in xarm.api.call_names()
    episode = xarm.episode("ep-estop")
    assert episode.footer is not None and episode.footer.reason == "emergency_stop"
    refused = xarm.start("ep-refused")
    assert refused.status_code == 409 and "emergency stop is active" in refused.json()["detail"]
    position = xarm.api.position_mm
    time.sleep(0.3)
    np.testing.assert_array_equal(xarm.api.position_mm, position)
    assert not _moving(_twists(xarm.api.calls, after_s=t_stop))
    assert xarm.client.post("/api/station/emergency-stop/clear", headers=HEADERS).status_code == 200
    assert xarm.start("ep-cleared").status_code == 200
    xarm.run_ticks(10)
    assert xarm.api.position_mm[0] > position[0]


def test_the_estop_button_refuses_a_new_episode_until_released(
    make_station: Callable[..., XArmStation],
) -> None:
    xarm = make_station()
    assert xarm.start("ep-button").status_code == 200
    xarm.run_ticks(10)
    xarm.api.press_estop_button()
    state = xarm.wait(lambda s: s["episode_state"] == "idle")
    assert "xArm controller error 1 (The Emergency Stop Button" in state["hold_reason"]
    refused = xarm.start("ep-pressed")
    assert refused.status_code == 409 and "release the e-stop button" in refused.json()["detail"]
    xarm.api.release_estop_button()
    assert xarm.start("ep-released").status_code == 200
    xarm.run_ticks(5)


def test_a_command_outside_the_box_is_clamped_at_its_face(make_station: Callable[..., XArmStation]) -> None:
    face_m = 0.45  # the fake starts at x = 0.40 m; the policy pushes +x at full speed
    xarm = make_station(
        direction=(1.0, 0, 0, 0, 0, 0, -1.0), xarm=f"workspace_max_m = [{face_m}, 0.35, 0.50]\n"
    )
    assert xarm.start("ep-fence").status_code == 200
    xarm.run_ticks(45)  # 0.05 m at 100 mm/s takes 15 ticks
    assert xarm.state()["episode_state"] == "running"
    summary = xarm.stop()
    episode = xarm.episode("ep-fence")
    x = episode.observation["robot0_eef_pos"][:, 0]
    assert x.max() <= face_m + 0.002 and x[-1] == pytest.approx(face_m, abs=0.002)
    executed, asked = episode.columns["executed_action"], episode.columns["policy_action"]
    at_face = x >= face_m - 1e-6
    assert at_face.sum() >= 15 and np.all(asked[at_face, 0] == 1.0) and np.all(executed[at_face, 0] == 0.0)
    assert xarm.api.error_code == 0 and summary["reason"] == "stopped"  # the controller fence never tripped
    sent_x = [t[0] for t in _twists(xarm.api.calls)]
    assert max(sent_x) <= MAX_LINEAR_MM_S and sent_x[-1] == 0.0


def test_the_speed_caps_hold_for_diagonal_commands(make_station: Callable[..., XArmStation]) -> None:
    xarm = make_station(direction=(1.0, 1.0, 1.0, 1.0, -1.0, 1.0, -1.0))
    assert xarm.start("ep-speed").status_code == 200
    xarm.run_ticks(30)
    xarm.stop()
    twists = np.asarray(_moving(_twists(xarm.api.calls)))  # (n, 6)
    assert len(twists) >= 30
    assert np.linalg.norm(twists[:, :3], axis=1).max() <= MAX_LINEAR_MM_S + 1e-9
    assert np.linalg.norm(twists[:, 3:], axis=1).max() <= MAX_ANGULAR_RAD_S + 1e-9
    episode = xarm.episode("ep-speed")
    assert np.linalg.norm(episode.columns["executed_action"][:, :3], axis=1).max() <= 1.0 + 1e-9
    position, t = episode.observation["robot0_eef_pos"], episode.columns["t_monotonic_s"]
    speed_mm_s = 1000.0 * np.linalg.norm(position[-1] - position[5]) / (t[-1] - t[5])
    assert 0.8 * MAX_LINEAR_MM_S <= speed_mm_s <= 1.05 * MAX_LINEAR_MM_S


def test_a_teleoperated_episode_on_the_hold_still_policy(make_station: Callable[..., XArmStation]) -> None:
    """The bring-up's first teleop episode: mode teleop, policy scripted (the arm holds still)."""
    xarm = make_station(direction=None, mode="teleop")
    assert xarm.policy.spec.name == "hold_still"
    token = xarm.client.app.state.auth.create_operator_session("station-1", ttl_s=600, label="op").token  # type: ignore[attr-defined]
    with xarm.client.websocket_connect(f"/ws/operator?token={token}") as ws:
        ws.send_bytes(encode(OperatorCommand(OperatorAction.CLAIM)))
        recv_until(ws, Ack)
        assert xarm.start("ep-teleop").status_code == 200
        xarm.run_ticks(3)
        start = xarm.api.position_mm
        for seq in range(30):  # 1 s of +y at 0.6 of 100 mm/s
            ws.send_bytes(encode(OperatorInput(seq=seq, twist=(0.0, 0.6, 0.0, 0.0, 0.0, 0.0))))
            time.sleep(1 / 30)
        moved = xarm.api.position_mm - start
    summary = xarm.stop()
    assert summary["policy_unavailable_ticks"] <= 1, summary  # the chunks cover the ticks: no holds
    assert 40.0 <= moved[1] <= 75.0 and abs(moved[0]) < 1.0 and abs(moved[2]) < 1.0, moved
    episode = xarm.episode("ep-teleop")
    human = episode.columns["human_present"]
    np.testing.assert_allclose(episode.columns["executed_action"][human, 1], 0.6)
