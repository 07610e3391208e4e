"""The persons the tracker expects where the learned stage lost them: their ROIs beside the
stage's own (worker.vision.foreground.learned_masks.with_expected), the check that the person
found there is the one expected (checked_expected), and the ROI his pose projects to
(worker.vision.tracking.sequence.expected_rois)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from worker.vision.cameras import Camera
from worker.vision.foreground.learned_masks import (
    MATCH_FRACTION,
    ExpectedPerson,
    checked_expected,
    expected_key,
    landmark_mismatch,
    with_expected,
    without_converged,
)
from worker.vision.learned import FrameEvidence, PersonEvidence, Roi
from worker.vision.learned.landmarks import swapped_sides
from worker.vision.tracking.sequence import EXPECTED_ROI_MARGIN, expected_rois

IMAGES = {"a": np.zeros((4, 4, 3), np.uint8), "b": np.zeros((4, 4, 3), np.uint8)}
NOWHERE = np.full((33, 2), np.nan)


def _expected(roi: Roi, landmarks: np.ndarray = NOWHERE) -> ExpectedPerson:
    return ExpectedPerson(roi, landmarks)


def test_expected_rois_join_the_stage_s_own_in_the_cameras_asked_for() -> None:
    tracked = {"a": {0: Roi(100.0, 100.0, 200.0)}}
    expected = {
        "a": [_expected(Roi(500.0, 100.0, 200.0))],  # lost in a view where another is tracked
        "b": [_expected(Roi(50.0, 60.0, 80.0))],  # a view where the stage tracks no one
        "c": [_expected(Roi(10.0, 10.0, 10.0))],  # a camera not asked for
    }
    out = with_expected(tracked, expected, IMAGES, frame=7)
    assert set(out) == {"a", "b"}
    assert out["a"] == {0: tracked["a"][0], expected_key(7, 0): expected["a"][0].roi}
    assert out["b"] == {expected_key(7, 0): expected["b"][0].roi}
    assert tracked == {"a": {0: Roi(100.0, 100.0, 200.0)}}  # the input is left as it was


def test_no_expected_rois_leave_the_stage_its_own() -> None:
    tracked = {"a": {0: Roi(100.0, 100.0, 200.0)}}
    assert with_expected(tracked, {}, IMAGES, frame=1) == tracked
    assert with_expected(tracked, {"b": []}, IMAGES, frame=1) == tracked
    assert with_expected({}, {}, IMAGES, frame=1) == {}


def _landmarks(hip_xy: tuple[float, float]) -> np.ndarray:
    """33 landmarks (33, 2) px spread about a hip centre: left side at -x, right at +x."""
    out = np.zeros((33, 2))
    for k in range(33):
        side = -1.0 if k % 2 else 1.0  # BlazePose: odd indices from 11 on are left
        out[k] = (hip_xy[0] + side * (20.0 + k), hip_xy[1] - 5.0 * k)
    out[[23, 24]] = (hip_xy[0] - 15.0, hip_xy[1]), (hip_xy[0] + 15.0, hip_xy[1])
    return out


def _person(landmarks: np.ndarray, roi: Roi, visibility: float = 1.0) -> PersonEvidence:
    return PersonEvidence(
        roi=roi,
        landmarks=landmarks,
        depth=np.zeros(33),
        visibility=np.full(33, visibility),
        presence=np.ones(33),
        score=1.0,
        alignment=np.zeros((2, 2)),
        mask_crop=np.zeros((256, 256), np.float32),
        image_size=(1000, 1000),
    )


def test_a_person_found_again_in_an_expected_roi_who_is_already_there_is_dropped() -> None:
    roi = Roi(500.0, 500.0, 800.0)
    tracked = _person(_landmarks((300.0, 500.0)), Roi(300.0, 500.0, 600.0))
    evidence = FrameEvidence(
        frame=0,
        persons={
            "a": {
                0: tracked,
                expected_key(3, 0): _person(_landmarks((310.0, 505.0)), roi),  # the tracked one
                expected_key(3, 1): _person(_landmarks((520.0, 600.0)), roi),  # someone else
            },
        },
        detections={},
    )
    wanted = {"a": [_expected(roi), _expected(roi)]}  # nothing expected of the landmarks
    kept = checked_expected(evidence, wanted, frame=3, min_presence=0.5)
    assert set(kept.persons["a"]) == {0, expected_key(3, 1)}
    assert set(evidence.persons["a"]) == {0, expected_key(3, 0), expected_key(3, 1)}  # as it was


def test_only_the_person_whose_landmarks_lie_where_his_pose_projects_is_kept() -> None:
    roi = Roi(500.0, 500.0, 1000.0)  # the bound: MATCH_FRACTION x 1000 px
    where = _landmarks((500.0, 500.0))
    bound = MATCH_FRACTION * roi.size
    shifted = where + (0.8 * bound, 0.0)  # the expected person, moved a little
    mirrored = swapped_sides(shifted)  # ... and labelled as seen from behind
    someone_else = where + (2.0 * bound, 0.0)  # e.g. the partner behind him, or a mixture
    evidence = FrameEvidence(
        frame=0,
        persons={
            "a": {
                expected_key(5, 0): _person(shifted, roi),
                expected_key(5, 1): _person(mirrored, roi),
                expected_key(5, 2): _person(someone_else, roi),
                expected_key(5, 3): _person(shifted, roi, visibility=0.1),  # nothing seen
                expected_key(4, 0): _person(where + (400.0, 0.0), roi),  # of frame 4: not judged
            }
        },
        detections={},
    )
    wanted = {"a": [_expected(roi, where)] * 4}
    kept = checked_expected(evidence, wanted, frame=5, min_presence=0.5)
    assert set(kept.persons["a"]) == {expected_key(5, 0), expected_key(5, 1), expected_key(4, 0)}
    mirrored_found = evidence.persons["a"][expected_key(5, 1)]
    assert landmark_mismatch(mirrored_found, where, 0.5) == pytest.approx(0.8 * bound)


def test_two_tracks_on_one_person_keep_the_surer_one() -> None:
    roi = Roi(500.0, 500.0, 1000.0)
    here = _landmarks((500.0, 500.0))
    sure = _person(here, roi)
    drifted = _person(swapped_sides(here + (30.0, 10.0)), roi)  # the same one, mirrored
    drifted = replace(drifted, score=0.8)
    beside = _person(_landmarks((500.0, 500.0)) + (0.0, 300.0), roi)  # close, not the same
    faint = _person(here, roi)
    faint = replace(faint, score=0.2)  # below presence: left alone
    evidence = FrameEvidence(
        frame=0,
        persons={"a": {"t": drifted, 0: sure, 1: beside, 2: faint}, "b": {0: drifted}},
        detections={},
    )
    kept = without_converged(evidence, min_presence=0.5)
    assert set(kept.persons["a"]) == {0, 1, 2}
    assert set(kept.persons["b"]) == {0}


def test_a_rig_without_a_landmark_s_joint_is_not_judged_on_it() -> None:
    roi = Roi(500.0, 500.0, 1000.0)
    where = _landmarks((500.0, 500.0))
    found = where.copy()
    found[13] += (300.0, 0.0)  # the left elbow far off, on a rig that has no elbow
    partial = where.copy()
    partial[13] = np.nan
    assert landmark_mismatch(_person(found, roi), partial, 0.5) == pytest.approx(0.0)
    assert landmark_mismatch(_person(found, roi), NOWHERE, 0.5) == math.inf


def _camera() -> Camera:
    """A camera 4 m in front of the origin on -y, looking along +y, z up in the image's -v."""
    r = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return Camera(
        name="a",
        K=np.array([[1000.0, 0.0, 500.0], [0.0, 1000.0, 500.0], [0.0, 0.0, 1.0]]),
        R=r,
        t=-r @ np.array([0.0, -4.0, 1.0]),
        dist=np.zeros(5),
        width=1000,
        height=1000,
    )


def test_the_expected_roi_is_centred_on_the_hips_and_turned_towards_the_shoulders() -> None:
    # joints: 0 hip_l, 1 hip_r, 2 shoulder_l, 3 shoulder_r, 4 a hand far out: a body leaning
    # 45 degrees towards +x (the image's right), hips at 1 m (the image centre).
    joints = np.array(
        [[-0.1, 0.0, 1.0], [0.1, 0.0, 1.0], [0.3, 0.0, 1.5], [0.5, 0.0, 1.3], [1.0, 0.0, 1.0]]
    )
    maps = {"p": {23: 0, 24: 1, 11: 2, 12: 3}}
    camera = _camera()
    out = expected_rois([camera], {"p": joints}, {"p": set()}, maps)
    (person,) = out["a"]
    assert (person.roi.cx, person.roi.cy) == pytest.approx((500.0, 500.0), abs=1e-6)
    # shoulders' centre (0.4, 1.4) from the hips (0, 1): 45 degrees clockwise on screen
    assert person.roi.rotation == pytest.approx(math.pi / 4, abs=1e-6)
    reach = 250.0  # the hand, 1 m out at 4 m depth: the farthest projected joint, px
    assert person.roi.size == pytest.approx(2.5 * EXPECTED_ROI_MARGIN * reach, rel=1e-6)
    assert person.landmarks[11] == pytest.approx(camera.project(joints[2:3])[0])
    assert np.isnan(person.landmarks[13]).all()  # no elbow in this rig
    # paired in the last frame: the stage has him, nothing expected
    assert expected_rois([camera], {"p": joints}, {"p": {"a"}}, maps) == {}
    # behind the camera: nothing expected
    behind = joints - (0.0, 8.0, 0.0)
    assert expected_rois([camera], {"p": behind}, {"p": set()}, maps) == {}
