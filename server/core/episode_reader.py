"""Reading episodes: whole (``read_episode``), header and footer only, or a folder of them.

The format is ``server.core.episode_format``'s. A reader never trusts the file: it stops at
the first short or corrupt record (a torn write after a crash) and reports the episode as
interrupted, keeping every block before it.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from server.core.episode_columns import concatenate_blocks
from server.core.episode_format import (
    EPISODE_SUFFIX,
    Episode,
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeHeader,
    header_from_wire,
)
from server.core.episode_records import MAX_RECORD_BYTES as _MAX_RECORD_BYTES
from server.core.episode_records import RECORD_HEAD as _RECORD_HEAD
from server.core.protocol import unpackb


def read_episode(path: Path, images: bool = True) -> Episode:
    """Read an episode, tolerating a torn final record.

    ``images=False`` skips decoding camera frames: their keys are left out of ``observation``
    (their frame indices and ages are still read).
    """
    data = path.read_bytes()
    header: EpisodeHeader | None = None
    footer: EpisodeFooter | None = None
    blocks: list[dict[str, Any]] = []
    offset = 0
    while offset < len(data):
        if len(data) - offset < _RECORD_HEAD.size:
            break
        length, crc = _RECORD_HEAD.unpack_from(data, offset)
        start = offset + _RECORD_HEAD.size
        body = data[start : start + length]
        if length > _MAX_RECORD_BYTES or len(body) < length or zlib.crc32(body) != crc:
            break
        record = unpackb(body, max_bytes=_MAX_RECORD_BYTES)
        if not isinstance(record, dict):
            raise EpisodeFormatError(f"{path}: record is not a map")
        kind = record.pop("kind", None)
        if kind == "header":
            header = header_from_wire(record)
        elif kind == "ticks":
            blocks.append(record)
        elif kind == "footer":
            footer = EpisodeFooter(**record)
        else:
            raise EpisodeFormatError(f"{path}: unknown record kind {kind!r}")
        offset = start + length
    if header is None:
        raise EpisodeFormatError(f"{path}: no readable header")
    columns, observation, frame_index, ages = concatenate_blocks(
        blocks,
        header.action_dim,
        header.observation_shapes,
        len(header.group_names),
        header.camera_keys,
        decode_images=images,
        sim_state_dim=header.sim_state_dim,
    )
    return Episode(
        header,
        columns,
        observation,
        footer,
        path,
        truncated_bytes=len(data) - offset,
        image_frame_index=frame_index,
        image_age_s=ages,
    )


def read_header_footer(path: Path) -> tuple[EpisodeHeader, EpisodeFooter | None]:
    """The header and footer of an episode without reading its ticks (seeks past tick blocks).

    For listing many episodes fast (e.g. evaluation rollouts with camera images). The footer
    counts only if it is the last complete record and its CRC holds; unlike ``read_episode``,
    the CRCs of the skipped tick blocks are not checked.
    """
    size = path.stat().st_size
    with open(path, "rb") as file:
        records: list[tuple[int, int, int]] = []  # (offset of body, length, crc)
        offset = 0
        while size - offset >= _RECORD_HEAD.size:
            file.seek(offset)
            length, crc = _RECORD_HEAD.unpack(file.read(_RECORD_HEAD.size))
            start = offset + _RECORD_HEAD.size
            if length > _MAX_RECORD_BYTES or start + length > size:
                break
            records.append((start, length, crc))
            offset = start + length

        def decode(start: int, length: int, crc: int) -> dict[str, Any] | None:
            file.seek(start)
            body = file.read(length)
            if zlib.crc32(body) != crc:
                return None
            record = unpackb(body, max_bytes=_MAX_RECORD_BYTES)
            return record if isinstance(record, dict) else None

        first = decode(*records[0]) if records else None
        if first is None or first.pop("kind", None) != "header":
            raise EpisodeFormatError(f"{path}: no readable header")
        header = header_from_wire(first)
        last = decode(*records[-1]) if len(records) > 1 else None
        footer = None
        if last is not None and last.pop("kind", None) == "footer":
            footer = EpisodeFooter(**last)
    return header, footer


def iter_episodes(directory: Path, images: bool = True) -> Iterator[Episode]:
    """Every episode under ``directory`` (recursively), in path order (``images``: see read_episode)."""
    for path in sorted(directory.rglob(f"*{EPISODE_SUFFIX}")):
        yield read_episode(path, images)
