"""Fit an image to an output resolution: centre crop to the output's aspect ratio, then
``cv2.resize`` with ``INTER_AREA`` (pixel-area averaging: no aliasing when shrinking, as from
640x480 to a policy's 128x128). Runs on a camera's capture thread, never the caller's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot_adapters.cameras.base import CameraDependencyMissing, Image


def center_crop_to_aspect(image: Image, width: int, height: int) -> Image:
    """The largest centred region of ``image`` with aspect ``width / height`` (a view, no copy)."""
    if width < 1 or height < 1:
        raise ValueError(f"output resolution must be positive, got {width}x{height}")
    rows, cols = image.shape[:2]
    # Compare cols/rows with width/height without floats: cols * height vs width * rows.
    if cols * height > width * rows:  # too wide: keep all rows
        keep = max(1, round(rows * width / height))
        left = (cols - keep) // 2
        return image[:, left : left + keep]
    keep = max(1, round(cols * height / width))  # too tall (or exact): keep all columns
    top = (rows - keep) // 2
    return image[top : top + keep, :]


def fit_to_resolution(image: Image, width: int, height: int) -> Image:
    """``image`` (h, w, 3) cropped and resized to (height, width, 3); itself if it already fits."""
    if image.shape[0] == height and image.shape[1] == width:
        return image
    cropped = center_crop_to_aspect(image, width, height)
    if cropped.shape[0] == height and cropped.shape[1] == width:
        return np.ascontiguousarray(cropped)
    cv2 = import_cv2()
    resized = cv2.resize(np.ascontiguousarray(cropped), (width, height), interpolation=cv2.INTER_AREA)
    return np.asarray(resized, dtype=np.uint8)


def import_cv2() -> Any:
    """``cv2``, or ``CameraDependencyMissing`` saying how to install it."""
    try:
        import cv2
    except ImportError as exc:
        raise CameraDependencyMissing(
            "OpenCV is needed to open video devices and to resize camera frames: "
            "pip install -e '.[cameras]' (opencv-python-headless)"
        ) from exc
    return cv2
