"""The episode format: the one definition of what a recorded episode is on disk.

Written by the server's recorder, the scripted-demonstration recorder and the experiment
runner; read by the policy worker's dataset reader, the analysis and the HDF5 export. Imports
neither torch nor FastAPI.

An episode is one append-only file ``<episode_id>.episode`` of length-prefixed records::

    record := u32 little-endian payload length | u32 CRC32 of payload | payload (msgpack)

The first record is the header, then blocks of ticks (column arrays, openpi ndarray layout),
then, if the episode ended cleanly, a footer. A crash can only cut the file inside the last
record: the reader stops at the first short or corrupt record and reports the episode as
interrupted, keeping every block before it. Writers flush a block at least every second (the
caller decides when; ``EpisodeWriter.due`` tells it), so a ``kill -9`` loses under a second.
Nothing ever rewrites earlier bytes of a file.
"""

from __future__ import annotations

import enum
import os
import struct
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from server.core.protocol import packb, unpackb

FORMAT_VERSION: Final = 1
EPISODE_SUFFIX: Final = ".episode"
_RECORD_HEAD: Final = struct.Struct("<II")
_MAX_RECORD_BYTES: Final = 256 * 1024 * 1024

Array = npt.NDArray[Any]


class EpisodeFormatError(ValueError):
    """An episode file or tick that does not follow the format."""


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


_VECTOR_FIELDS: Final = (
    "human_action",
    "policy_action",
    "blended_action",
    "executed_action",
    "training_target",
)
_GROUP_FIELDS: Final = ("similarity", "magnitude", "alpha_target", "alpha", "intervening")
_SCALAR_FIELDS: Final = (
    "tick",
    "t_monotonic_s",
    "t_wall_s",
    "human_present",
    "policy_available",
    "confidence",
    "holding",
    "overrun",
    "lateness_s",
)
_DTYPES: Final[dict[str, type]] = {
    "tick": np.int64,
    "human_present": np.bool_,
    "policy_available": np.bool_,
    "holding": np.bool_,
    "overrun": np.bool_,
    "intervening": np.bool_,
}
COLUMN_NAMES: Final = (*_SCALAR_FIELDS, *_VECTOR_FIELDS, *_GROUP_FIELDS)


@dataclass(frozen=True)
class Episode:
    """A read episode: columns of shape (T, ...) plus ``observation[key]`` of (T, *shape)."""

    header: EpisodeHeader
    columns: dict[str, Array]
    observation: dict[str, Array]
    footer: EpisodeFooter | None  # None: the episode was cut (crash) and never closed
    path: Path | None = None
    truncated_bytes: int = 0  # bytes after the last good record (a torn write)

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


def _encode_record(payload: dict[str, Any]) -> bytes:
    body = packb(payload)
    return _RECORD_HEAD.pack(len(body), zlib.crc32(body)) + body


class EpisodeWriter:
    """Appends one episode. Not thread-safe: one owner (a recorder thread) calls it."""

    def __init__(self, path: Path, header: EpisodeHeader, flush_interval_s: float = 1.0) -> None:
        if path.suffix != EPISODE_SUFFIX:
            raise EpisodeFormatError(f"episode files end in {EPISODE_SUFFIX}: {path}")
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
        self._file = open(path, "xb")  # noqa: SIM115 - owned until close()
        self._write(_encode_record({"kind": "header", **_header_to_wire(header)}))

    @property
    def n_ticks(self) -> int:
        return self._n_ticks + len(self._pending)

    def append(self, tick: TickRecord) -> None:
        if self._closed:
            raise EpisodeFormatError("episode already closed")
        _validate_tick(tick, self.header)
        self._pending.append(tick)

    def due(self, now_s: float) -> bool:
        """Whether a flush is due at monotonic time ``now_s`` (in seconds)."""
        if not self._pending:
            return False
        if self._last_flush_s is None:
            self._last_flush_s = now_s
        return now_s - self._last_flush_s >= self.flush_interval_s

    def flush(self, now_s: float | None = None) -> None:
        """Write the pending ticks as one block and fsync."""
        if self._pending:
            self._write(_encode_record({"kind": "ticks", **_stack_ticks(self._pending)}))
            self._n_ticks += len(self._pending)
            self._pending = []
        self._file.flush()
        os.fsync(self._file.fileno())
        if now_s is not None:
            self._last_flush_s = now_s

    def close(self, footer: EpisodeFooter) -> None:
        if self._closed:
            return
        self.flush()
        wire = {k: v for k, v in footer.__dict__.items()}
        wire["n_ticks"] = self._n_ticks
        self._write(_encode_record({"kind": "footer", **wire}))
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self._closed = True

    def abandon(self) -> None:
        """Flush what is there and close without a footer (the episode reads as interrupted)."""
        if not self._closed:
            self.flush()
            self._file.close()
            self._closed = True

    def _write(self, data: bytes) -> None:
        self._file.write(data)


def append_footer(path: Path, footer: EpisodeFooter) -> Episode:
    """Close an interrupted episode (after a crash): cut a torn tail, then append a footer."""
    episode = read_episode(path)
    if episode.footer is not None:
        raise EpisodeFormatError(f"episode already has a footer: {path}")
    good_bytes = path.stat().st_size - episode.truncated_bytes
    wire = dict(footer.__dict__)
    wire["n_ticks"] = episode.n_ticks
    with open(path, "r+b") as file:
        file.truncate(good_bytes)
        file.seek(good_bytes)
        file.write(_encode_record({"kind": "footer", **wire}))
        file.flush()
        os.fsync(file.fileno())
    return read_episode(path)


def read_episode(path: Path) -> Episode:
    """Read an episode, tolerating a torn final record."""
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
    columns, observation = _concatenate(blocks, header)
    return Episode(header, columns, observation, footer, path, truncated_bytes=len(data) - offset)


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


def iter_episodes(directory: Path) -> Iterator[Episode]:
    """Every episode under ``directory`` (recursively), in path order."""
    for path in sorted(directory.rglob(f"*{EPISODE_SUFFIX}")):
        yield read_episode(path)


def _header_to_wire(header: EpisodeHeader) -> dict[str, Any]:
    wire = dict(header.__dict__)
    wire["source"] = header.source.value
    wire["group_names"] = list(header.group_names)
    wire["observation_shapes"] = {k: list(v) for k, v in header.observation_shapes.items()}
    return wire


def _header_from_wire(wire: dict[str, Any]) -> EpisodeHeader:
    try:
        version = wire.get("format_version")
        if version != FORMAT_VERSION:
            raise EpisodeFormatError(f"episode format {version}; this reader knows {FORMAT_VERSION}")
        wire["source"] = EpisodeSource(wire["source"])
        wire["group_names"] = tuple(wire["group_names"])
        wire["observation_shapes"] = {k: tuple(v) for k, v in wire["observation_shapes"].items()}
        return EpisodeHeader(**wire)
    except (KeyError, TypeError, ValueError) as exc:
        raise EpisodeFormatError(f"bad episode header: {exc}") from exc


def _validate_tick(tick: TickRecord, header: EpisodeHeader) -> None:
    a, g = header.action_dim, len(header.group_names)
    for name in _VECTOR_FIELDS:
        value = np.asarray(getattr(tick, name))
        if value.shape != (a,) or not np.isfinite(value).all():
            raise EpisodeFormatError(f"tick {tick.tick}: {name} must be finite with shape ({a},)")
    for name in _GROUP_FIELDS:
        if np.asarray(getattr(tick, name)).shape != (g,):
            raise EpisodeFormatError(f"tick {tick.tick}: {name} must have shape ({g},)")
    if set(tick.observation) != set(header.observation_shapes):
        raise EpisodeFormatError(
            f"tick {tick.tick}: observation keys {sorted(tick.observation)} "
            f"!= header {sorted(header.observation_shapes)}"
        )
    for key, shape in header.observation_shapes.items():
        if np.shape(tick.observation[key]) != shape:
            raise EpisodeFormatError(f"tick {tick.tick}: observation {key!r} is not {shape}")


def _stack_ticks(ticks: list[TickRecord]) -> dict[str, Any]:
    block: dict[str, Any] = {}
    for name in COLUMN_NAMES:
        dtype = _DTYPES.get(name, np.float64)
        block[name] = np.asarray([getattr(t, name) for t in ticks], dtype=dtype)
    block["observation"] = {
        key: np.stack([np.asarray(t.observation[key]) for t in ticks]) for key in ticks[0].observation
    }
    return block


def _concatenate(
    blocks: list[dict[str, Any]], header: EpisodeHeader
) -> tuple[dict[str, Array], dict[str, Array]]:
    a, g = header.action_dim, len(header.group_names)
    empty_shape = {name: (0, a) for name in _VECTOR_FIELDS} | {name: (0, g) for name in _GROUP_FIELDS}
    columns: dict[str, Array] = {}
    for name in COLUMN_NAMES:
        parts = [np.asarray(b[name]) for b in blocks]
        dtype = _DTYPES.get(name, np.float64)
        columns[name] = np.concatenate(parts) if parts else np.zeros(empty_shape.get(name, (0,)), dtype)
    observation: dict[str, Array] = {}
    for key, shape in header.observation_shapes.items():
        parts = [np.asarray(b["observation"][key]) for b in blocks]
        observation[key] = np.concatenate(parts) if parts else np.zeros((0, *shape))
    return columns, observation
