"""The background of a camera: the bundle's plate, or a temporal mode of its frames.

When a bundle has ``backgrounds/<cam>.png`` that plate is the background; otherwise the
background is estimated from ``samples`` frames spread evenly over the sequence: per pixel,
the mean of the largest group of samples that agree in colour (every channel within a
tolerance of one sample; ``temporal_mode``). The tolerance follows the footage's noise
(``mode_tolerance``): ``MODE_NOISE_FACTOR`` times the median largest channel difference
between successive samples (mostly static scene: the noise), at least ``MIN_MODE_TOLERANCE``.

The empty scene looks the same in every frame that shows it, while a moving, textured person
shows a different colour in nearly every frame, so the scene wins a pixel that is covered in
most of the samples as long as no single colour of the person stays there longer (a median
needs the scene in more than half of them). A person standing still becomes background: the
known limit of the method. Measurements: docs/notes/foreground.md.

Backgrounds are cached per (bundle folder, camera, samples, frame count) for the life of the
process: sampling a long video costs seconds per camera.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from worker.vision.bundle import Bundle

#: Default number of frames sampled for the temporal background (evenly over the sequence).
DEFAULT_BACKGROUND_SAMPLES = 25
#: Two samples of a pixel agree when no channel differs by more than the tolerance: this many
#: times the median largest channel difference of successive samples (for Gaussian noise of
#: std s that median is ~1.8 s and the 99th percentile ~4.2 s), grey levels ...
MODE_NOISE_FACTOR = 3.0
#: ... and at least this, grey levels (noise-free renders; lossless static video).
MIN_MODE_TOLERANCE = 3
#: Every this many pixels along each axis enter the noise estimate.
NOISE_STRIDE_PX = 4

_cache: dict[tuple[str, str, int, int], np.ndarray] = {}
_cache_lock = threading.Lock()


class BackgroundError(ValueError):
    """No background can be formed for a camera (unknown camera, too few samples)."""


def sample_indices(n_frames: int, samples: int) -> np.ndarray:
    """``min(samples, n_frames)`` distinct frame indices spread evenly over ``n_frames``
    (first and last included), (S,) int."""
    if samples < 1:
        raise BackgroundError(f"samples: expected >= 1, got {samples}")
    if n_frames < 1:
        raise BackgroundError("the bundle has no frames")
    count = min(samples, n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, count)).astype(int))


def _check_stack(stack: np.ndarray) -> np.ndarray:
    stack = np.ascontiguousarray(stack, dtype=np.uint8)
    if stack.ndim != 4 or stack.shape[3] != 3 or len(stack) == 0:
        raise BackgroundError(f"stack: expected (S, H, W, 3) with S >= 1, got {stack.shape}")
    return stack


def mode_tolerance(stack: np.ndarray) -> int:
    """The agreement tolerance of ``temporal_mode`` for these samples, grey levels (module
    docstring). stack: (S, H, W, 3) uint8."""
    stack = _check_stack(stack)
    if len(stack) < 2:
        return MIN_MODE_TOLERANCE
    sub = stack[:, ::NOISE_STRIDE_PX, ::NOISE_STRIDE_PX].astype(np.int16)
    largest = np.abs(np.diff(sub, axis=0)).max(axis=3)  # (S-1, h, w)
    return max(MIN_MODE_TOLERANCE, int(np.ceil(MODE_NOISE_FACTOR * np.median(largest))))


def temporal_mode(stack: np.ndarray, tolerance: int | None = None) -> np.ndarray:
    """Per pixel, the mean colour of the largest group of samples that agree (module docstring).

    stack: (S, H, W, 3) uint8 RGB samples. A sample's group is every sample whose channels all
    lie within ``tolerance`` grey levels of it (None: ``mode_tolerance(stack)``); the sample
    with the largest group (the first on ties) picks it. Returns (H, W, 3) uint8, the group's
    mean rounded.
    """
    # By hand because neither OpenCV nor scipy has a per-pixel mode of colour samples; the
    # pairwise tests are OpenCV's (absdiff + inRange: one SIMD pass per pair, ~S^2/2 passes).
    stack = _check_stack(stack)
    if tolerance is None:
        tolerance = mode_tolerance(stack)
    n = len(stack)
    low, high = (0, 0, 0), (tolerance,) * 3
    counts = np.zeros(stack.shape[:3], np.uint16)  # (S, H, W) group sizes, self excluded
    for s in range(n):
        for t in range(s + 1, n):
            near = cv2.inRange(cv2.absdiff(stack[s], stack[t]), low, high) & 1
            counts[s] += near
            counts[t] += near
    best = counts.argmax(axis=0)  # (H, W)
    reference = np.take_along_axis(stack, best[None, :, :, None], axis=0)[0]
    total = np.zeros(stack.shape[1:], np.float32)
    members = np.zeros(stack.shape[1:3], np.float32)
    for s in range(n):
        near = cv2.inRange(cv2.absdiff(stack[s], reference), low, high) & 1
        total += stack[s] * near[:, :, None]  # uint8: a sample or 0
        members += near
    return np.round(total / members[:, :, None]).astype(np.uint8)


def temporal_background(
    bundle: Bundle, cam: str, *, samples: int = DEFAULT_BACKGROUND_SAMPLES
) -> np.ndarray:
    """The empty scene of camera ``cam`` from ``samples`` evenly spaced frames
    (``temporal_mode``).

    Returns (H, W, 3) uint8 RGB. Cached (module docstring).
    Raises BackgroundError for an unknown camera or samples < 1.
    """
    if cam not in bundle.cameras:
        raise BackgroundError(
            f"unknown camera {cam!r}; bundle cameras: {', '.join(bundle.cameras)}"
        )
    key = (str(bundle.root), cam, int(samples), bundle.n_frames)
    with _cache_lock:
        cached = _cache.get(key)
    if cached is not None:
        return cached.copy()
    indices = sample_indices(bundle.n_frames, samples)
    stack = np.stack([bundle.image(cam, int(i)) for i in indices])  # (S, H, W, 3) uint8
    background = temporal_mode(stack)
    with _cache_lock:
        _cache[key] = background
    return background.copy()


def background_plate(
    bundle: Bundle, cam: str, *, samples: int = DEFAULT_BACKGROUND_SAMPLES
) -> np.ndarray:
    """The bundle's ``backgrounds/<cam>.png`` when present, else the temporal background.
    (H, W, 3) uint8 RGB."""
    plate = bundle.background(cam)
    if plate is not None:
        return plate
    return temporal_background(bundle, cam, samples=samples)
