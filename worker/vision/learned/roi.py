"""A rotated square region of interest in an image, and its affine map to a model's crop.

Coordinates are full-image pixels with pixel centres at integers (as in
``worker.vision.cameras``): x to the right, y down. A :class:`Roi` is a square of side
``size`` centred at ``(cx, cy)`` and rotated by ``rotation`` radians, MediaPipe's
``NormalizedRect`` convention: a point at offset ``(a, b)`` from the centre in the ROI's own
axes lies at ``c + R(rotation) (a, b)`` in the image, with ``R(t) = [[cos t, -sin t],
[sin t, cos t]]``; since y points down, a positive rotation turns the ROI clockwise on
screen. The ROI's "up" (``b < 0``) points from the hips to the shoulders.

MediaPipe's pose graphs build the ROI from two alignment points, the hip centre ``p0`` and a
point ``p1`` on the circle that circumscribes the body, lying towards the shoulders
(``AlignmentPointsRectsCalculator``, target angle 90 degrees, then
``RectTransformationCalculator`` with scale 1.25 and ``square_long``)::

    centre   = p0
    size     = 1.25 * 2 |p1 - p0|
    rotation = pi/2 - atan2(-(y1 - y0), x1 - x0)       (normalised to (-pi, pi])

so an upright person (shoulders straight above the hips) has rotation 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The alignment box side is this many times the hip-to-circle distance.
ALIGNMENT_BOX_PER_RADIUS = 2.0
DEFAULT_SCALE = 1.25


def _normalise_angle(angle: float) -> float:
    return angle - 2 * math.pi * math.floor((angle + math.pi) / (2 * math.pi))


@dataclass(frozen=True)
class Roi:
    """A rotated square: centre (px), side (px), rotation (rad, clockwise on screen)."""

    cx: float
    cy: float
    size: float
    rotation: float = 0.0

    @classmethod
    def from_alignment(
        cls, hip_centre: np.ndarray, circle_point: np.ndarray, scale: float = DEFAULT_SCALE
    ) -> Roi:
        """The ROI of MediaPipe's pose graphs from the two alignment points (px, shape (2,))."""
        x0, y0 = (float(v) for v in hip_centre)
        x1, y1 = (float(v) for v in circle_point)
        radius = math.hypot(x1 - x0, y1 - y0)
        rotation = _normalise_angle(math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0))
        return cls(x0, y0, scale * ALIGNMENT_BOX_PER_RADIUS * radius, rotation)

    @classmethod
    def from_box(
        cls,
        box: tuple[float, float, float, float],
        rotation: float = 0.0,
        scale: float = DEFAULT_SCALE,
    ) -> Roi:
        """The ROI around an axis-aligned person box ``(x0, y0, x1, y1)`` px.

        Centred on the box, side ``scale x`` its longer side (a person's box is about the
        alignment box, whose side is the body's extent), rotated by ``rotation`` (0: upright).
        """
        x0, y0, x1, y1 = (float(v) for v in box)
        return cls((x0 + x1) / 2, (y0 + y1) / 2, scale * max(x1 - x0, y1 - y0), rotation)

    def rotation_matrix(self) -> np.ndarray:
        """R(rotation), shape (2, 2): ROI axes -> image axes."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        return np.array([[c, -s], [s, c]])

    def normalised_to_image(self, points: np.ndarray) -> np.ndarray:
        """Points in the ROI's normalised frame ((0, 0) top-left corner, (1, 1) bottom-right;
        shape (n, 2)) -> image px, shape (n, 2)."""
        offsets = (np.asarray(points, dtype=np.float64) - 0.5) * self.size
        return offsets @ self.rotation_matrix().T + (self.cx, self.cy)

    def crop_to_image(self, crop_size: int) -> np.ndarray:
        """Affine map, shape (2, 3), from pixel centres of a ``crop_size``^2 crop of the ROI
        to image px: crop pixel u lies at normalised ``(u + 0.5) / crop_size``."""
        linear = self.rotation_matrix() * (self.size / crop_size)
        origin = self.normalised_to_image(np.array([[0.5 / crop_size, 0.5 / crop_size]]))[0]
        return np.hstack([linear, origin[:, None]])

    def corners(self) -> np.ndarray:
        """The four corners in image px, shape (4, 2) (top-left, top-right, bottom-right,
        bottom-left in the ROI's own axes)."""
        return self.normalised_to_image(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float))

    def bounds(self, width: int, height: int) -> tuple[int, int, int, int] | None:
        """The pixel rectangle ``(x0, y0, x1, y1)`` (x1, y1 exclusive) that holds the ROI,
        clipped to a ``width`` x ``height`` image; None when they do not meet."""
        corners = self.corners()
        x0, y0 = np.floor(corners.min(axis=0)).astype(int)
        x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if x0 >= x1 or y0 >= y1:
            return None
        return int(x0), int(y0), int(x1), int(y1)
