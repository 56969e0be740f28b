"""Write the fixture bytes the JavaScript tests compare against (``tests/js/fixtures/``).

Frames come from ``server.core.protocol.encode``, so the page's msgpack encoder is checked against
the Python protocol byte for byte. The SpaceMouse reports are byte layouts of 3Dconnexion HID
input reports (report id 1/2: three int16 LE; id 1 with 12 bytes: six axes; id 3: button
bitmask), built here from known axis values because no device is attached to CI.

Run ``python tests/js/make_fixtures.py`` after changing the protocol; ``test_fixtures.py``
fails while the committed files are stale.
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from server.core import protocol

FIXTURE_DIR = Path(__file__).resolve().parent / "fixtures"

_INPUTS: tuple[dict[str, Any], ...] = (
    {"seq": 0, "twist": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]},
    {
        "seq": 1,
        "twist": [1.0, -1.0, 0.5, -0.25, 0.125, 0.0],
        "gripper": 1.0,
        "gripper_active": True,
        "client_time_ms": 1765576800123.456,
    },
    {"seq": 300, "twist": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], "gripper": -1.0, "client_time_ms": 12.5},
    {"seq": 70000, "twist": [-0.7071067811865476, 0.0, 0.0, 0.0, 0.0, 1.0], "client_time_ms": 1e-3},
    {"seq": 2**32 + 5, "twist": [0.0, 0.0, -1.0, 0.0, 0.0, 0.0]},
)


def _snapshot() -> protocol.StateSnapshot:
    return protocol.StateSnapshot(
        tick=1234,
        time_s=41.1,
        mode="blendagger",
        episode_state="running",
        group_names=("xy", "z", "rot"),
        alpha=(0.25, 1.0, 0.999),
        alpha_target=(0.0, 1.0, 1.0),
        similarity=(-0.5, 1.0, 1.0),
        magnitude=(0.9, 0.0, 0.0),
        intervening=(True, False, False),
        confidence=0.8,
        holding=False,
        hold_reason="",
        controller="operator-7",
        you_control=True,
        last_input_seq=99,
        ee_position=(0.1, -0.2, 1.05),
        human_command=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        executed_command=(0.6, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0),
        planned_path=((0.1, -0.2, 1.05), (0.11, -0.2, 1.04)),
        latencies_ms={"tick": 1.5, "infer": 12.0},
        overruns=2,
        server_time_ms=1765576800000.5,
    )


def _reports() -> list[dict[str, Any]]:
    def int16s(*values: int) -> str:
        return struct.pack(f"<{len(values)}h", *values).hex()

    return [
        {"name": "translation", "report_id": 1, "hex": int16s(350, -175, 0), "raw": [350, -175, 0]},
        {"name": "rotation", "report_id": 2, "hex": int16s(-350, 35, 700), "raw": [-350, 35, 700]},
        {
            "name": "six_axes",
            "report_id": 1,
            "hex": int16s(10, 20, -30, 40, -50, 60),
            "raw": [10, 20, -30, 40, -50, 60],
        },
        {"name": "buttons_left", "report_id": 3, "hex": "0100", "buttons": 1},
        {"name": "buttons_both", "report_id": 3, "hex": "0300", "buttons": 3},
        {"name": "buttons_none", "report_id": 3, "hex": "0000", "buttons": 0},
        {"name": "unknown_id", "report_id": 23, "hex": "ff00", "ignored": True},
    ]


def _episode_bytes() -> tuple[bytes, dict[str, Any]]:
    """A small episode written by the Python writer (two tick blocks and a footer)."""
    import tempfile

    from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
    from server.core.episode_writer import EpisodeWriter

    header = EpisodeHeader(
        episode_id="fixture",
        source=EpisodeSource.COLLECTION,
        task="lift",
        mode="blendagger",
        action_dim=7,
        group_names=("xy", "z", "rot"),
        observation_shapes={"robot0_eef_pos": (3,)},
        control_rate_hz=30.0,
        seed=3,
        created_unix_s=1765576800.0,
    )
    alphas = [[1.0, 1.0, 1.0], [0.5, 1.0, 1.0], [0.25, 1.0, 0.9], [0.125, 1.0, 1.0], [0.5625, 1.0, 1.0]]
    zeros = np.zeros(7)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fixture.episode"
        writer = EpisodeWriter(path, header)
        for t, alpha in enumerate(alphas):
            intervening = np.array([a < 1.0 for a in alpha])
            writer.append(
                TickRecord(
                    tick=t,
                    t_monotonic_s=t / 30.0,
                    t_wall_s=1765576800.0 + t / 30.0,
                    observation={"robot0_eef_pos": np.array([0.1 * t, 0.0, 1.0])},
                    human_action=zeros,
                    human_present=bool(intervening.any()),
                    policy_action=zeros,
                    policy_available=True,
                    blended_action=zeros,
                    executed_action=zeros,
                    training_target=zeros,
                    similarity=np.ones(3),
                    magnitude=np.zeros(3),
                    alpha_target=np.array(alpha),
                    alpha=np.array(alpha),
                    intervening=intervening,
                    confidence=0.75,
                )
            )
            if t == 2:
                writer.flush(now_s=0.0)
        writer.close(
            EpisodeFooter(n_ticks=len(alphas), ended_unix_s=1765576801.0, reason="success", success=True)
        )
        data = path.read_bytes()
    return data, {"alpha": alphas, "n_ticks": len(alphas), "reason": "success"}


def _dump(obj: object) -> str:
    return json.dumps(obj, indent=1, sort_keys=True) + "\n"


def build_fixtures() -> dict[str, str]:
    """File name -> exact file text."""
    inputs = []
    for args in _INPUTS:
        message = protocol.OperatorInput(**{**args, "twist": tuple(args["twist"])})
        inputs.append({"args": args, "hex": protocol.encode(message).hex()})
    commands = [
        {
            "action": action.value,
            "client_time_ms": 1000.25,
            "hex": protocol.encode(protocol.OperatorCommand(action=action, client_time_ms=1000.25)).hex(),
        }
        for action in protocol.OperatorAction
    ]
    snapshot = _snapshot()
    error = protocol.ErrorMessage(code=protocol.ErrorCode.UNAUTHORIZED, message="bad token", fatal=True)
    frames = {
        "protocol_version": protocol.PROTOCOL_VERSION,
        "operator_input": inputs,
        "operator_command": commands,
        "state": {"hex": protocol.encode(snapshot).hex()},
        "error": {"hex": protocol.encode(error).hex()},
    }
    episode, expected = _episode_bytes()
    return {
        "protocol_frames.json": _dump(frames),
        "spacemouse_reports.json": _dump(_reports()),
        "episode_small.json": _dump({"hex": episode.hex(), "expected": expected}),
    }


def main() -> int:
    FIXTURE_DIR.mkdir(parents=True, exist_ok=True)
    for name, text in build_fixtures().items():
        (FIXTURE_DIR / name).write_text(text)
        print(f"wrote {FIXTURE_DIR / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
