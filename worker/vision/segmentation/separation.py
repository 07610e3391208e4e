"""Frames in which the persons stand apart in every view: labelled without the MRF.

Algorithm 2 segments every frame (appearance fit, shape prior, MRF of eq. (12)-(17)). When in
every view the persons' projections at the previous frame, each boxed and widened by a margin,
do not meet, no foreground pixel is contested: each one lies nearer to one person's box than
to any other, and the persons cannot have moved across the gap in one frame (the margin bounds
the frame-to-frame image motion). Such a frame is labelled by nearest box, the labelling the MRF
is there to find, without its cost (the appearance fit, the 300 pose samples of the prior and
the graph cuts), which dominates the frame time of persons who are not touching. A frame in
which any view's boxes meet is segmented in full, as the paper does.

Not in the paper: ``SegmentationSettings.separation_margin_fraction`` = None switches it off
(the ``paper`` profile).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.segmentation.state import PersonState


def person_boxes(
    camera: Camera, persons: Sequence[PersonState], margin_fraction: float
) -> np.ndarray | None:
    """(K, 4) float64 boxes (x0, y0, x1, y1), pixels, of the persons' projected surfaces in
    ``camera``, each widened on every side by ``margin_fraction`` of its longer side; None when
    a person has a vertex behind the camera (no box can be trusted then)."""
    boxes = np.zeros((len(persons), 4))
    for k, person in enumerate(persons):
        px, depth = camera.project_with_depth(person.surface())
        if not np.all(depth > 0) or not np.all(np.isfinite(px)):
            return None
        lo, hi = px.min(axis=0), px.max(axis=0)
        margin = margin_fraction * float(np.max(hi - lo))
        boxes[k] = (*(lo - margin), *(hi + margin))
    return boxes


def boxes_apart(boxes: np.ndarray) -> bool:
    """Whether no two of the (K, 4) boxes overlap."""
    for a in range(len(boxes)):
        for b in range(a + 1, len(boxes)):
            if (
                boxes[a, 0] < boxes[b, 2]
                and boxes[b, 0] < boxes[a, 2]
                and boxes[a, 1] < boxes[b, 3]
                and boxes[b, 1] < boxes[a, 3]
            ):
                return False
    return True


def separated_views(
    cameras: Sequence[Camera], persons: Sequence[PersonState], margin_fraction: float | None
) -> list[np.ndarray] | None:
    """Per view the (K, 4) widened boxes when the persons are apart in every view, else None
    (also when ``margin_fraction`` is None, one person or fewer, or a box is untrustworthy)."""
    if margin_fraction is None or len(persons) < 2:
        return None
    out = []
    for camera in cameras:
        boxes = person_boxes(camera, persons, margin_fraction)
        if boxes is None or not boxes_apart(boxes):
            return None
        out.append(boxes)
    return out


def label_by_boxes(
    foreground: np.ndarray, boxes: np.ndarray, person_ids: Sequence[int]
) -> np.ndarray:
    """(H, W) uint8 labels: each foreground pixel (H, W) bool takes the person whose box
    (K, 4) is nearest (distance 0 inside), 0 elsewhere."""
    foreground = np.asarray(foreground, dtype=bool)
    ys, xs = np.nonzero(foreground)
    centres = np.stack([xs, ys], axis=1).astype(np.float64)  # pixel centres (cameras.py)
    gap = np.maximum(
        np.maximum(boxes[None, :, :2] - centres[:, None], centres[:, None] - boxes[None, :, 2:]),
        0.0,
    )  # (N, K, 2) distance outside each box along x and y
    nearest = np.argmin(np.einsum("nkd,nkd->nk", gap, gap), axis=1)
    labels = np.zeros(foreground.shape, np.uint8)
    labels[ys, xs] = np.asarray(person_ids, dtype=np.uint8)[nearest]
    return labels


__all__ = ["boxes_apart", "label_by_boxes", "person_boxes", "separated_views"]
