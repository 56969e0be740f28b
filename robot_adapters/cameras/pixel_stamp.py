"""A frame number and a capture time written into an image's pixels, and read back.

The top half of the image is a grid of 16 x 6 black or white cells: 96 bits, most significant
first, of ``number`` (32 bits), the time in microseconds (48 bits) and a CRC-16 of both (the
low 16 bits of CRC-32). Cells are large, so a stamp survives JPEG/MJPG compression and an
``INTER_AREA`` downscale of the whole image to 64 px wide; cropping cuts cells and is not
survived. Used by the fake camera and by tests that follow frames through a real pipeline.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Final

import numpy as np

from robot_adapters.cameras.base import CameraError, Image

COLS: Final = 16
ROWS: Final = 6
_NUMBER_BITS: Final = 32
_TIME_BITS: Final = 48
_CHECK_BITS: Final = 16
MIN_WIDTH_PX: Final = 2 * COLS
MIN_HEIGHT_PX: Final = 4 * ROWS


class StampUnreadable(CameraError):
    """The image carries no valid stamp (wrong layout, too damaged, or checksum mismatch)."""


@dataclass(frozen=True)
class PixelStamp:
    number: int
    time_s: float  # microsecond resolution


def draw_stamp(image: Image, number: int, time_s: float) -> None:
    """Write ``number`` and ``time_s`` (>= 0) into the top half of ``image`` in place."""
    height, width = image.shape[:2]
    if width < MIN_WIDTH_PX or height < MIN_HEIGHT_PX:
        raise ValueError(f"a stamp needs at least {MIN_WIDTH_PX}x{MIN_HEIGHT_PX} px, got {width}x{height}")
    if not 0 <= number < 2**_NUMBER_BITS:
        raise ValueError(f"stamp number must be in [0, 2**32), got {number}")
    time_us = round(time_s * 1e6)
    if not 0 <= time_us < 2**_TIME_BITS:
        raise ValueError(f"stamp time must be in [0, {2**_TIME_BITS / 1e6:.0f}) s, got {time_s}")
    for (top, bottom, left, right), bit in zip(_cells(height, width), _bits(number, time_us), strict=True):
        image[top:bottom, left:right] = 255 if bit else 0


def read_stamp(image: Image) -> PixelStamp:
    """The stamp in ``image``; ``StampUnreadable`` if there is none or it is damaged."""
    height, width = image.shape[:2]
    if width < MIN_WIDTH_PX // 2 or height < MIN_HEIGHT_PX // 2:
        raise StampUnreadable(f"image {width}x{height} is too small to carry a stamp")
    gray = np.asarray(image, dtype=np.float32).mean(axis=2) if image.ndim == 3 else image
    bits = []
    for top, bottom, left, right in _cells(height, width):
        # The central third of the cell: away from edges blurred by compression and resizing.
        dy, dx = max(1, (bottom - top) // 3), max(1, (right - left) // 3)
        centre = gray[top + dy : max(top + dy + 1, bottom - dy), left + dx : max(left + dx + 1, right - dx)]
        bits.append(int(centre.mean() > 127.5))
    value = 0
    for bit in bits:
        value = (value << 1) | bit
    check = value & (2**_CHECK_BITS - 1)
    payload = value >> _CHECK_BITS
    if check != _crc16(payload):
        raise StampUnreadable("stamp checksum mismatch: the image is not stamped or too damaged")
    number = payload >> _TIME_BITS
    time_us = payload & (2**_TIME_BITS - 1)
    return PixelStamp(number=number, time_s=time_us / 1e6)


def _bits(number: int, time_us: int) -> list[int]:
    payload = (number << _TIME_BITS) | time_us
    value = (payload << _CHECK_BITS) | _crc16(payload)
    n_bits = COLS * ROWS
    return [(value >> (n_bits - 1 - i)) & 1 for i in range(n_bits)]


def _crc16(payload: int) -> int:
    data = payload.to_bytes((_NUMBER_BITS + _TIME_BITS) // 8, "big")
    return zlib.crc32(data) & (2**_CHECK_BITS - 1)


def _cells(height: int, width: int) -> list[tuple[int, int, int, int]]:
    """(top, bottom, left, right) of each cell, row by row, over the top half of the image."""
    band = height // 2
    out = []
    for row in range(ROWS):
        top, bottom = round(row * band / ROWS), round((row + 1) * band / ROWS)
        for col in range(COLS):
            out.append((top, bottom, round(col * width / COLS), round((col + 1) * width / COLS)))
    return out
