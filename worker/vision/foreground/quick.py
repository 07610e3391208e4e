"""A cheap foreground for the service's foreground-only pipeline: no shadow test, no colour model.

A pixel is foreground when its largest channel difference from the background exceeds
``DIFFERENCE_THRESHOLD`` grey levels, then a ``OPENING_KERNEL_PX`` square opening removes
speckle (``cv2.absdiff``, ``cv2.morphologyEx``). Without a plate the background is the
per-pixel median of up to ``MEDIAN_FRAMES`` evenly spaced frames. Sec. 3's subtraction
(``subtraction.py``) is what tracking uses; this one is for smoke and fault tests of the queue,
where speed and exact pixel counts on flat test images matter more than shadows.
"""

from __future__ import annotations

import cv2
import numpy as np

from worker.vision.bundle import Bundle

DIFFERENCE_THRESHOLD = 25
"""A pixel is foreground when some channel differs from the background by more than this,
grey levels (0..255)."""

OPENING_KERNEL_PX = 3
"""Side of the square structuring element of the opening that removes speckle, pixels."""

MEDIAN_FRAMES = 15
"""Frames in the median background of a camera without a plate."""


def median_background(bundle: Bundle, cam: str) -> np.ndarray:
    """The bundle's plate of ``cam``, else the per-pixel median of up to MEDIAN_FRAMES evenly
    spaced frames. (H, W, 3) uint8 RGB."""
    plate = bundle.background(cam)
    if plate is not None:
        return plate
    n = bundle.n_frames
    picks = np.unique(np.linspace(0, n - 1, min(n, MEDIAN_FRAMES)).round().astype(int))
    stack = np.stack([bundle.image(cam, int(i)) for i in picks])
    return np.median(stack, axis=0).astype(np.uint8)


def difference_mask(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """(H, W) bool foreground of ``image`` against ``background`` (both (H, W, 3) uint8)."""
    if image.shape != background.shape or image.ndim != 3:
        raise ValueError(
            f"image and background must be the same (H, W, 3); got {image.shape} and "
            f"{background.shape}"
        )
    diff = cv2.absdiff(image, background).max(axis=2)
    mask = (diff > DIFFERENCE_THRESHOLD).astype(np.uint8)
    kernel = np.ones((OPENING_KERNEL_PX, OPENING_KERNEL_PX), np.uint8)
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel).astype(bool)
