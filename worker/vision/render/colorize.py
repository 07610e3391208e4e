"""Colour images of label and depth maps, for people to look at and for golden images."""

from __future__ import annotations

import cv2
import numpy as np

from worker.vision.render.errors import expect_shape

BACKGROUND_RGB = (0, 0, 0)
"""Colour of background pixels in every colourised map."""

PERSON_RGB = (
    (230, 57, 70),
    (29, 120, 220),
    (46, 180, 90),
    (245, 170, 30),
    (150, 80, 200),
    (30, 190, 200),
    (240, 110, 180),
    (140, 140, 60),
)
"""Colours of persons 1, 2, ... (repeating after the last)."""

PART_RGB = (
    (228, 26, 28),
    (55, 126, 184),
    (77, 175, 74),
    (152, 78, 163),
    (255, 127, 0),
    (255, 255, 51),
    (166, 86, 40),
    (247, 129, 191),
    (153, 153, 153),
    (102, 194, 165),
    (252, 141, 98),
    (141, 160, 203),
    (231, 138, 195),
    (166, 216, 84),
    (255, 217, 47),
    (229, 196, 148),
)
"""Colours of body parts 0, 1, ... (repeating after the last)."""


def _check_map(name: str, labels: np.ndarray) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise expect_shape(name, labels.shape, "(H, W)")
    return labels


def person_palette() -> np.ndarray:
    """(256, 3) uint8: colour of person map value v (0 = background)."""
    palette = np.empty((256, 3), dtype=np.uint8)
    palette[0] = BACKGROUND_RGB
    colours = np.array(PERSON_RGB, dtype=np.uint8)
    palette[1:] = colours[np.arange(255) % len(colours)]
    return palette


def part_palette() -> np.ndarray:
    """(256, 3) uint8: colour of part id p at index p + 1 (index 0 = background)."""
    palette = np.empty((256, 3), dtype=np.uint8)
    palette[0] = BACKGROUND_RGB
    colours = np.array(PART_RGB, dtype=np.uint8)
    palette[1:] = colours[np.arange(255) % len(colours)]
    return palette


def colorize_persons(person: np.ndarray) -> np.ndarray:
    """person: (H, W) uint8 person map (0 = background) -> (H, W, 3) uint8 RGB."""
    person = _check_map("colorize_persons person", person)
    return person_palette()[person.astype(np.uint8)]


def colorize_parts(part: np.ndarray, person: np.ndarray | None = None) -> np.ndarray:
    """Colour a body-part map; with ``person`` given, even person ids are drawn darker so
    that the same part of two persons can be told apart.

    part: (H, W) int16, -1 = background. person: (H, W) uint8 or None.
    Returns (H, W, 3) uint8 RGB.
    """
    part = _check_map("colorize_parts part", part)
    index = (part.astype(np.int64) + 1) % 256
    index[part < 0] = 0
    rgb = part_palette()[index]
    if person is not None:
        person = _check_map("colorize_parts person", person)
        if person.shape != part.shape:
            raise expect_shape("colorize_parts person", person.shape, str(part.shape))
        dark = (person > 0) & (person % 2 == 0)
        rgb[dark] = (rgb[dark].astype(np.uint16) * 3 // 5).astype(np.uint8)
    return rgb


def colorize_depth(
    depth: np.ndarray, near: float | None = None, far: float | None = None
) -> np.ndarray:
    """Colour a depth map (OpenCV's TURBO colour map), near = red end, background black.

    depth: (H, W) float32 metres, inf where nothing is hit.
    near, far: depth range in metres mapped onto the colour map; default the finite range.
    Returns (H, W, 3) uint8 RGB.
    """
    depth = _check_map("colorize_depth depth", depth)
    finite = np.isfinite(depth)
    rgb = np.zeros(depth.shape + (3,), dtype=np.uint8)
    if not np.any(finite):
        return rgb
    lo = float(depth[finite].min()) if near is None else float(near)
    hi = float(depth[finite].max()) if far is None else float(far)
    span = max(hi - lo, 1e-12)
    level = np.zeros(depth.shape, dtype=np.float64)
    level[finite] = 1.0 - np.clip((depth[finite] - lo) / span, 0.0, 1.0)
    coloured = cv2.applyColorMap(np.round(level * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb[finite] = coloured[finite][:, ::-1]
    return rgb
