"""Geometry of the learned-evidence stage without a model: anchors, letterbox, ROI, crop, NMS,
tiles."""

from __future__ import annotations

import math

import numpy as np

from worker.vision.learned import Roi
from worker.vision.learned.detector import Detection, letterbox, ssd_anchor_centres, weighted_nms
from worker.vision.learned.landmarks import crop
from worker.vision.learned.tiles import tiles


def test_the_anchors_are_the_2254_of_the_detector() -> None:
    anchors = ssd_anchor_centres()
    assert anchors.shape == (2254, 2)
    # stride 8: 28 x 28 cells, 2 anchors each, the first at the first cell's centre
    np.testing.assert_allclose(anchors[0], [0.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(anchors[1], anchors[0])
    np.testing.assert_allclose(anchors[2], [1.5 / 28, 0.5 / 28])
    # stride 16 starts after 1568 anchors, stride 32 (6 per cell) after 1960
    np.testing.assert_allclose(anchors[1568], [0.5 / 14, 0.5 / 14])
    np.testing.assert_allclose(anchors[1960:1966], np.tile([0.5 / 7, 0.5 / 7], (6, 1)))
    np.testing.assert_allclose(anchors[-1], [6.5 / 7, 6.5 / 7])


def test_the_letterbox_keeps_the_aspect_ratio_and_maps_points_back() -> None:
    image = np.zeros((1920, 1088, 3), np.uint8)
    image[900:1020, 500:588] = 255
    boxed, to_box = letterbox(image)
    assert boxed.shape == (224, 224, 3)
    assert boxed[:, :40].max() == 0 and boxed[:, -40:].max() == 0  # black side bars
    ys, xs = np.nonzero(boxed[:, :, 0] > 127)
    centre = to_box[:, :2] @ [543.5, 959.5] + to_box[:, 2]
    np.testing.assert_allclose([xs.mean(), ys.mean()], centre, atol=0.6)
    np.testing.assert_allclose(centre, [111.5, 111.5], atol=0.6)


def test_an_upright_alignment_gives_an_unrotated_roi() -> None:
    roi = Roi.from_alignment(np.array([500.0, 1000.0]), np.array([500.0, 600.0]))
    assert roi.rotation == 0.0
    assert roi.size == 1.25 * 2 * 400
    # shoulders to the right of the hips: the ROI's up points right (quarter turn clockwise)
    lying = Roi.from_alignment(np.array([500.0, 1000.0]), np.array([900.0, 1000.0]))
    assert math.isclose(lying.rotation, math.pi / 2)
    up = lying.normalised_to_image(np.array([[0.5, 0.0]]))[0]
    np.testing.assert_allclose(up, [500 + lying.size / 2, 1000], atol=1e-9)


def test_the_crop_follows_the_rotated_roi() -> None:
    image = np.zeros((800, 600, 3), np.uint8)
    image[195:206, 395:406] = 255  # a dot at (400, 200)
    roi = Roi(300.0, 300.0, 400.0, math.pi / 4)
    patch = crop(image, roi, size=256)
    ys, xs = np.nonzero(patch[:, :, 0] > 127)
    u = np.array([xs.mean(), ys.mean()])
    to_image = roi.crop_to_image(256)
    np.testing.assert_allclose(to_image[:, :2] @ u + to_image[:, 2], [400, 200], atol=1.0)
    # the same through the shrinking path (ROI far larger than the crop)
    big = Roi(300.0, 300.0, 1000.0, math.pi / 4)
    ys, xs = np.nonzero(crop(image, big, size=64)[:, :, 0] > 20)
    to_image = big.crop_to_image(64)
    np.testing.assert_allclose(
        to_image[:, :2] @ [xs.mean(), ys.mean()] + to_image[:, 2], [400, 200], atol=6.0
    )


def _detection(score: float, x: float, y: float) -> Detection:
    keypoints = np.array([[x, y + 100], [x, y - 200], [x, y], [x, y - 100]], float)
    return Detection(score, (x - 20, y - 20, x + 20, y + 20), keypoints)


def test_weighted_nms_merges_overlapping_detections_by_score() -> None:
    merged = weighted_nms(
        [_detection(0.6, 110, 100), _detection(0.9, 100, 100), _detection(0.8, 400, 100)], 0.3
    )
    assert [d.score for d in merged] == [0.9, 0.8]
    np.testing.assert_allclose(merged[0].box[0], (0.9 * 80 + 0.6 * 90) / 1.5)
    np.testing.assert_allclose(merged[0].hip_centre, [(0.9 * 100 + 0.6 * 110) / 1.5, 200])
    np.testing.assert_allclose(merged[1].hip_centre, [400, 200])


def test_the_tiles_overlap_and_cover_the_image() -> None:
    layout = tiles(1088, 1920, (1.0, 0.5), 0.5)
    covered = np.zeros((1920, 1088), bool)
    for tile in layout:
        covered[tile.y0 : tile.y1, tile.x0 : tile.x1] = True
        assert tile.x1 - tile.x0 == tile.y1 - tile.y0 in (1088, 544)
    assert covered.all()
    assert [(t.y0, t.y1) for t in layout if t.x1 - t.x0 == 1088] == [
        (0, 1088),
        (416, 1504),
        (832, 1920),
    ]
    assert tiles(500, 500, (1.0,), 0.5) == []  # one tile would be the whole frame


def test_a_tile_keeps_only_detections_whose_body_circle_it_holds() -> None:
    (top, middle, bottom) = tiles(1088, 1920, (1.0,), 0.5)
    # hip centre (500, 600), radius 300, 3/4 of it counted (CIRCLE_TOLERANCE): y 375..825
    person = _detection(0.9, 500, 500)
    assert top.holds(person)  # the top, left and right sides are the image's edges
    assert not middle.holds(person)  # its top edge (416) cuts the circle
    low = _detection(0.9, 500, 1400)  # hip (500, 1500): the circle reaches the image's bottom
    assert bottom.holds(low) and not middle.holds(low)


def test_a_landscape_letterbox_pads_top_and_bottom() -> None:
    image = np.full((1080, 1920, 3), 200, np.uint8)
    boxed, to_box = letterbox(image)
    assert boxed[:40].max() == 0 and boxed[-40:].max() == 0
    assert boxed[112, :].min() > 150
    np.testing.assert_allclose(
        to_box[:, :2] @ [959.5, 539.5] + to_box[:, 2], [111.5, 111.5], atol=0.6
    )
