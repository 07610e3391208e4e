"""Foreground of every view for person finding: the bundle's plate, or a temporal median.

When a bundle has ``backgrounds/<cam>.png`` that plate is the background; otherwise the
background is the per-pixel temporal median of ``samples`` frames spread evenly over the
sequence: a pixel shows the empty scene in most frames as long as the performers move (a
person standing still in more than half of the sampled frames becomes background there, the
known limit of the method). The foreground itself is the background subtraction of
``worker/tracking/silhouettes.py`` (paper Sec. 3: brightness / chromaticity distance, shadow
test, majority filter, opening by reconstruction, small-blob removal), reused unchanged.

Medians are cached per (bundle folder, camera, samples, frame count) for the life of the
process: a 100-frame 1088 x 1920 video costs about a second per camera to sample.
"""

from __future__ import annotations

import threading

import numpy as np

from worker.bundle import Bundle
from worker.tracking.settings import SilhouetteSettings
from worker.tracking.silhouettes import foreground_mask

#: Background-subtraction settings for person finding: the tracker's defaults but a doubled
#: chromaticity weight. With weight 2 the soft-shadow test took skin in front of a plate of
#: similar hue but brighter for shadow (synthetic bundle hug, 2 persons, seed 3, cam06: both
#: heads lost, mask IoU 0.857; weight 4: 0.968), and one lost head takes the whole head off
#: the visual hull.
FIND_SILHOUETTE_SETTINGS = SilhouetteSettings(chroma_weight=4.0)
#: Default number of frames sampled for the temporal median (evenly over the sequence).
DEFAULT_MEDIAN_SAMPLES = 25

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


def temporal_median_background(
    bundle: Bundle, cam: str, *, samples: int = DEFAULT_MEDIAN_SAMPLES
) -> np.ndarray:
    """Per-pixel median of ``samples`` evenly spaced frames of camera ``cam``.

    Returns (H, W, 3) uint8 RGB (the median per channel, rounded). Cached (module docstring).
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
    median = np.median(stack, axis=0).round().astype(np.uint8)
    with _cache_lock:
        _cache[key] = median
    return median.copy()


def background_plate(
    bundle: Bundle, cam: str, *, samples: int = DEFAULT_MEDIAN_SAMPLES
) -> np.ndarray:
    """The bundle's ``backgrounds/<cam>.png`` when present, else the temporal median.
    (H, W, 3) uint8 RGB."""
    plate = bundle.background(cam)
    if plate is not None:
        return plate
    return temporal_median_background(bundle, cam, samples=samples)


def foreground_masks(
    bundle: Bundle,
    frame_index: int,
    *,
    settings: SilhouetteSettings | None = None,
    samples: int = DEFAULT_MEDIAN_SAMPLES,
) -> dict[str, np.ndarray]:
    """Foreground of frame ``frame_index`` in every camera of ``bundle``.

    settings: background-subtraction thresholds (FIND_SILHOUETTE_SETTINGS when None).
    samples: frames of the temporal median for cameras without a plate.
    Returns camera name -> (H, W) bool, True on the foreground, in bundle camera order.
    """
    settings = FIND_SILHOUETTE_SETTINGS if settings is None else settings
    return {
        cam: foreground_mask(
            bundle.image(cam, frame_index), background_plate(bundle, cam, samples=samples), settings
        )
        for cam in bundle.cameras
    }
