"""The tracked persons' expected ROIs beside the learned stage's own
(worker.vision.foreground.learned_masks.with_expected)."""

from __future__ import annotations

import numpy as np

from worker.vision.foreground.learned_masks import EXPECTED, with_expected
from worker.vision.learned import Roi

IMAGES = {"a": np.zeros((4, 4, 3), np.uint8), "b": np.zeros((4, 4, 3), np.uint8)}


def test_an_expected_roi_is_added_only_where_no_one_is_tracked_near_it() -> None:
    tracked = {"a": {0: Roi(100.0, 100.0, 200.0)}}
    expected = {
        "a": [Roi(130.0, 90.0, 180.0), Roi(500.0, 100.0, 200.0)],  # the tracked one, a lost one
        "b": [Roi(50.0, 60.0, 80.0)],  # a view where the stage tracks no one
        "c": [Roi(10.0, 10.0, 10.0)],  # a camera not asked for
    }
    out = with_expected(tracked, expected, IMAGES)
    assert set(out) == {"a", "b"}
    assert out["a"][0] == tracked["a"][0]
    assert set(out["a"]) == {0, (EXPECTED, 1)} and out["a"][(EXPECTED, 1)].cx == 500.0
    assert out["b"] == {(EXPECTED, 0): expected["b"][0]}
    assert tracked == {"a": {0: Roi(100.0, 100.0, 200.0)}}  # the input is left as it was


def test_no_expected_rois_leave_the_stage_its_own() -> None:
    tracked = {"a": {0: Roi(100.0, 100.0, 200.0)}}
    assert with_expected(tracked, {}, IMAGES) == tracked
    assert with_expected({}, {}, IMAGES) == {}
