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

Simulator episodes (an optional part of version 2): a header with ``sim_state_dim`` > 0 says that
every tick block also holds ``sim_state`` (T, sim_state_dim), the simulator's flattened state at
each tick's observation, and ``sim_model_xml`` holds the simulator's model (MJCF) as it was at the
episode's reset, once per episode; robomimic's ``states`` and ``model_file``. Headers without them
are written exactly as before (the fields are left out), so older readers read them; a reader
that predates these fields refuses a header that has them ("bad episode header").

This module defines the records and their wire fields; ``server.core.episode_writer`` appends
episodes (``EpisodeWriter``, ``append_footer``) and ``server.core.episode_reader`` reads them
(``read_episode``, ``read_header_footer``, ``iter_episodes``).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy.typing as npt

from server.core.episode_columns import COLUMN_NAMES
from server.core.episode_images import JPEG_QUALITY, validate_camera_keys
from server.core.episode_validation import (
    EpisodeFormatError,
    validate_episode_id,
    validate_metadata,
    validate_reason,
    validate_seed,
    validate_text,
)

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
    "TickRecord",
    "footer_to_wire",
    "header_from_wire",
    "header_to_wire",
    "validate_footer",
    "validate_header",
]

FORMAT_VERSION: Final = 2  # 2: camera frames as JPEG in the tick blocks
READABLE_VERSIONS: Final = (1, 2)
EPISODE_SUFFIX: Final = ".episode"
MAX_SIM_STATE_DIM: Final = 1_000_000  # floats of one tick's simulator state
MAX_SIM_MODEL_XML_CHARS: Final = 64 * 1024 * 1024  # a robosuite scene is ~40 KB, a kitchen a few MB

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
    # Simulator episodes (optional, see the module docstring): > 0 when every tick carries its
    # simulator state ``sim_state`` of this length; the simulator's model (MJCF XML) at the reset.
    sim_state_dim: int = 0
    sim_model_xml: str = ""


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
    # optional columns (NaN when unknown; episodes recorded before them read as NaN): the raw
    # k-th-neighbour distance behind ``confidence`` and the (lo, hi) bounds that normalised it
    knn_distance: float = float("nan")
    knn_bounds: tuple[float, float] = (float("nan"), float("nan"))
    # (header.sim_state_dim,) the simulator's flattened state when ``observation`` was read
    # (robosuite's ``sim.get_state().flatten()``); None when the header declares no state
    sim_state: Array | None = None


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
    validate_simulator_fields(header.sim_state_dim, header.sim_model_xml)


def validate_simulator_fields(sim_state_dim: object, sim_model_xml: object) -> None:
    """``sim_state_dim`` an integer in [0, MAX_SIM_STATE_DIM], ``sim_model_xml`` text of at most
    ``MAX_SIM_MODEL_XML_CHARS`` (empty when there is no simulator)."""
    if isinstance(sim_state_dim, bool) or not isinstance(sim_state_dim, int):
        raise EpisodeFormatError(f"sim_state_dim must be an integer, got {type(sim_state_dim).__name__}")
    if not 0 <= sim_state_dim <= MAX_SIM_STATE_DIM:
        raise EpisodeFormatError(f"sim_state_dim must be in [0, {MAX_SIM_STATE_DIM}], got {sim_state_dim}")
    validate_text(sim_model_xml, "sim_model_xml", MAX_SIM_MODEL_XML_CHARS)


def validate_footer(footer: EpisodeFooter) -> None:
    validate_reason(footer.reason)
    validate_metadata(footer.metadata, "footer metadata")


def footer_to_wire(footer: EpisodeFooter, n_ticks: int) -> dict[str, Any]:
    """The footer record's fields (``n_ticks``: the ticks the file holds)."""
    wire = dict(footer.__dict__)
    wire["n_ticks"] = n_ticks
    return wire


def header_to_wire(header: EpisodeHeader) -> dict[str, Any]:
    """The header record's fields (msgpack-able: enums as values, tuples as lists)."""
    wire = dict(header.__dict__)
    wire["source"] = header.source.value
    wire["group_names"] = list(header.group_names)
    wire["observation_shapes"] = {k: list(v) for k, v in header.observation_shapes.items()}
    wire["camera_keys"] = list(header.camera_keys)
    for name in ("sim_state_dim", "sim_model_xml"):  # left out when unused: such files read as before
        if not wire[name]:
            del wire[name]
    return wire


def header_from_wire(wire: dict[str, Any]) -> EpisodeHeader:
    """The header of a header record's fields (``EpisodeFormatError`` if they are not one)."""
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
        validate_simulator_fields(header.sim_state_dim, header.sim_model_xml)
        return header
    except (KeyError, TypeError, ValueError) as exc:
        raise EpisodeFormatError(f"bad episode header: {exc}") from exc
