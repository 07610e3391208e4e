"""Image resampling helpers shared by the detector and the landmark crop.

Pixel centres sit at integers. Shrinking an image by an integer factor ``k`` with
``cv2.INTER_AREA`` (its box-average fast path, about 3x faster than a non-integer factor)
maps ``x`` to ``(x - (k - 1) / 2) / k``; a resize by ``s`` maps ``x`` to ``s (x + 0.5) - 0.5``.
"""

from __future__ import annotations

import cv2
import numpy as np


def compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The affine map (2, 3) ``outer o inner`` of two (2, 3) affine maps."""
    return outer[:, :2] @ inner + np.hstack([np.zeros((2, 2)), outer[:, 2:]])


def integer_shrink(image: np.ndarray, factor: float) -> tuple[np.ndarray, np.ndarray]:
    """Shrink by the largest integer ``k <= factor`` by box averaging (no shrink when k < 2).

    Returns the small image and the affine map (2, 3) from image px to small px. The last
    ``h mod k`` rows and ``w mod k`` columns are dropped.
    """
    k = int(factor)
    if k < 2:
        return image, np.array([[1.0, 0, 0], [0, 1.0, 0]])
    h, w = image.shape[:2]
    h2, w2 = max(1, h // k), max(1, w // k)
    small = cv2.resize(image[: h2 * k, : w2 * k], (w2, h2), interpolation=cv2.INTER_AREA)
    offset = -(k - 1) / (2 * k)
    return small, np.array([[1 / k, 0, offset], [0, 1 / k, offset]])


def resize_map(width: int, height: int, new_width: int, new_height: int) -> np.ndarray:
    """The affine map (2, 3) of ``cv2.resize`` from ``width x height`` to the new size."""
    sx, sy = new_width / width, new_height / height
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5]])
