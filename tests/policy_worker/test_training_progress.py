"""The trainer's per-step progress callback, its ``losses.csv`` (also across a crash and a resume),
and the CLI's progress bar fed by the callback."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from policy_worker.progress import TqdmProgressBar, TrainingProgress
from policy_worker.training import base_config, fine_tune, run_training, train_policy
from server.cli.main import main
from server.core.episode_format import EpisodeSource
from server.core.loss_log import LOSS_LOG_NAME, read_loss_log
from tests.policy_worker.synthetic import write_episode

STEPS = 12
WARMUP = 4


class Crash(RuntimeError):
    pass


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("progress-demos")
    for i in range(3):
        write_episode(folder, f"demo-{i}", EpisodeSource.DEMO, i, n_ticks=20)
    return folder


def _config(demos: Path, out: Path, **overrides: object):  # type: ignore[no-untyped-def]
    values: dict[str, object] = {
        "num_steps": STEPS,
        "batch_size": 8,
        "warmup_steps": WARMUP,
        "progress": False,
        "torch_threads": 1,
    }
    values.update(overrides)
    return base_config("cpu-small", (demos,), out, **values)


def test_the_callback_gets_every_step_and_losses_csv_one_row_per_step(demos: Path, tmp_path: Path) -> None:
    seen: list[TrainingProgress] = []
    result = run_training(_config(demos, tmp_path / "ckpt"), seen.append)

    assert [p.step for p in seen] == list(range(1, STEPS + 1))
    assert all(p.total_steps == STEPS for p in seen)
    assert all(math.isfinite(p.loss) and p.loss > 0 for p in seen)
    assert [p.loss for p in seen] == result.losses
    assert all(p.samples_per_s > 0 for p in seen)
    elapsed = [p.elapsed_s for p in seen]
    assert elapsed == sorted(elapsed) and elapsed[0] > 0
    lr = 1e-3  # cpu-small's base rate, linear warmup over WARMUP steps (the rate each step used)
    assert [p.lr for p in seen] == pytest.approx([lr * min(s, WARMUP) / WARMUP for s in range(STEPS)])
    assert seen[-1].fraction == 1.0

    log = read_loss_log(tmp_path / "ckpt" / LOSS_LOG_NAME)
    assert list(log.step) == list(range(1, STEPS + 1))
    np.testing.assert_array_equal(log.loss, result.losses)
    np.testing.assert_allclose(log.lr, [p.lr for p in seen])
    np.testing.assert_allclose(log.elapsed_s, elapsed)


def test_a_crash_keeps_the_logged_rows_and_the_resume_continues_the_file(demos: Path, tmp_path: Path) -> None:
    whole = run_training(_config(demos, tmp_path / "whole")).losses

    def crash_at_7(progress: TrainingProgress) -> None:
        if progress.step == 7:
            raise Crash("stopped after step 7")

    out = tmp_path / "crashed"
    with pytest.raises(Crash):
        train_policy(_config(demos, out, save_every_steps=4), crash_at_7)
    assert list(read_loss_log(out / LOSS_LOG_NAME).step) == list(range(1, 8))  # flushed per row

    resumed: list[TrainingProgress] = []
    train_policy(_config(demos, out, save_every_steps=4, resume=True), resumed.append)
    assert [p.step for p in resumed] == list(range(5, STEPS + 1))  # from the state saved at step 4
    log = read_loss_log(out / LOSS_LOG_NAME)
    assert list(log.step) == list(range(1, STEPS + 1))  # rows 5-7 of the crashed run were replaced
    np.testing.assert_allclose(log.loss, whole, rtol=1e-5)  # and the resume continued exactly


def test_a_fine_tune_writes_its_own_loss_log(demos: Path, tmp_path: Path) -> None:
    base = train_policy(_config(demos, tmp_path / "base", num_steps=3))
    seen: list[TrainingProgress] = []
    tuned = fine_tune(base, (demos,), tmp_path / "tuned", num_steps=5, batch_size=8, on_progress=seen.append)
    assert [p.step for p in seen] == [1, 2, 3, 4, 5]
    assert list(read_loss_log(tuned / LOSS_LOG_NAME).step) == [1, 2, 3, 4, 5]
    assert list(read_loss_log(base / LOSS_LOG_NAME).step) == [1, 2, 3]  # the base's log is untouched


def test_the_progress_bar_draws_what_the_callback_sends() -> None:
    stream = io.StringIO()
    bar = TqdmProgressBar(stream, mininterval_s=0.0)
    for step in range(3, 6):  # a run resumed at step 2 of 5
        bar(TrainingProgress(step, 5, 0.5 / step, 1e-4, 200.0, 0.1 * step))
    text = stream.getvalue()
    assert "5/5" in text and "loss=0.1000" in text and "samples_s=200" in text
    assert "0/5" not in text and "1/5" not in text  # it started at the resumed step


def test_blendagger_train_shows_a_progress_bar(
    demos: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli"
    flags = ["--data-dirs", str(demos), "--output-dir", str(out), "--num-steps", "3", "--batch-size", "8"]
    assert main(["train", *flags]) == 0
    err = capsys.readouterr().err
    assert "3/3" in err and "loss=" in err
    assert len(read_loss_log(out / LOSS_LOG_NAME)) == 3


@pytest.mark.parametrize(
    ("step", "total", "elapsed_s", "rate"),
    [(0, 5, 0.0, 1.0), (6, 5, 0.0, 1.0), (1, 5, -1.0, 1.0), (1, 5, math.nan, 1.0), (1, 5, 0.0, math.nan)],
)
def test_progress_refuses_impossible_values(step: int, total: int, elapsed_s: float, rate: float) -> None:
    with pytest.raises(ValueError):
        TrainingProgress(step, total, 0.1, 1e-4, rate, elapsed_s)
