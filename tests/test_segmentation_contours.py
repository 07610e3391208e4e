"""Contour labelling of paper Sec. 5.3 (worker.vision.segmentation.contours)."""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.segmentation.contours import label_contours, person_boundaries, window_mean_depth
from worker.vision.segmentation.state import SegmentationShapeError

#: Depths compared after float32 box filters, metres.
DEPTH_ATOL_M = 1e-5
#: Depth of the nearer / farther person's model in the constructed scene, metres.
NEAR_M, FAR_M = 2.0, 3.0
#: Neighbourhood half side, pixels.
RADIUS_PX = 2


def _two_persons() -> tuple[np.ndarray, np.ndarray]:
    """Person 1 (near) in front of person 2 (far): labels and per-person model depths.

    Person 2's model is a wide box, person 1's a narrower box overlapping it on columns
    8..13; the labelling shows person 1 in front where they overlap.
    """
    h, w = 20, 24
    depth = np.full((2, h, w), np.inf, dtype=np.float32)
    depth[0, 4:16, 8:14] = NEAR_M  # person 1
    depth[1, 2:18, 2:20] = FAR_M  # person 2, partly hidden by person 1
    labels = np.zeros((h, w), dtype=np.uint8)
    labels[2:18, 2:20] = 2
    labels[4:16, 8:14] = 1
    return labels, depth


def test_boundary_pixels_between_persons():
    labels, _ = _two_persons()
    boundary = person_boundaries(labels)
    # Band on both sides of person 1's edge with person 2, none on the background edges.
    assert boundary[10, 7] and boundary[10, 8] and boundary[10, 13] and boundary[10, 14]
    assert not boundary[10, 2] and not boundary[10, 10] and not boundary[2, 10]


def test_window_mean_depth_ignores_uncovered_pixels():
    depth = np.full((5, 5), np.inf, dtype=np.float32)
    depth[2, 2] = 1.0
    depth[2, 3] = 3.0
    mean = window_mean_depth(depth, 1)
    assert mean[2, 2] == pytest.approx(2.0, abs=DEPTH_ATOL_M)
    assert mean[1, 1] == pytest.approx(1.0, abs=DEPTH_ATOL_M)
    assert np.isinf(mean[0, 0])


def test_contours_between_persons_go_to_the_nearer_person():
    labels, depth = _two_persons()
    contours = label_contours(labels, depth, np.array([1, 2]), RADIUS_PX)
    boundary = person_boundaries(labels)
    # Every boundary pixel between the two persons is person 1's contour (nearer) ...
    assert np.all(contours[boundary] == 1)
    # ... including the occluded side's band, which keeps its label 2 in the labelling.
    assert labels[10, 7] == 2 and contours[10, 7] == 1
    # Background edges stay with their own person.
    assert contours[10, 2] == 2 and contours[2, 10] == 2 and contours[17, 19] == 2
    # Interior pixels are no contour.
    assert contours[10, 4] == 0 and contours[10, 10] == 0


def test_depth_decides_not_the_labelling():
    """Same labelling, but person 2's model is the nearer one there: the band is person 2's."""
    labels, depth = _two_persons()
    depth[0][np.isfinite(depth[0])] = FAR_M + 1.0  # person 1 now behind person 2
    contours = label_contours(labels, depth, np.array([1, 2]), RADIUS_PX)
    assert np.all(contours[person_boundaries(labels)] == 2)


def test_label_contours_checks_shapes():
    labels, depth = _two_persons()
    with pytest.raises(SegmentationShapeError, match=r"expected shape \(2, 20, 24\)"):
        label_contours(labels, depth[:, :10], np.array([1, 2]), RADIUS_PX)
