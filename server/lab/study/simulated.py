"""A simulated participant: takes a whole study through the participant REST API and the operator
websocket, exactly as the browser page does (docs/user-study.md).

Driving: a :class:`Driver` turns the station's latest snapshot into ``OperatorInput`` (a
simulated person of ``robot_adapters.operator_model``, or the older
``robot_adapters.simulated_operator``, through :class:`OperatorDriver`), streamed at the control
rate over ``/ws/operator``. A trial ends when the person sees the task done (``Driver.task_done``:
they press "done") or after ``max_trial_s`` (they give up); the server records the outcome.
Questionnaires are answered plausibly and seeded: a per-participant tendency plus noise,
consistent within a scale (reverse-coded items answered reversed), TLX comparisons that follow
the ratings. These answers are generated, not measured: they carry no effect of the method.
Deterministic for a seed apart from the timing of the real-time loop.
"""

from __future__ import annotations

import dataclasses
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import httpx
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.analysis.questionnaires import TLX_IDS
from server.core.protocol import OperatorAction, OperatorCommand, OperatorInput, StateSnapshot, decode, encode


class Driver(Protocol):
    """What the simulated person's hands do: the next input for the latest snapshot."""

    def reset(self, seed: int) -> None: ...

    def step(self, snapshot: StateSnapshot | None) -> OperatorInput: ...

    def task_done(self) -> bool:
        """Whether the person sees the task done (then they end the trial)."""
        ...


class OperatorDriver:
    """A simulated operator (``robot_adapters.operator_model.SimulatedPerson`` or
    ``robot_adapters.simulated_operator.SimulatedOperator``) as a Driver: it sees the executed
    command of the snapshot, as it would see the robot move. ``expert``: a planner to reset with
    each trial (the older operator reads one; the v2 person resets its own plan). ``task_done``:
    what the person sees of the task (None: never done, the trial runs to ``max_trial_s``)."""

    def __init__(
        self, operator: Any, expert: Any = None, task_done: Callable[[], bool] | None = None
    ) -> None:
        self.operator = operator
        self.expert = expert
        self._task_done = task_done

    def reset(self, seed: int) -> None:
        if self.expert is not None:
            self.expert.reset()
        self.operator.reset(seed)

    def task_done(self) -> bool:
        return self._task_done is not None and self._task_done()

    def step(self, snapshot: StateSnapshot | None) -> OperatorInput:
        import numpy as np

        executed = (
            np.zeros(7)
            if snapshot is None or not snapshot.executed_command
            else np.asarray(snapshot.executed_command)
        )
        value: OperatorInput = self.operator.step(executed)
        return value


@dataclass(frozen=True)
class SimulatedParticipantConfig:
    seed: int = 0
    age: int = 28
    robotics_experience: int = 1
    arm_control_experience: int = 1
    device: str = "spacemouse"
    rate_hz: float = 30.0
    max_trial_s: float = 20.0  # the person stops a trial after this (the server's timeout may be shorter)


class SimulatedParticipant:
    def __init__(self, base_url: str, token: str, driver: Driver, config: SimulatedParticipantConfig) -> None:
        self.http = httpx.Client(
            base_url=base_url, headers={"Authorization": f"Bearer {token}"}, timeout=60.0
        )
        self.ws_base = base_url.replace("http", "ws", 1)
        self.driver = driver
        self.config = config
        self.rng = random.Random(config.seed)
        self.tendency = self.rng.uniform(-1.0, 1.0)  # this person's answers lean up or down
        self._seq = 0

    def _ok(self, response: httpx.Response) -> Any:
        if response.status_code >= 400:
            raise RuntimeError(
                f"{response.request.method} {response.request.url.path}: "
                f"{response.status_code} {response.text}"
            )
        return response.json()

    def run(self) -> dict[str, Any]:
        """Take the study from wherever this participant stands to done; returns the last state."""
        state = self._ok(self.http.get("/api/participant/state"))
        while state["step"] != "done":
            match state["step"]:
                case "consent":
                    demographics = {"age": self.config.age,
                                    "gender": self.rng.choice(["female", "male", "non_binary"]),
                                    "robotics_experience": self.config.robotics_experience,
                                    "arm_control_experience": self.config.arm_control_experience}  # fmt: skip
                    body = {
                        "consent_version": state["consent"]["version"],
                        "agree": True,
                        "demographics": demographics,
                    }
                    state = self._ok(self.http.post("/api/participant/consent", json=body))
                case "device_check":
                    state = self._ok(
                        self.http.post("/api/participant/device", json={"device": self.config.device})
                    )
                case "practice" | "trials":
                    state = self._drive_set(state)
                case "questionnaire":
                    spec = self._ok(self.http.get("/api/participant/questionnaire"))
                    state = self._ok(
                        self.http.post("/api/participant/questionnaire", json=self.answers(spec))
                    )
                case "paused":
                    time.sleep(1.0)
                    state = self._ok(self.http.get("/api/participant/state"))
                case other:
                    raise RuntimeError(f"the simulated participant cannot continue at step {other!r}")
        self.http.close()
        return dict(state)

    def _drive_set(self, state: dict[str, Any]) -> dict[str, Any]:
        link = self._ok(self.http.post("/api/participant/session"))
        with connect(self.ws_base + link["ws_url"], max_size=2**22, open_timeout=10) as ws:
            latest: list[StateSnapshot | None] = [None]
            stop = threading.Event()
            reader = threading.Thread(target=self._read, args=(ws, latest, stop), daemon=True)
            reader.start()
            ws.send(encode(OperatorCommand(action=OperatorAction.CLAIM)))
            self._seq = 0  # per connection: the station drops inputs whose seq goes backwards
            try:
                while state["step"] in ("practice", "trials"):
                    if state["set"]["n_trials"] == 0:  # device practice: a moment of free driving
                        self._stream(ws, latest, 1.0, watch_task=False)
                        state = self._ok(self.http.post("/api/participant/practice/finish"))
                        continue
                    trial = self._ok(self.http.post("/api/participant/trials"))
                    self.driver.reset(
                        self.config.seed * 1000 + trial["set_position"] * 50 + trial["trial_index"]
                    )
                    done = self._stream(ws, latest, min(self.config.max_trial_s, trial["timeout_s"]))
                    outcome = "done" if done else "gave_up"
                    stop_url = f"/api/participant/trials/{trial['id']}/stop"
                    response = self.http.post(stop_url, json={"outcome": outcome})
                    if response.status_code != 409:  # 409: the server's timeout ended it first
                        self._ok(response)
                    state = self._ok(self.http.get("/api/participant/state"))
            finally:
                stop.set()
        return state

    def _stream(
        self, ws: Any, latest: list[StateSnapshot | None], seconds: float, *, watch_task: bool = True
    ) -> bool:
        """Drive for up to ``seconds``; True when the person saw the task done first."""
        period_s = 1.0 / self.config.rate_hz
        end_s = time.monotonic() + seconds
        next_s = time.monotonic()
        while time.monotonic() < end_s:
            if watch_task and self.driver.task_done():
                return True
            value = self.driver.step(latest[0])
            ws.send(encode(dataclasses.replace(value, seq=self._seq)))
            self._seq += 1
            next_s += period_s
            time.sleep(max(0.0, next_s - time.monotonic()))
        return False

    @staticmethod
    def _read(ws: Any, latest: list[StateSnapshot | None], stop: threading.Event) -> None:
        try:
            while not stop.is_set():
                message = decode(ws.recv())
                if isinstance(message, StateSnapshot):
                    latest[0] = message
        except (ConnectionClosed, OSError, TypeError, ValueError):
            return

    def answers(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Plausible, seeded answers: a lean per person, noise per item, reverse items reversed."""
        body: dict[str, Any] = {}
        if spec.get("tlx"):
            ratings = {
                k: int(min(100, max(0, round(self.rng.gauss(45 + 15 * self.tendency, 18) / 5) * 5)))
                for k in TLX_IDS
            }
            pairwise = []
            for a, b in spec["tlx"]["pairs"]:
                p_a = 0.5 + (ratings[a] - ratings[b]) / 200
                pairwise.append({"pair": [a, b], "chosen": a if self.rng.random() < p_a else b})
            body["tlx"] = {"ratings": ratings, "pairwise": pairwise}
        likert: dict[str, int] = {}
        for scale in spec.get("likert", []):
            centre = (scale["min"] + scale["max"]) / 2 + 1.5 * self.tendency + self.rng.gauss(0, 0.7)
            for item in scale["items"]:
                value = centre + self.rng.gauss(0, 0.8)
                if item["reverse"]:
                    value = scale["min"] + scale["max"] - value
                likert[item["id"]] = int(min(scale["max"], max(scale["min"], round(value))))
        body["likert"] = likert
        body["items"] = {i["id"]: self.rng.randint(i["min"], i["max"]) for i in spec.get("items", [])}
        return body
