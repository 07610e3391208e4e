"""The ROIs where the tracker expects persons the learned stage lost, beside the stage's own
(worker.vision.foreground.learned_masks.with_expected)."""

from __future__ import annotations

import numpy as np

from worker.vision.foreground.learned_masks import EXPECTED, with_expected
from worker.vision.learned import Roi

IMAGES = {"a": np.zeros((4, 4, 3), np.uint8), "b": np.zeros((4, 4, 3), np.uint8)}


def test_expected_rois_join_the_stage_s_own_in_the_cameras_asked_for() -> None:
    tracked = {"a": {0: Roi(100.0, 100.0, 200.0)}}
    expected = {
        "a": [Roi(500.0, 100.0, 200.0)],  # a person lost in a view where another is tracked
        "b": [Roi(50.0, 60.0, 80.0)],  # a view where the stage tracks no one
        "c": [Roi(10.0, 10.0, 10.0)],  # a camera not asked for
    }
    out = with_expected(tracked, expected, IMAGES)
    assert set(out) == {"a", "b"}
    assert out["a"] == {0: tracked["a"][0], (EXPECTED, 0): expected["a"][0]}
    assert out["b"] == {(EXPECTED, 0): expected["b"][0]}
    assert tracked == {"a": {0: Roi(100.0, 100.0, 200.0)}}  # the input is left as it was


def test_no_expected_rois_leave_the_stage_its_own() -> None:
    tracked = {"a": {0: Roi(100.0, 100.0, 200.0)}}
    assert with_expected(tracked, {}, IMAGES) == tracked
    assert with_expected(tracked, {"b": []}, IMAGES) == tracked
    assert with_expected({}, {}, IMAGES) == {}
