"""The episode format: round trip, crash tolerance, no overwrite."""

from __future__ import annotations

import numpy as np
import pytest

from server.core.episode_format import (
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    EpisodeSource,
    TickRecord,
)
from server.core.episode_reader import iter_episodes, read_episode
from server.core.episode_writer import EpisodeWriter, append_footer

HEADER = EpisodeHeader(
    episode_id="ep1",
    source=EpisodeSource.COLLECTION,
    task="Lift",
    mode="blendagger",
    action_dim=7,
    group_names=("xy", "z", "rot"),
    observation_shapes={"robot0_eef_pos": (3,), "image": (4, 4, 3)},
    control_rate_hz=30.0,
    seed=3,
    metadata={"round": 1},
)


def tick(i: int) -> TickRecord:
    a = np.full(7, i / 100.0)
    return TickRecord(
        tick=i,
        t_monotonic_s=i / 30.0,
        t_wall_s=1000 + i / 30.0,
        observation={"robot0_eef_pos": np.full(3, float(i)), "image": np.full((4, 4, 3), i % 255, np.uint8)},
        human_action=a,
        human_present=i % 2 == 0,
        policy_action=-a,
        policy_available=True,
        blended_action=a * 0.5,
        executed_action=a * 0.5,
        training_target=a * 0.5,
        similarity=np.ones(3),
        magnitude=np.zeros(3),
        alpha_target=np.ones(3),
        alpha=np.full(3, 0.9),
        intervening=np.array([i % 3 == 0, False, False]),
        confidence=0.7,
        overrun=i == 5,
    )


def write(path, n, flush_every=4, close=True):
    writer = EpisodeWriter(path, HEADER)
    for i in range(n):
        writer.append(tick(i))
        if (i + 1) % flush_every == 0:
            writer.flush()
    if close:
        writer.close(EpisodeFooter(n_ticks=n, ended_unix_s=2000.0, reason="success", success=True))
    else:
        writer.flush()
    return writer


def test_round_trip(tmp_path):
    path = tmp_path / "ep1.episode"
    write(path, 10)
    episode = read_episode(path)
    assert episode.header == HEADER
    assert episode.n_ticks == 10 and not episode.interrupted
    assert episode.footer is not None and episode.footer.success is True
    np.testing.assert_array_equal(episode.columns["tick"], np.arange(10))
    assert episode.columns["alpha"].shape == (10, 3)
    assert episode.columns["intervening"].dtype == np.bool_
    assert episode.observation["image"].shape == (10, 4, 4, 3)
    assert episode.observation["image"].dtype == np.uint8
    np.testing.assert_allclose(episode.columns["human_action"][3], np.full(7, 0.03))
    assert episode.columns["overrun"].sum() == 1
    assert episode.any_intervening.sum() == 4


def test_torn_tail_keeps_flushed_blocks_and_can_be_closed(tmp_path):
    path = tmp_path / "ep1.episode"
    write(path, 8, flush_every=4, close=False)
    size = path.stat().st_size
    with open(path, "ab") as f:
        f.write(b"\x10\x00\x00\x00garbage")  # a torn write after a crash
    episode = read_episode(path)
    assert episode.interrupted and episode.n_ticks == 8 and episode.truncated_bytes > 0
    closed = append_footer(path, EpisodeFooter(n_ticks=0, ended_unix_s=1.0, reason="interrupted"))
    assert closed.footer is not None and closed.footer.reason == "interrupted"
    assert closed.n_ticks == 8 and closed.truncated_bytes == 0
    assert path.stat().st_size > size - 1


def test_truncation_inside_a_block_loses_only_that_block(tmp_path):
    path = tmp_path / "ep1.episode"
    write(path, 12, flush_every=4, close=False)
    data = path.read_bytes()
    path.write_bytes(data[:-10])
    assert read_episode(path).n_ticks == 8


def test_refuses_overwrite_and_bad_ticks(tmp_path):
    path = tmp_path / "ep1.episode"
    write(path, 2)
    with pytest.raises(EpisodeFormatError):
        EpisodeWriter(path, HEADER)
    writer = EpisodeWriter(tmp_path / "ep2.episode", HEADER)
    bad = tick(0)
    with pytest.raises(EpisodeFormatError):
        writer.append(
            TickRecord(**{**bad.__dict__, "blended_action": np.array([np.nan] * 7)})  # type: ignore[arg-type]
        )
    with pytest.raises(EpisodeFormatError):
        writer.append(TickRecord(**{**bad.__dict__, "observation": {"robot0_eef_pos": np.zeros(3)}}))


def test_empty_episode_and_iteration(tmp_path):
    writer = EpisodeWriter(tmp_path / "a" / "e0.episode", HEADER)
    writer.close(EpisodeFooter(n_ticks=0, ended_unix_s=0.0))
    write(tmp_path / "b" / "e1.episode", 3)
    episodes = list(iter_episodes(tmp_path))
    assert [e.n_ticks for e in episodes] == [0, 3]
    assert episodes[0].columns["alpha"].shape == (0, 3)


def test_flush_due(tmp_path):
    writer = EpisodeWriter(tmp_path / "e.episode", HEADER, flush_interval_s=1.0)
    assert not writer.due(0.0)
    writer.append(tick(0))
    assert not writer.due(10.0)  # the first call starts the clock
    assert writer.due(11.0)
    writer.flush(11.0)
    writer.append(tick(1))
    assert not writer.due(11.5)
