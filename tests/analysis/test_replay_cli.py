"""``blendagger replay``: figures, tables, notes and one-line errors."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from server.cli.main import main
from tests.analysis.replay_fixtures import DistancePolicy, record_episode, write_v1_fixture
from tests.server.fakes import ScriptedPolicy


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("episodes")
    record_episode(folder, DistancePolicy(), "blend-0", seed=1)
    record_episode(folder, DistancePolicy(), "blend-1", seed=2)
    record_episode(folder, ScriptedPolicy(confidence=0.6), "gate-0", mode="hg_dagger")
    return folder


def test_replay_writes_a_figure_per_episode_and_a_table_per_mode(
    episodes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = ["replay", "--episodes", str(episodes), "--out", str(out), "--mode", "blendagger", "hg_dagger"]
    assert main([*argv, "--beta", "8", "--lambda", "0.6", "--confidence-percentiles", "5", "95"]) == 0
    printed = capsys.readouterr().out
    assert (
        "open-loop replay of 3 episodes (beta 8, lambda 0.6, the other parameters as each episode" in printed
    )
    assert "(each episode's recorded mode and parameters, C as recorded; 0 without recorded" in printed
    assert "max |delta alpha| vs recorded 0\n" in printed
    assert "percentiles 5-95" in printed
    for name in ("blend-0", "blend-1", "gate-0"):
        assert (out / f"replay_{name}.png").stat().st_size > 10_000
    for mode in ("blendagger", "hg_dagger"):
        with open(out / f"replay_{mode}.csv", encoding="utf-8") as file:
            rows = list(csv.reader(file))
        assert rows[0][4] == "open-loop replay: mean alpha during interventions"
        assert [r[0] for r in rows[1:]] == ["blend-0", "blend-1", "gate-0", "all"]
        assert {r[1] for r in rows[1:]} == {mode}
    report = (out / "replay.md").read_text(encoding="utf-8")
    assert report.startswith("# Counterfactual replay (open-loop)")
    assert "## Mode hg_dagger (open-loop replay; beta 8" in report
    assert "## Confidence C during and outside interventions" in report
    assert (out / "recorded.csv").exists()


def test_the_recorded_parameters_replay_faithfully(
    episodes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["replay", "--episodes", str(episodes), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    # default: the recorded modes and the recorded parameters: no change
    assert "blendagger: mean alpha during interventions" in printed
    assert "faithfulness check (each episode's recorded mode and parameters, C as recorded; " in printed
    assert "max |delta alpha| vs recorded 0\n" in printed
    assert main(["replay", "--episodes", str(episodes), "--out", str(out), "--delta", "0.6"]) == 0
    other = capsys.readouterr().out
    assert "max |delta alpha| vs recorded 0\n" in other  # the check always replays as recorded
    blend_line = next(line for line in other.splitlines() if line.startswith("blendagger: "))
    assert "vs recorded 0.0000;" not in blend_line  # not the recording's delta
    with open(out / "replay_hg_dagger.csv", encoding="utf-8") as file:
        by_episode = {r[0]: r for r in csv.reader(file)}
    assert float(by_episode["gate-0"][8]) == 0.0  # hg_dagger episode under hg_dagger
    assert float(by_episode["blend-0"][8]) > 0.0  # a blendagger episode under hg_dagger


def test_old_episodes_replay_with_c_as_recorded_and_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "old"
    folder.mkdir()
    write_v1_fixture(folder / "old.episode")
    out = tmp_path / "out"
    assert (
        main(["replay", "--episodes", str(folder), "--out", str(out), "--confidence-percentiles", "10", "90"])
        == 0
    )
    printed = capsys.readouterr().out
    assert "note: no knn_distance recorded" in printed and "C as recorded" in printed
    assert "re-normalising C needs episodes with the knn_distance column" in (out / "replay.md").read_text()
    assert (
        main(["replay", "--episodes", str(folder), "--out", str(out), "--confidence-bounds", "0.1", "0.5"])
        == 0
    )
    with open(out / "replay_blendagger.csv", encoding="utf-8") as file:
        rows = list(csv.reader(file))
    assert "no knn_distance recorded" in rows[1][-1]


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--mode", "blendr"], "unknown arbitration mode 'blendr'; valid: autonomous, blendagger"),
        (["--beta", "-1"], "beta must be a positive finite number, got -1.0"),
        (["--lambda", "1.5"], "ema_lambda must be in [0, 1), got 1.5"),
        (["--confidence-percentiles", "90", "10"], "confidence percentiles need 0 <= LO < HI <= 100"),
        (["--confidence-bounds", "2", "1"], "confidence bounds need low < high"),
        (
            ["--confidence-fit", "--confidence-bounds", "1", "2"],
            "choose at most one of --confidence-percentiles, --confidence-bounds, --confidence-fit",
        ),
    ],
)
def test_bad_flags_give_one_line_errors(
    episodes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    assert main(["replay", "--episodes", str(episodes), "--out", str(tmp_path / "o"), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("blendagger replay: ") and message in err
    assert err.count("\n") == 1


def test_a_missing_folder_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "--episodes", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err == f"blendagger replay: --episodes {tmp_path / 'nope'}: not a folder\n"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["replay", "--episodes", str(empty)]) == 2
    assert "no episode with ticks found" in capsys.readouterr().err


def test_the_faithfulness_check_uses_the_parameters_each_episode_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An episode recorded with beta 4, lambda 0.2 and deadzone 0.05 (not the paper's) replays
    exactly: the station writes its parameters into the header and replay reads them back."""
    import re

    from server.core.arbitration import ArbitrationConfig
    from server.core.arbitration_record import recorded_arbitration
    from server.core.episode_reader import read_episode

    folder = tmp_path / "episodes"
    unusual = ArbitrationConfig(beta=4.0, ema_lambda=0.2, deadzone=0.05)
    path = record_episode(folder, DistancePolicy(), "unusual-0", arbitration=unusual)
    assert recorded_arbitration(read_episode(path).header.metadata) == unusual
    capsys.readouterr()
    assert main(["replay", "--episodes", str(folder), "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "0 without recorded parameters): max |delta alpha| vs recorded 0\n" in printed
    assert re.search(r"blendagger: .*max \|delta alpha\| vs recorded 0\.0000;", printed)
    # The paper's values forced on it are another replay: alpha changes.
    argv = ["replay", "--episodes", str(folder), "--out", str(tmp_path / "out2"), "--beta", "10"]
    assert main([*argv, "--lambda", "0.5", "--deadzone", "0.02"]) == 0
    forced = capsys.readouterr().out
    change = re.search(r"blendagger: .*max \|delta alpha\| vs recorded ([0-9.]+);", forced)
    assert change is not None and float(change.group(1)) > 0.01
