"""The ROIs where the tracker expects persons the learned stage lost, beside the stage's own
(worker.vision.foreground.learned_masks.with_expected)."""

from __future__ import annotations

import numpy as np

from worker.vision.foreground.learned_masks import EXPECTED, with_expected, without_duplicates
from worker.vision.learned import FrameEvidence, PersonEvidence, Roi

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


def _person(hip_xy: tuple[float, float], roi: Roi) -> PersonEvidence:
    landmarks = np.zeros((33, 2))
    landmarks[[23, 24]] = hip_xy
    return PersonEvidence(
        roi=roi,
        landmarks=landmarks,
        depth=np.zeros(33),
        visibility=np.ones(33),
        presence=np.ones(33),
        score=1.0,
        alignment=np.zeros((2, 2)),
        mask_crop=np.zeros((256, 256), np.float32),
        image_size=(1000, 1000),
    )


def test_a_person_found_again_in_an_expected_roi_who_is_already_there_is_dropped() -> None:
    roi = Roi(500.0, 500.0, 800.0)
    tracked = _person((300.0, 500.0), Roi(300.0, 500.0, 600.0))
    evidence = FrameEvidence(
        frame=0,
        persons={
            "a": {
                0: tracked,
                (EXPECTED, 0): _person((310.0, 505.0), roi),  # the tracked one again
                (EXPECTED, 1): _person((520.0, 600.0), roi),  # someone else: kept
            },
        },
        detections={},
    )
    kept = without_duplicates(evidence, min_presence=0.5)
    assert set(kept.persons["a"]) == {0, (EXPECTED, 1)}
    assert set(evidence.persons["a"]) == {0, (EXPECTED, 0), (EXPECTED, 1)}  # left as it was
