"""The episode format: the one definition of what a recorded episode is on disk.

Written by the server's recorder, the scripted-demonstration recorder and the experiment
runner; read by the policy worker's dataset reader, the analysis and the HDF5 export. Imports
neither torch nor FastAPI.

An episode is one append-only file ``<episode_id>.episode`` of length-prefixed records::

    record := u32 little-endian payload length | u32 CRC32 of payload | payload (msgpack)

The first record is the header, then blocks of ticks (column arrays, openpi ndarray layout),
then, if the episode ended cleanly, a footer. Version 2 adds camera frames: the header's
``camera_keys`` are observations stored as one JPEG per tick in the blocks
(``server.core.episode_images``) and read back decoded; version 1 files (no camera keys) are
read as before. A crash can only cut the file inside the last
record: the reader stops at the first short or corrupt record and reports the episode as
interrupted, keeping every block before it. Writers flush a block at least every second (the
caller decides when; ``EpisodeWriter.due`` tells it), so a ``kill -9`` loses under a second.
Nothing ever rewrites earlier bytes of a file. A failed write (a full disk, an I/O error) is cut
back to the last good record before the writer raises (``server.core.episode_records``); the
unwritten ticks stay pending, so a later ``flush`` writes them after the last good record.
Headers are checked before a file is created (``server.core.episode_validation``).
"""

from __future__ import annotations

import contextlib
import enum
import os
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy.typing as npt

from server.core.episode_columns import COLUMN_NAMES, concatenate_blocks, stack_ticks, validate_tick
from server.core.episode_images import JPEG_QUALITY, validate_camera_keys
from server.core.episode_records import MAX_RECORD_BYTES as _MAX_RECORD_BYTES
from server.core.episode_records import RECORD_HEAD as _RECORD_HEAD
from server.core.episode_records import RecordFile, encode_record
from server.core.episode_validation import (
    EpisodeFormatError,
    validate_episode_id,
    validate_metadata,
    validate_reason,
    validate_seed,
    validate_text,
)
from server.core.protocol import unpackb

__all__ = [
    "COLUMN_NAMES",
    "EPISODE_SUFFIX",
    "FORMAT_VERSION",
    "JPEG_QUALITY",
    "READABLE_VERSIONS",
    "Episode",
    "EpisodeFooter",
    "EpisodeFormatError",
    "EpisodeHeader",
    "EpisodeSource",
    "EpisodeWriter",
    "TickRecord",
    "append_footer",
    "iter_episodes",
    "read_episode",
    "read_header_footer",
    "validate_footer",
    "validate_header",
]

FORMAT_VERSION: Final = 2  # 2: camera frames as JPEG in the tick blocks
READABLE_VERSIONS: Final = (1, 2)
EPISODE_SUFFIX: Final = ".episode"

Array = npt.NDArray[Any]


class EpisodeSource(enum.Enum):
    """Where an episode's data came from; the IWR sampler splits on this and on interventions."""

    DEMO = "demo"  # a base demonstration (scripted expert or full teleoperation)
    COLLECTION = "collection"  # a DAgger collection episode (policy + operator)
    EVALUATION = "evaluation"  # an autonomous evaluation rollout


@dataclass(frozen=True)
class EpisodeHeader:
    episode_id: str
    source: EpisodeSource
    task: str
    mode: str  # arbitration mode name
    action_dim: int
    group_names: tuple[str, ...]
    observation_shapes: dict[str, tuple[int, ...]]
    control_rate_hz: float
    seed: int | None = None
    created_unix_s: float = 0.0
    metadata: dict[str, Any] = field(default_factory=dict)  # msgpack-able extras
    format_version: int = FORMAT_VERSION
    camera_keys: tuple[str, ...] = ()  # observation keys recorded as camera frames (JPEG)
    image_quality: int = JPEG_QUALITY  # JPEG quality of the camera frames, in [1, 100]


@dataclass(frozen=True)
class EpisodeFooter:
    n_ticks: int
    ended_unix_s: float
    reason: str = "stopped"  # "stopped" | "success" | "timeout" | "discarded" | ...
    success: bool | None = None
    highest_subtask: int | None = None
    metadata: dict[str, Any] = field(default_factory=dict)  # msgpack-able flags (e.g. policy outages)


@dataclass(frozen=True)
class TickRecord:
    """Everything one control tick produced. Shapes: A = action_dim, G = number of DoF groups."""

    tick: int
    t_monotonic_s: float
    t_wall_s: float
    observation: Mapping[str, Array]  # per key, one observation of the header's shape
    human_action: Array  # (A,) zeros when there was no input
    human_present: bool  # an operator input was applied this tick
    policy_action: Array  # (A,) the policy's action for this tick
    policy_available: bool  # False when the loop had no policy action (robot held)
    blended_action: Array  # (A,) arbitration output
    executed_action: Array  # (A,) what the adapter actually sent after safety
    training_target: Array  # (A,)
    similarity: Array  # (G,)
    magnitude: Array  # (G,)
    alpha_target: Array  # (G,)
    alpha: Array  # (G,)
    intervening: Array  # (G,) bool
    confidence: float
    holding: bool = False
    overrun: bool = False
    lateness_s: float = 0.0
    # per camera key of the header: the frame's index on its camera and its age when used [s]
    image_frame_index: Mapping[str, int] = field(default_factory=dict)
    image_age_s: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Episode:
    """A read episode: columns of shape (T, ...) plus ``observation[key]`` of (T, *shape)."""

    header: EpisodeHeader
    columns: dict[str, Array]
    observation: dict[str, Array]
    footer: EpisodeFooter | None  # None: the episode was cut (crash) and never closed
    path: Path | None = None
    truncated_bytes: int = 0  # bytes after the last good record (a torn write)
    image_frame_index: dict[str, Array] = field(default_factory=dict)  # camera key -> (T,) int64
    image_age_s: dict[str, Array] = field(default_factory=dict)  # camera key -> (T,) seconds

    @property
    def n_ticks(self) -> int:
        return int(self.columns["tick"].shape[0])

    @property
    def interrupted(self) -> bool:
        return self.footer is None

    @property
    def any_intervening(self) -> Array:
        """(T,) bool: the human intervened in at least one group."""
        flags: Array = self.columns["intervening"].any(axis=1)
        return flags


def validate_header(header: EpisodeHeader) -> None:
    """Raise :class:`EpisodeFormatError` for a header the format cannot (or must not) hold."""
    validate_episode_id(header.episode_id)
    validate_seed(header.seed)
    validate_text(header.task, "task", 200)
    validate_text(header.mode, "mode", 64)
    validate_metadata(header.metadata)
    if header.format_version not in READABLE_VERSIONS:
        raise EpisodeFormatError(f"format_version {header.format_version!r}; valid: {READABLE_VERSIONS}")
    if header.camera_keys and header.format_version < 2:
        raise EpisodeFormatError("camera_keys need format_version 2")
    validate_camera_keys(header.camera_keys, header.observation_shapes, header.image_quality)


def validate_footer(footer: EpisodeFooter) -> None:
    validate_reason(footer.reason)
    validate_metadata(footer.metadata, "footer metadata")


class EpisodeWriter:
    """Appends one episode. Not thread-safe: one owner (a recorder thread) calls it.

    Every write is whole or cut back (``RecordWriteError``, an ``OSError``): after a failed
    ``flush`` the ticks stay pending and the next ``flush`` retries them.
    """

    def __init__(self, path: Path, header: EpisodeHeader, flush_interval_s: float = 1.0) -> None:
        if path.suffix != EPISODE_SUFFIX:
            raise EpisodeFormatError(f"episode files end in {EPISODE_SUFFIX}: {path}")
        validate_header(header)
        record = encode_record({"kind": "header", **_header_to_wire(header)})
        if path.exists():
            raise EpisodeFormatError(f"refusing to overwrite an existing episode: {path}")
        self.path = path
        self.header = header
        self.flush_interval_s = flush_interval_s
        self._pending: list[TickRecord] = []
        self._n_ticks = 0
        self._closed = False
        self._last_flush_s: float | None = None
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = RecordFile(path)
        try:
            self._file.append(record)
        except BaseException:
            self._file.close_and_remove_if_empty()  # nothing was recorded: leave no empty file
            raise

    @property
    def n_ticks(self) -> int:
        """Ticks appended, written or pending."""
        return self._n_ticks + len(self._pending)

    @property
    def n_ticks_on_disk(self) -> int:
        """Ticks in complete, fsynced records."""
        return self._n_ticks

    @property
    def n_pending(self) -> int:
        return len(self._pending)

    def append(self, tick: TickRecord) -> None:
        if self._closed:
            raise EpisodeFormatError("episode already closed")
        header = self.header
        validate_tick(
            tick, header.action_dim, header.observation_shapes, len(header.group_names), header.camera_keys
        )
        self._pending.append(tick)

    def due(self, now_s: float) -> bool:
        """Whether a flush is due at monotonic time ``now_s`` (in seconds)."""
        if not self._pending:
            return False
        if self._last_flush_s is None:
            self._last_flush_s = now_s
        return now_s - self._last_flush_s >= self.flush_interval_s

    def flush(self, now_s: float | None = None) -> None:
        """Write the pending ticks as one block (fsynced); on failure they stay pending."""
        if self._pending:
            block = stack_ticks(self._pending, self.header.camera_keys, self.header.image_quality)
            self._file.append(encode_record({"kind": "ticks", **block}))
            self._n_ticks += len(self._pending)
            self._pending = []
        if now_s is not None:
            self._last_flush_s = now_s

    def close(self, footer: EpisodeFooter) -> None:
        """Flush, append the footer and close; on failure the writer stays open for a retry."""
        if self._closed:
            return
        validate_footer(footer)
        self.flush()
        self._file.append(encode_record({"kind": "footer", **_footer_to_wire(footer, self._n_ticks)}))
        self._file.close()
        self._closed = True

    def abandon(self) -> None:
        """Flush what is there and close without a footer (the episode reads as interrupted)."""
        if not self._closed:
            try:
                self.flush()
            finally:
                self._file.close()
                self._closed = True

    def fail(self, footer: EpisodeFooter) -> int:
        """Close after a failure, keeping what can be kept; never raises. Returns the ticks on disk.

        Tries to flush the pending ticks, then to append ``footer`` (its reason says why); the
        file always ends at its last good record.
        """
        if self._closed:
            return self._n_ticks
        self._closed = True
        try:
            try:
                self.flush()
            except Exception:  # the pending ticks cannot be written: keep what is on disk
                self._pending = []
            with contextlib.suppress(Exception):
                wire = _footer_to_wire(footer, self._n_ticks)
                self._file.append(encode_record({"kind": "footer", **wire}))
        finally:
            with contextlib.suppress(Exception):
                self._file.close()
        return self._n_ticks


def append_footer(path: Path, footer: EpisodeFooter) -> Episode:
    """Close an interrupted episode (after a crash): cut a torn tail, then append a footer."""
    episode = read_episode(path)
    if episode.footer is not None:
        raise EpisodeFormatError(f"episode already has a footer: {path}")
    good_bytes = path.stat().st_size - episode.truncated_bytes
    wire = _footer_to_wire(footer, episode.n_ticks)
    with open(path, "r+b") as file:
        file.truncate(good_bytes)
        file.seek(good_bytes)
        file.write(encode_record({"kind": "footer", **wire}))
        file.flush()
        os.fsync(file.fileno())
    return read_episode(path)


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
            header = _header_from_wire(record)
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
        header = _header_from_wire(first)
        last = decode(*records[-1]) if len(records) > 1 else None
        footer = None
        if last is not None and last.pop("kind", None) == "footer":
            footer = EpisodeFooter(**last)
    return header, footer


def iter_episodes(directory: Path, images: bool = True) -> Iterator[Episode]:
    """Every episode under ``directory`` (recursively), in path order (``images``: see read_episode)."""
    for path in sorted(directory.rglob(f"*{EPISODE_SUFFIX}")):
        yield read_episode(path, images)


def _footer_to_wire(footer: EpisodeFooter, n_ticks: int) -> dict[str, Any]:
    wire = dict(footer.__dict__)
    wire["n_ticks"] = n_ticks
    return wire


def _header_to_wire(header: EpisodeHeader) -> dict[str, Any]:
    wire = dict(header.__dict__)
    wire["source"] = header.source.value
    wire["group_names"] = list(header.group_names)
    wire["observation_shapes"] = {k: list(v) for k, v in header.observation_shapes.items()}
    wire["camera_keys"] = list(header.camera_keys)
    return wire


def _header_from_wire(wire: dict[str, Any]) -> EpisodeHeader:
    try:
        version = wire.get("format_version")
        if version not in READABLE_VERSIONS:
            raise EpisodeFormatError(f"episode format {version}; this reader knows {READABLE_VERSIONS}")
        wire["source"] = EpisodeSource(wire["source"])
        wire["group_names"] = tuple(wire["group_names"])
        wire["observation_shapes"] = {k: tuple(v) for k, v in wire["observation_shapes"].items()}
        wire["camera_keys"] = tuple(wire.get("camera_keys", ()))
        header = EpisodeHeader(**wire)
        validate_camera_keys(header.camera_keys, header.observation_shapes, header.image_quality)
        return header
    except (KeyError, TypeError, ValueError) as exc:
        raise EpisodeFormatError(f"bad episode header: {exc}") from exc
