"""``losses.csv``: rows flushed as written, a torn last row dropped, a resume keeping its prefix,
and a malformed file refused with the file, the line and the reason."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from server.core.loss_log import LOSS_LOG_COLUMNS, LossLogError, LossLogWriter, LossRow, read_loss_log


def _rows(steps: range) -> list[LossRow]:
    return [LossRow(s, 1.0 / s, 1e-4, 100.0 * s, 0.5 * s) for s in steps]


def test_rows_are_readable_while_the_writer_is_open_and_round_trip_exactly(tmp_path: Path) -> None:
    path = tmp_path / "losses.csv"
    rows = [*_rows(range(1, 4)), LossRow(4, math.nan, 0.0, 0.0, 2.0)]
    with LossLogWriter(path) as writer:
        for row in rows:
            writer.append(row)
            assert len(read_loss_log(path)) == row.step  # flushed, not buffered
    log = read_loss_log(path)
    assert path.read_text().splitlines()[0] == ",".join(LOSS_LOG_COLUMNS)
    assert list(log.step) == [1, 2, 3, 4] and list(log.loss[:3]) == [1.0, 0.5, 1.0 / 3]
    assert math.isnan(log.loss[3]) and list(log.elapsed_s) == [0.5, 1.0, 1.5, 2.0]


def test_a_torn_last_row_is_dropped_and_a_resume_keeps_rows_up_to_its_step(tmp_path: Path) -> None:
    path = tmp_path / "losses.csv"
    with LossLogWriter(path) as writer:
        for row in _rows(range(1, 8)):
            writer.append(row)
    with open(path, "a") as file:
        file.write("8,0.12")  # a crash in the middle of a row
    assert list(read_loss_log(path).step) == list(range(1, 8))
    with LossLogWriter(path, resume_after_step=4) as writer:
        assert list(read_loss_log(path).step) == [1, 2, 3, 4]
        writer.append(_rows(range(5, 6))[0])
        with pytest.raises(ValueError, match="not after the last logged step 5"):
            writer.append(_rows(range(3, 4))[0])
    assert list(read_loss_log(path).step) == [1, 2, 3, 4, 5]
    LossLogWriter(path).close()  # a new run in the same folder starts a new file
    assert len(read_loss_log(path)) == 0


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("step,loss\n1,0.5\n", "header"),
        ("step,loss,lr,samples_per_s,elapsed_s\n1,0.5,1e-4,10\n", "losses.csv:2: 4 cells"),
        ("step,loss,lr,samples_per_s,elapsed_s\n1,0.5,1e-4,10,x\n", "losses.csv:2: could not convert"),
        (
            "step,loss,lr,samples_per_s,elapsed_s\n2,0.5,1e-4,10,1\n2,0.4,1e-4,10,2\n",
            ":3: step 2 after 2",
        ),
        ("step,loss,lr,samples_per_s,elapsed_s\n0,0.5,1e-4,10,1\n", ":2: step must be >= 1"),
    ],
)
def test_a_malformed_log_is_refused_with_the_line(tmp_path: Path, text: str, reason: str) -> None:
    path = tmp_path / "losses.csv"
    path.write_text(text)
    with pytest.raises(LossLogError, match=reason):
        read_loss_log(path)
