"""Tiled detection: the detector on overlapping tiles, so that small persons are found.

In a 224^2 letterbox of a whole 1088x1920 frame a person far from the camera is a few dozen
pixels tall. The detector therefore also runs on square tiles of side ``f x`` the image's
short side (one tiling per fraction ``f``), laid with the given overlap so that they cover
the image, their last row and column flush with its far edges.

Merging the passes:

* A tile cuts persons at its edges. The detector predicts the whole body's circle even for
  a cut person, so a tile's detection is kept only when its body circle (hip centre, radius
  to the circle point), shrunk by :data:`CIRCLE_TOLERANCE`, lies inside the tile on every
  side where the tile does not end at the image's edge.
* The passes' detections are merged by weighted NMS. The detector's face box has a fixed
  size relative to its input (a fifth of it), so its size differs between a tile and the
  whole frame. The merge therefore measures overlap on a box of side
  :data:`MERGE_BOX_PER_RADIUS` x the body radius around the face box's centre: the same size
  for one person in every pass, and small enough that persons side by side stay apart.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from worker.vision.learned.detector import Detection, weighted_nms

#: A tile's detection may stick out of an inner tile edge by this fraction of its radius
#: (the predicted circle holds a margin around the body).
CIRCLE_TOLERANCE = 0.25
#: Side of the box whose overlap merges detections across passes, per body radius.
MERGE_BOX_PER_RADIUS = 0.4


@dataclass(frozen=True)
class Tile:
    """A rectangle ``[x0, x1) x [y0, y1)`` of an image (px) and which of its sides are the
    image's edges (there a cut circle is no sign of a cut person)."""

    x0: int
    y0: int
    x1: int
    y1: int
    image_width: int
    image_height: int

    def holds(self, detection: Detection, tolerance: float = CIRCLE_TOLERANCE) -> bool:
        """Whether the detection's body circle lies inside the tile on its inner sides."""
        (x, y), r = detection.hip_centre, detection.body_radius * (1.0 - tolerance)
        return bool(
            (self.x0 == 0 or x - r >= self.x0)
            and (self.y0 == 0 or y - r >= self.y0)
            and (self.x1 == self.image_width or x + r <= self.x1)
            and (self.y1 == self.image_height or y + r <= self.y1)
        )


def _starts(length: int, side: int, stride: float) -> list[int]:
    if side >= length:
        return [0]
    count = math.ceil((length - side) / stride) + 1
    return [round(i * (length - side) / (count - 1)) for i in range(count)]


def tiles(width: int, height: int, fractions: Iterable[float], overlap: float) -> list[Tile]:
    """Square tiles of side ``f x min(width, height)`` per fraction ``f``, neighbours overlapping
    by ``overlap`` of the side, evenly spread so that they cover the image. A fraction that
    gives one tile holding the whole image adds nothing (the full frame is its own pass)."""
    out = []
    for fraction in fractions:
        side = max(1, round(fraction * min(width, height)))
        stride = max(1.0, side * (1.0 - overlap))
        for y in _starts(height, side, stride):
            for x in _starts(width, side, stride):
                tile = Tile(x, y, min(x + side, width), min(y + side, height), width, height)
                if (tile.x1 - tile.x0, tile.y1 - tile.y0) != (width, height):
                    out.append(tile)
    return out


def shifted(detection: Detection, dx: float, dy: float) -> Detection:
    """The detection moved by ``(dx, dy)`` px (from tile to image coordinates)."""
    x0, y0, x1, y1 = detection.box
    return Detection(
        detection.score, (x0 + dx, y0 + dy, x1 + dx, y1 + dy), detection.keypoints + (dx, dy)
    )


def merge_box(detection: Detection) -> tuple[float, float, float, float]:
    """The scale-free box the merge compares: face-box centre, side 0.4 x the body radius."""
    x0, y0, x1, y1 = detection.box
    cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, MERGE_BOX_PER_RADIUS * detection.body_radius / 2
    return (cx - half, cy - half, cx + half, cy + half)


def merge_passes(detections: list[Detection], iou: float) -> list[Detection]:
    """Weighted NMS over the detections of all passes (image px), on :func:`merge_box`."""
    if not detections:
        return []
    boxes = np.array([merge_box(d) for d in detections])
    return weighted_nms(detections, iou, overlap_boxes=boxes)
