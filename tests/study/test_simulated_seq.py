"""A simulated participant's input sequence numbers keep rising across the trials of one
connection: the station drops an input whose seq goes backwards (``STALE_SEQ``), so a restart at
0 in a set's second trial would silently make it an autonomous run."""

from __future__ import annotations

from server.core.protocol import OperatorInput, StateSnapshot, decode
from server.lab.study.simulated import SimulatedParticipant, SimulatedParticipantConfig


class StillHands:
    def reset(self, seed: int) -> None:
        pass

    def step(self, snapshot: StateSnapshot | None) -> OperatorInput:
        return OperatorInput(seq=0, twist=(0.1, 0.0, 0.0, 0.0, 0.0, 0.0))

    def task_done(self) -> bool:
        return False


class Wire:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, frame: bytes) -> None:
        self.sent.append(frame)


def test_seq_rises_across_trials_of_one_connection() -> None:
    config = SimulatedParticipantConfig(rate_hz=200.0)
    participant = SimulatedParticipant("http://127.0.0.1:9", "token", StillHands(), config)
    wire = Wire()
    for _ in range(2):  # two trials on the same websocket
        assert participant._stream(wire, [None], 0.05) is False
    seqs = [message.seq for message in map(decode, wire.sent) if isinstance(message, OperatorInput)]
    assert len(seqs) > 4 and seqs == sorted(set(seqs))
