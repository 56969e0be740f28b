"""Station files: every example loads; bad files are refused in one line naming the key, before
anything starts; precedence default < file < flag; the fake station serves ``/healthz``."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from server.cli.main import main
from server.cli.serve_args import ServeCommand, UpCommand, parse_station_command
from server.cli.station_build import build_adapter
from server.cli.station_file import StationFileError, load_station_file, read_station_file
from server.cli.station_setup import DEFAULT_STATION, StationSetupError, WorkerLink, checked
from server.core.arbitration import TrainingTarget

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples" / "stations").glob("*.toml"))


def _write(tmp_path: Path, text: str, name: str = "station.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_every_example_loads_and_builds_its_adapter(path: Path) -> None:
    setup = load_station_file(path)
    adapter = build_adapter(setup)
    if setup.adapter in ("fake", "xarm_fake"):  # no simulator or hardware needed: connect it
        with adapter:
            assert adapter.observe()


def test_the_examples_exist() -> None:
    assert {p.name for p in EXAMPLES} >= {"sim_lift.toml", "fake.toml", "xarm_fake.toml"}


def test_sim_lift_example_is_the_built_in_default() -> None:
    assert load_station_file(ROOT / "examples/stations/sim_lift.toml") == checked(DEFAULT_STATION)


def test_file_values_reach_the_nested_configs(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        'adapter = "fake"\npolicy = "scripted"\nmode = "teleop"\nport = 9001\n'
        '[arbitration]\nbeta = 7.5\ntraining_target = "human"\n'
        '[arbitration.groups]\nnames = ["xyz", "rot"]\nindices = [[0, 1, 2], [3, 4, 5]]\n'
        "[loop]\ncontrol_rate_hz = 20\n[fake]\ncontrol_rate_hz = 20.0\n"
        "[operator]\ndeadman_s = 0.5\n[mujoco.env_kwargs]\nhard_reset = false\n",
    )
    setup = load_station_file(path)
    station = setup.station
    assert (station.mode, setup.server.port, station.arbitration.beta) == ("teleop", 9001, 7.5)
    assert station.arbitration.training_target is TrainingTarget.HUMAN
    assert station.arbitration.groups.indices == ((0, 1, 2), (3, 4, 5))
    assert list(station.arbitration.groups.group_of) == [0, 0, 0, 1, 1, 1, -1]  # recomputed
    assert station.loop.control_rate_hz == 20.0 and station.operator.deadman_s == 0.5
    assert setup.mujoco.env_kwargs == {"hard_reset": False}


def _refusal(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str) -> str:
    """``serve --station FILE`` exits 2 with one line on stderr, before anything starts."""
    var_dir = tmp_path / "var"
    path = _write(tmp_path, f'var_dir = "{var_dir}"\n{text}')
    assert main(["serve", "--station", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"{path}: ")
    assert not var_dir.exists()  # nothing started: not even the staff token was written
    return err.strip()


def test_unknown_key_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _refusal(tmp_path, capsys, "[loop]\ncontrol_rate = 30.0\n")
    assert ": loop.control_rate: unknown key; valid here: control_rate_hz," in err


def test_a_string_for_the_rate_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _refusal(tmp_path, capsys, '[loop]\ncontrol_rate_hz = "fast"\n')
    assert err.endswith(": loop.control_rate_hz: must be a number, got 'fast' (a string)")


def test_a_negative_rate_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _refusal(tmp_path, capsys, "[loop]\ncontrol_rate_hz = -3\n")
    assert err.endswith(": loop.control_rate_hz: must be a positive finite number, got -3.0")


def test_a_missing_worker_url_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _refusal(tmp_path, capsys, 'policy = "worker"\n[worker]\napi_key_env = "LAB_WORKER_KEY"\n')
    assert ": worker.url: required when policy is 'worker'" in err


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('mode = "nope"\n', "mode: unknown arbitration mode 'nope'; valid: autonomous, blendagger"),
        ("[arbitration]\nema_lambda = 1.5\n", "arbitration.ema_lambda: must be in [0, 1), got 1.5"),
        ("[loop]\nrealtime = 1\n", "loop.realtime: must be true or false, got 1 (an integer)"),
        ("[mujoco]\nworkspace_min_m = [0.1, 0.2]\n", "mujoco.workspace_min_m: must hold 3 values, got 2"),
        ('[arbitration]\ntraining_target = "policy"\n', "arbitration.training_target: must be one of"),
        ('adapter = "ur5"\n', "adapter: must be one of 'mujoco', 'fake', 'xarm', 'xarm_fake'; got 'ur5'"),
        ('staff_token = "x"\n', "staff_token: a secret is not kept in a station file"),
        ('[worker]\napi_key = "x"\n', "worker.api_key: a secret is not kept in a station file"),
        ("loop = 3\n", "loop: must be a table, got 3 (an integer)"),
        ('[mujoco]\ntask = "door"\n[worker]\nurl = "ws://h:1"\n', "operator.default_task: 'lift' differs"),
        ('adapter = "xarm"\n[worker]\nurl = "ws://h:1"\n', "xarm.ip: required for adapter 'xarm'"),
        (
            'adapter = "fake"\npolicy = "scripted"\n[loop]\ncontrol_rate_hz = 10\n',
            "loop.control_rate_hz: 10.0 Hz",
        ),
        ("x = [\n", "not valid TOML"),
    ],
)
def test_other_bad_values_name_their_key(tmp_path: Path, text: str, key: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(StationFileError) as caught:
        load_station_file(path)
    assert str(caught.value).startswith(f"{path}: {key}"), caught.value
    assert "\n" not in str(caught.value)


def test_precedence_default_then_file_then_flag(tmp_path: Path) -> None:
    fake = str(ROOT / "examples/stations/fake.toml")
    from_file = parse_station_command(ServeCommand, ["--station", fake], "serve").setup
    assert from_file.adapter == "fake" and from_file.server.var_dir == Path("var/fake")  # file
    assert from_file.server.host == "127.0.0.1" and from_file.station.loop.spin_s == 0.001  # defaults
    flags = ["--station", fake, "--mode", "hg_dagger", "--port", "9100", "--broker.request-timeout-s", "0.5"]
    flagged = parse_station_command(ServeCommand, flags, "serve").setup
    assert (flagged.station.mode, flagged.server.port, flagged.station.broker.request_timeout_s) == (
        "hg_dagger",
        9100,
        0.5,
    )
    assert flagged.server.var_dir == Path("var/fake")  # the file's value stays where no flag says
    # A flag can supply what the file lacks: the merged setup is what is checked.
    no_url = _write(tmp_path, 'adapter = "fake"\n')
    with pytest.raises(StationFileError, match=r"worker\.url: required"):
        parse_station_command(ServeCommand, ["--station", str(no_url)], "serve")
    merged = parse_station_command(ServeCommand, ["--station", str(no_url), "--worker.url", "ws://h:1"], "s")
    assert merged.setup.worker.url == "ws://h:1"
    # up serves the worker it starts.
    up = parse_station_command(UpCommand, ["--station", str(no_url), "--worker-port", "8999"], "up")
    assert up.setup.worker.url == "ws://127.0.0.1:8999"
    # Without a file: today's default station, MuJoCo Lift.
    default = parse_station_command(ServeCommand, [], "serve").setup
    assert default == checked(DEFAULT_STATION) and default.mujoco.task == "lift"
    shorthand = parse_station_command(ServeCommand, ["--task", "door"], "serve").setup
    assert shorthand.mujoco.task == shorthand.station.operator.default_task == "door"


def test_a_bad_flag_value_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    fake = str(ROOT / "examples/stations/fake.toml")
    assert main(["serve", "--station", fake, "--loop.control-rate-hz", "-3"]) == 2
    err = " ".join(capsys.readouterr().err.split())  # tyro wraps its message to the terminal
    assert "control_rate_hz must be a positive finite number, got -3.0" in err
    assert main(["serve", "--no-such-flag"]) == 2


def test_worker_api_key_comes_from_a_file_or_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    key_file = _write(tmp_path, "s3cret-key\n", "worker.key")
    assert WorkerLink(api_key_file=key_file).api_key() == "s3cret-key"
    monkeypatch.setenv("LAB_WORKER_KEY", "from-env")
    assert WorkerLink(api_key_env="LAB_WORKER_KEY").api_key() == "from-env"
    monkeypatch.delenv("LAB_WORKER_KEY")
    assert WorkerLink(api_key_env="LAB_WORKER_KEY").api_key() is None
    with pytest.raises(StationSetupError, match=r"worker\.api_key_file: cannot be read"):
        WorkerLink(api_key_file=tmp_path / "missing.key").api_key()
    with pytest.raises(StationSetupError, match=r"worker\.api_key_file: .* holds no key"):
        WorkerLink(api_key_file=_write(tmp_path, "\n", "empty.key")).api_key()
    path = _write(tmp_path, f'[worker]\nurl = "ws://h:1"\napi_key_file = "{key_file}"\n')
    assert read_station_file(path).worker.api_key() == "s3cret-key"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_healthy(url: str, process: subprocess.Popen[bytes], timeout_s: float) -> dict[str, object]:
    import json

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert process.poll() is None, "the server exited"
        try:
            with urllib.request.urlopen(url, timeout=2.0) as reply:
                body: dict[str, object] = json.loads(reply.read())
                if body.get("status") == "ok":
                    return body
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.3)
    raise AssertionError(f"{url} was not healthy within {timeout_s} s")


def serve_until_healthy(
    argv: list[str], tmp_path: Path, env: dict[str, str] | None = None
) -> dict[str, object]:
    """``blendagger serve ARGV`` in a subprocess until ``/healthz`` says ok; then stopped."""
    port = _free_port()
    command = [sys.executable, "-m", "server.cli.main", "serve", *argv, "--port", str(port)]
    command += ["--var-dir", str(tmp_path / "var"), "--recorder-dir", str(tmp_path / "var/episodes")]
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    try:
        return _wait_healthy(f"http://127.0.0.1:{port}/healthz", process, timeout_s=120.0)
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{log.read_text(errors='replace')[-3000:]}") from None
    finally:
        process.terminate()
        try:
            process.wait(timeout=20.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10.0)


def test_the_fake_station_serves(tmp_path: Path) -> None:
    health = serve_until_healthy(["--station", "examples/stations/fake.toml"], tmp_path)
    assert health["policy_connected"] is True and health["mode"] == "blendagger"
    assert (tmp_path / "var" / "staff_token").exists()


@pytest.mark.slow
def test_the_sim_lift_station_serves_with_a_worker(tmp_path: Path) -> None:
    """sim_lift.toml as written, on a real worker process (a tiny checkpoint) that needs a key."""
    pytest.importorskip("robosuite")
    pytest.importorskip("torch")
    from robot_adapters.demos import record_demos

    record_demos("lift", 2, tmp_path / "demos", seed=0)
    train = [sys.executable, "-m", "server.cli.main", "train", "--data-dirs", str(tmp_path / "demos")]
    train += ["--output-dir", str(tmp_path / "ckpt"), "--num-steps", "20", "--no-progress"]
    result = subprocess.run(train, capture_output=True, text=True, check=False, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-3000:]
    env = dict(os.environ, BLENDAGGER_WORKER_API_KEY="sim-lift-test-key-0123456789")
    worker_port = _free_port()
    worker_cmd = [sys.executable, "-m", "server.cli.main", "worker", "--checkpoint", str(tmp_path / "ckpt")]
    with open(tmp_path / "worker.log", "wb") as log:
        worker = subprocess.Popen(
            [*worker_cmd, "--port", str(worker_port), "--infer-threads", "1"], stdout=log, stderr=log, env=env
        )
    try:
        flags = [
            "--station",
            "examples/stations/sim_lift.toml",
            "--worker.url",
            f"ws://127.0.0.1:{worker_port}",
        ]
        flags += ["--no-scene-view", "--loop.realtime-priority", "None"]  # a test takes no RT priority
        health = serve_until_healthy(flags, tmp_path, env=env)
        assert health["policy_connected"] is True
    finally:
        worker.terminate()
        worker.wait(timeout=20.0)
