"""Camera frames in the episode file (format version 2): one JPEG per camera per tick, inside the
tick blocks.

The choice was measured (``docs/results/camera-encoding.md``): at two 128x128 cameras JPEG
quality 90 is 5.6 KB and about 0.1 ms of encoding per tick at 41 dB, every frame decodes on its
own, and no encoder state spans blocks, so the crash-safety bound of the tick blocks (a
``kill -9`` loses under a second) holds for images too. Encoding runs where blocks are built,
at flush time on the recorder's thread (``cv2.imencode`` releases the GIL), never on the
control loop's.

A block of an episode whose header names ``camera_keys`` holds, besides the columns::

    images:            {key: [jpeg bytes, ...]}   (T,) per camera key
    image_frame_index: {key: int64 (T,)}          the camera's frame index (-1: no frame yet)
    image_age_s:       {key: float64 (T,)}        the frame's age when the loop used it [s]

and its ``observation`` map leaves the camera keys out. Readers get the frames decoded back to
(T, H, W, 3) uint8 RGB under ``observation[key]``. OpenCV is imported when an image is first
encoded or decoded (the ``cameras`` extra); a file without camera keys never needs it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from server.core.episode_validation import EpisodeFormatError

Array = npt.NDArray[Any]
JPEG_QUALITY: Final = 90
IMAGE_BLOCK_FIELDS: Final = ("images", "image_frame_index", "image_age_s")


class ImageCodecMissing(EpisodeFormatError):
    """OpenCV, which encodes and decodes the episode's camera frames, is not installed."""


def import_cv2() -> Any:
    try:
        import cv2
    except ImportError as exc:
        raise ImageCodecMissing(
            "episode camera frames are JPEG and need OpenCV: pip install -e '.[cameras]' "
            "(opencv-python-headless)"
        ) from exc
    return cv2


def validate_camera_keys(
    camera_keys: Sequence[str], observation_shapes: Mapping[str, tuple[int, ...]], quality: int
) -> None:
    """Each camera key is an (H, W, 3) observation of the header, named once; quality in [1, 100]."""
    if len(set(camera_keys)) != len(camera_keys):
        raise EpisodeFormatError(f"camera_keys repeat a key: {list(camera_keys)}")
    for key in camera_keys:
        shape = tuple(observation_shapes.get(key, ()))
        if len(shape) != 3 or shape[2] != 3 or min(shape) < 1:
            raise EpisodeFormatError(
                f"camera key {key!r} must be an (H, W, 3) observation of the header, got {shape or 'none'}"
            )
    if isinstance(quality, bool) or not isinstance(quality, int) or not 1 <= quality <= 100:
        raise EpisodeFormatError(f"image_quality must be an integer in [1, 100], got {quality!r}")


def validate_tick_images(
    tick: Any, camera_keys: Sequence[str], shapes: Mapping[str, tuple[int, ...]]
) -> None:
    """A tick's camera frames: uint8 of the header's shape, with a frame index and a finite age."""
    for key in camera_keys:
        image = np.asarray(tick.observation[key])
        if image.dtype != np.uint8 or image.shape != tuple(shapes[key]):
            raise EpisodeFormatError(
                f"tick {tick.tick}: camera frame {key!r} must be uint8 of shape {tuple(shapes[key])}, "
                f"got {image.dtype} {image.shape}"
            )
        index, age = tick.image_frame_index.get(key), tick.image_age_s.get(key)
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise EpisodeFormatError(f"tick {tick.tick}: camera frame {key!r} needs an integer frame index")
        if isinstance(age, bool) or not isinstance(age, int | float | np.floating) or not np.isfinite(age):
            raise EpisodeFormatError(f"tick {tick.tick}: camera frame {key!r} needs a finite age in seconds")


def encode_jpeg(image: Array, quality: int = JPEG_QUALITY) -> bytes:
    """(H, W, 3) RGB uint8 -> JPEG bytes."""
    cv2 = import_cv2()
    ok, data = cv2.imencode(
        ".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise EpisodeFormatError(f"cv2.imencode could not encode an image of shape {image.shape}")
    return bytes(data)


def decode_jpeg(data: object, shape: tuple[int, ...], where: str) -> Array:
    """JPEG bytes -> (H, W, 3) RGB uint8 of ``shape``, or :class:`EpisodeFormatError`."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise EpisodeFormatError(f"{where}: a camera frame must be bytes, got {type(data).__name__}")
    cv2 = import_cv2()
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.shape != tuple(shape):
        got = "undecodable bytes" if bgr is None else f"shape {bgr.shape}"
        raise EpisodeFormatError(f"{where}: a camera frame is not a JPEG of shape {tuple(shape)} ({got})")
    rgb: Array = np.ascontiguousarray(bgr[..., ::-1])
    return rgb


def encode_image_columns(ticks: Sequence[Any], camera_keys: Sequence[str], quality: int) -> dict[str, Any]:
    """The image fields of one block (see the module docstring)."""
    return {
        "images": {
            key: [encode_jpeg(np.asarray(t.observation[key]), quality) for t in ticks] for key in camera_keys
        },
        "image_frame_index": {
            key: np.asarray([t.image_frame_index[key] for t in ticks], dtype=np.int64) for key in camera_keys
        },
        "image_age_s": {
            key: np.asarray([t.image_age_s[key] for t in ticks], dtype=np.float64) for key in camera_keys
        },
    }


def decode_image_columns(
    blocks: Sequence[Mapping[str, Any]],
    camera_keys: Sequence[str],
    shapes: Mapping[str, tuple[int, ...]],
    decode: bool = True,
) -> tuple[dict[str, Array], dict[str, Array], dict[str, Array]]:
    """(frames (T, H, W, 3) uint8, frame indices (T,), ages (T,)) per camera key over ``blocks``.

    With ``decode=False`` the frames are left out (readers that only need the other columns).
    """
    frames: dict[str, Array] = {}
    index: dict[str, Array] = {}
    ages: dict[str, Array] = {}
    for key in camera_keys:
        shape = tuple(shapes[key])
        parts_i: list[Array] = []
        parts_a: list[Array] = []
        images: list[Array] = []
        for number, block in enumerate(blocks):
            where = f"tick block {number}, camera {key!r}"
            try:
                encoded = block["images"][key]
                block_index = np.asarray(block["image_frame_index"][key], dtype=np.int64)
                block_ages = np.asarray(block["image_age_s"][key], dtype=np.float64)
            except (KeyError, TypeError) as exc:
                raise EpisodeFormatError(f"{where}: the block has no frames for this camera") from exc
            n = len(block["tick"])
            if (
                not isinstance(encoded, list)
                or len(encoded) != n
                or block_index.shape != (n,)
                or block_ages.shape != (n,)
            ):
                raise EpisodeFormatError(f"{where}: frames, indices and ages must have one entry per tick")
            if decode:
                images.extend(decode_jpeg(data, shape, where) for data in encoded)
            parts_i.append(block_index)
            parts_a.append(block_ages)
        index[key] = np.concatenate(parts_i) if parts_i else np.zeros(0, np.int64)
        ages[key] = np.concatenate(parts_a) if parts_a else np.zeros(0, np.float64)
        if decode:
            frames[key] = np.stack(images) if images else np.zeros((0, *shape), np.uint8)
    return frames, index, ages
