"""Foreground silhouettes by background subtraction against a plate (paper Sec. 3).

Per pixel, with I the frame's RGB and B the background plate's (grey levels), the colour
difference is split into a brightness and a chromaticity part (Horprasert, Harwood & Davis, "A
statistical approach for real-time robust background subtraction and shadow detection", ICCV
Frame-Rate Workshop 1999):

* brightness ratio ``a = <I, B> / <B, B>``: the scale that brings B closest to I;
* chromaticity distortion ``CD = |I - a B|``: what no brightness change explains (grey levels);
* the brightness part ``BD = |1 - a| |B|`` (grey levels), so that ``|I - B|^2 = BD^2 + CD^2``.

A pixel is foreground when ``sqrt(BD^2 + (w CD)^2) > tau`` (w = ``chroma_weight``: hue changes
count more than brightness changes; tau = ``colour_threshold``, raised to
``NOISE_THRESHOLD_FACTOR`` times the median distance over the image when that is higher: the
background covers most of a capture frame, so the median measures the sensor noise), except
where it looks like a soft shadow: darker than the plate by a ratio inside
``shadow_brightness_range`` with the chromaticity unchanged (``w CD <= tau``).

Clean-up, all with OpenCV: a 3 x 3 majority (median) filter of the binary mask removes single
noisy pixels along the edges (no blur of the images: it smears the person's edges into the
plate, which cost more than it saved); an opening by reconstruction drops the components that
have no core thicker than the ``morphology_radius_px`` disc while thin parts of the kept ones
(hands at low resolution) stay; finally components and holes smaller than
``min_blob_area_px`` are removed / filled. No closing: a closing with the same disc filled the
thin real gaps between the legs or between arm and trunk; the majority filter and the hole
filling already close noise pinholes (docs/notes/foreground.md).
"""

from __future__ import annotations

import cv2
import numpy as np

from worker.vision.foreground.settings import SilhouetteSettings

#: The threshold is raised to this multiple of the image's median colour distance (mostly
#: background pixels: the sensor-noise level) when that is higher (noisy cameras).
NOISE_THRESHOLD_FACTOR = 2.5
#: Side of the majority filter applied to the thresholded mask, pixels (odd).
MAJORITY_FILTER_PX = 3
#: Plate brightness |B| below which the ratio test is meaningless (black plate), grey levels.
MIN_PLATE_BRIGHTNESS = 8.0


class SilhouetteError(ValueError):
    """Frame and background plate do not fit together."""


def _as_rgb(image: np.ndarray, what: str) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise SilhouetteError(f"{what}: expected shape (H, W, 3), got {image.shape}")
    if image.dtype == np.uint8:
        return image.astype(np.float32)
    if np.issubdtype(image.dtype, np.floating):
        # Float images are taken as [0, 1] (synthetic renders), uint8 as grey levels.
        return (image * 255.0).astype(np.float32)
    raise SilhouetteError(f"{what}: expected uint8 or float RGB, got dtype {image.dtype}")


def colour_distance(
    image: np.ndarray, background: np.ndarray, chroma_weight: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brightness ratio, chromaticity distortion and weighted colour distance per pixel.

    image, background: (H, W, 3) RGB (uint8 grey levels or float in [0, 1]). chroma_weight: w of the module docstring.
    Returns (ratio a (H, W) float32; CD (H, W) float32 grey levels; distance
    sqrt(BD^2 + (w CD)^2) (H, W) float32 grey levels).
    """
    I = _as_rgb(image, "image")
    B = _as_rgb(background, "background")
    if I.shape != B.shape:
        raise SilhouetteError(f"image is {I.shape}, background plate is {B.shape}")
    return _colour_distance(I, B, chroma_weight)


def _colour_distance(
    I: np.ndarray, B: np.ndarray, chroma_weight: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """colour_distance on (H, W, 3) float32 grey-level arrays."""
    bb = np.einsum("hwc,hwc->hw", B, B)
    ib = np.einsum("hwc,hwc->hw", I, B)
    dark = bb < MIN_PLATE_BRIGHTNESS**2
    ratio = np.where(dark, 1.0, ib / np.maximum(bb, 1e-6)).astype(np.float32)
    residual = I - ratio[..., None] * B
    cd = np.sqrt(np.einsum("hwc,hwc->hw", residual, residual))
    bd = np.abs(1.0 - ratio) * np.sqrt(bb)
    # On a (near) black plate there is no hue to compare: the plain distance decides.
    plain = np.sqrt(np.einsum("hwc,hwc->hw", I - B, I - B))
    distance = np.where(dark, plain, np.sqrt(bd * bd + (chroma_weight * cd) ** 2))
    return ratio, cd.astype(np.float32), distance.astype(np.float32)


def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def remove_small_components(mask: np.ndarray, min_area_px: int) -> np.ndarray:
    """Drop 8-connected foreground components and fill 4-connected holes (background components
    not touching the image border) smaller than ``min_area_px``. mask: (H, W) bool."""
    if min_area_px <= 0:
        return mask
    out = mask.copy()
    n, labels, stats, _ = cv2.connectedComponentsWithStats(out.astype(np.uint8), connectivity=8)
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_area_px)
    small = small[small > 0]
    if small.size:
        out[np.isin(labels, small)] = False
    n, labels, stats, _ = cv2.connectedComponentsWithStats((~out).astype(np.uint8), connectivity=4)
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    w, h = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    H, W = out.shape
    inner = (x > 0) & (y > 0) & (x + w < W) & (y + h < H)
    holes = np.flatnonzero(inner & (stats[:, cv2.CC_STAT_AREA] < min_area_px))
    holes = holes[holes > 0]
    if holes.size:
        out[np.isin(labels, holes)] = True
    return out


def foreground_mask(
    image: np.ndarray, background: np.ndarray, settings: SilhouetteSettings | None = None
) -> np.ndarray:
    """Silhouette F_c of one frame by background subtraction (module docstring).

    image: (H, W, 3) RGB frame, uint8 (grey levels) or float in [0, 1].
    background: (H, W, 3) RGB background plate of the same camera, same conventions.
    settings: thresholds (``TrackingSettings.silhouettes``); defaults when None.
    Returns (H, W) bool, True on the foreground.
    """
    settings = SilhouetteSettings() if settings is None else settings
    I = _as_rgb(image, "image")
    B = _as_rgb(background, "background")
    if I.shape != B.shape:
        raise SilhouetteError(f"image is {I.shape}, background plate is {B.shape}")
    ratio, cd, distance = _colour_distance(I, B, settings.chroma_weight)
    tau = max(settings.colour_threshold, NOISE_THRESHOLD_FACTOR * float(np.median(distance)))
    low, high = settings.shadow_brightness_range
    shadow = (ratio >= low) & (ratio <= high) & (settings.chroma_weight * cd <= tau)
    mask = (distance > tau) & ~shadow
    mask = cv2.medianBlur(mask.astype(np.uint8) * 255, MAJORITY_FILTER_PX) > 127
    r = settings.morphology_radius_px
    if r > 0:
        mask = open_by_reconstruction(mask, r)
    return remove_small_components(mask, settings.min_blob_area_px)


def open_by_reconstruction(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Opening by reconstruction: the 8-connected components of ``mask`` (H, W) bool that
    survive an erosion by a disc of ``radius_px`` pixels, kept whole.

    A plain opening removes speckle but also every structure thinner than the disc (hands,
    fingers at low resolution); this keeps thin parts attached to a thick body and drops only
    components with no thick core.
    """
    m = mask.astype(np.uint8)
    core = cv2.erode(m, _disc(radius_px)) > 0
    n, labels_mat = cv2.connectedComponents(m, connectivity=8)
    labels = np.asarray(labels_mat, dtype=np.int64)
    keep = np.zeros(n, dtype=bool)
    keep[np.unique(labels[core])] = True
    keep[0] = False
    return keep[labels]
