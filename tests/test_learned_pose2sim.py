"""The learned-evidence stage with the real BlazePose models on real frames: Pose2Sim's
Demo_MultiPerson, 4 views of 1088x1920, two performers (frames 0 and 1)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest
from learned_frames import box_iou, inside, pose2sim_frames, shared_stage

from worker.vision.learned import (
    LANDMARK_INDEX,
    FrameEvidence,
    LearnedEvidence,
    LearnedSettings,
    Roi,
    rois_from,
)

pytestmark = pytest.mark.slow

VISIBLE = 0.5
SKELETON = (
    (11, 12),
    (11, 13),
    (13, 15),
    (12, 14),
    (14, 16),
    (11, 23),
    (12, 24),
    (23, 24),
    (23, 25),
    (25, 27),
    (24, 26),
    (26, 28),
    (27, 31),
    (28, 32),
    (0, 11),
    (0, 12),
)


@pytest.fixture(scope="module")
def frames() -> tuple[dict[str, np.ndarray], ...]:
    return pose2sim_frames()


@pytest.fixture(scope="module")
def frame0(frames: tuple[dict[str, np.ndarray], ...]) -> FrameEvidence:
    return shared_stage().frame(("pose2sim", 0), frames[0])


def _point(evidence, name: str) -> np.ndarray:
    return evidence.landmarks[LANDMARK_INDEX[name]]


def _hip_centre(evidence) -> np.ndarray:
    return (_point(evidence, "left_hip") + _point(evidence, "right_hip")) / 2


def test_the_tiled_detector_finds_both_performers_in_each_view(frame0: FrameEvidence) -> None:
    for cam, detections in frame0.detections.items():
        assert len(detections) == 2, cam
        a, b = (d.body_box for d in detections)
        assert box_iou(a, b) < 0.3, cam
        assert all(d.score >= 0.5 for d in detections), cam
        assert all(e.score >= 0.99 for e in frame0.persons[cam].values()), cam


def test_the_landmarks_lie_in_their_own_persons_box(frame0: FrameEvidence) -> None:
    for cam, persons in frame0.persons.items():
        detections = frame0.detections[cam]
        for key, evidence in persons.items():
            visible = evidence.landmarks[evidence.visibility > VISIBLE]
            assert len(visible) >= 20, (cam, key)
            assert inside(visible, detections[key].body_box).mean() >= 0.9, (cam, key)
            # nearer their own detection's hip centre than the other person's
            own = np.linalg.norm(visible - detections[key].hip_centre, axis=1)
            other = np.linalg.norm(visible - detections[1 - key].hip_centre, axis=1)
            assert np.median(own) < np.median(other), (cam, key)


def test_the_landmarks_are_anatomically_ordered(frame0: FrameEvidence) -> None:
    for cam, persons in frame0.persons.items():
        for key, e in persons.items():
            shoulders = (_point(e, "left_shoulder") + _point(e, "right_shoulder")) / 2
            ankles = (_point(e, "left_ankle") + _point(e, "right_ankle")) / 2
            # both performers stand upright: image y grows downwards
            assert _point(e, "nose")[1] < shoulders[1] < _hip_centre(e)[1] < ankles[1], (cam, key)
            for side in ("left", "right"):
                assert _point(e, f"{side}_hip")[1] < _point(e, f"{side}_knee")[1], (cam, key)
                assert _point(e, f"{side}_knee")[1] < _point(e, f"{side}_ankle")[1], (cam, key)


def test_the_shoulders_lie_on_either_side_of_the_nose_hip_axis(frame0: FrameEvidence) -> None:
    for cam, persons in frame0.persons.items():
        for key, e in persons.items():
            nose = _point(e, "nose")
            axis = _hip_centre(e) - nose

            def side(p: np.ndarray, nose=nose, axis=axis) -> float:
                d = p - nose
                return float(np.sign(axis[0] * d[1] - axis[1] * d[0]))

            left, right = side(_point(e, "left_shoulder")), side(_point(e, "right_shoulder"))
            assert left * right < 0, (cam, key)


def _landmark_box(e, grow: float) -> tuple[int, int, int, int]:
    visible = e.landmarks[e.visibility > VISIBLE]
    lo, hi = visible.min(axis=0), visible.max(axis=0)
    pad = grow * (hi - lo)
    x0, y0 = np.maximum(lo - pad, 0).astype(int)
    x1, y1 = (hi + pad).astype(int)
    return int(x0), int(y0), int(x1), int(y1)


def test_the_soft_masks_cover_the_persons_and_little_of_the_room(frame0: FrameEvidence) -> None:
    for cam, persons in frame0.persons.items():
        height, width = next(iter(persons.values())).mask.shape
        union_boxes = np.zeros((height, width), bool)
        union_masks = np.zeros((height, width), bool)
        for key, e in persons.items():
            assert e.mask.shape == (height, width) and e.mask.dtype == np.float32
            assert 0.0 <= e.mask.min() and e.mask.max() <= 1.0
            # the torso's centre (between shoulders and hips) is the person's
            torso = np.mean(
                [
                    _point(e, n)
                    for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
                ],
                axis=0,
            )
            x, y = torso.astype(int)
            assert (e.mask[y - 15 : y + 16, x - 15 : x + 16] > 0.5).mean() >= 0.95, (cam, key)
            x0, y0, x1, y1 = _landmark_box(e, 0.1)
            union_boxes[y0:y1, x0:x1] = True
            union_masks |= e.mask > 0.5
        outside = union_masks & ~union_boxes
        assert outside.sum() < 0.05 * union_masks.sum(), cam
        assert outside.sum() < 0.05 * (~union_boxes).sum(), cam


def test_the_frame_cache_returns_the_same_object(
    frames: tuple[dict[str, np.ndarray], ...], frame0: FrameEvidence
) -> None:
    stage = shared_stage()
    assert stage.frame(("pose2sim", 0), frames[0]) is frame0
    rois = rois_from(frame0)
    tracked = stage.frame(("pose2sim", 1), frames[1], rois)
    assert stage.frame(("pose2sim", 1), frames[1], rois) is tracked
    assert stage.frame(("pose2sim", 1), frames[1], rois_from(frame0)) is tracked  # equal ROIs
    first = next(iter(frame0.persons["cam01"].values()))
    assert first.mask is first.mask  # pasted once


def test_rois_from_the_previous_landmarks_track_without_the_detector(
    frames: tuple[dict[str, np.ndarray], ...], frame0: FrameEvidence
) -> None:
    stage = shared_stage()
    tracked = stage.frame(("pose2sim", 1), frames[1], rois_from(frame0))
    assert tracked.detections == {}  # no view ran the detector
    detected = stage.frame(("pose2sim", 1, "detected"), frames[1])
    for cam, persons in tracked.persons.items():
        assert set(persons) == {0, 1}, cam
        for key, e in persons.items():
            assert e.score >= 0.99, (cam, key)
            # the detector path's person with the nearest hip centre
            other = min(
                detected.persons[cam].values(),
                key=lambda d, e=e: np.linalg.norm(_hip_centre(d) - _hip_centre(e)),
            )
            error = np.linalg.norm(other.landmarks - e.landmarks, axis=1)
            assert np.median(error) <= 15.0, (cam, key, np.median(error))


def _overlay(images: dict[str, np.ndarray], evidence: FrameEvidence) -> np.ndarray:
    """The views side by side (BGR, half size): each person's mask tinted, ROI, body box
    (detected views), skeleton, left landmarks green and right red (small: not visible)."""
    colours = ((255, 80, 0), (0, 160, 255))
    views = []
    for cam, persons in evidence.persons.items():
        image = cv2.cvtColor(images[cam], cv2.COLOR_RGB2BGR).astype(np.float32)
        for (_key, e), colour in zip(sorted(persons.items()), colours, strict=False):
            alpha = 0.5 * e.mask[..., None]
            image = image * (1 - alpha) + alpha * np.array(colour, np.float32)
        image = image.astype(np.uint8)
        for (key, e), colour in zip(sorted(persons.items()), colours, strict=False):
            cv2.polylines(image, [e.roi.corners().astype(np.int32)], True, colour, 3)
            if cam in evidence.detections:
                box = [int(v) for v in evidence.detections[cam][key].body_box]
                cv2.rectangle(image, box[:2], box[2:], (255, 255, 255), 2)
            for i, j in SKELETON:
                p, q = e.landmarks[i].astype(int), e.landmarks[j].astype(int)
                cv2.line(image, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), (255, 255, 255), 3)
            for index, ((x, y), v) in enumerate(zip(e.landmarks, e.visibility, strict=True)):
                left = index in (1, 2, 3, 7, 9) or (index >= 11 and index % 2 == 1)
                dot = (0, 255, 0) if left else (0, 0, 255)
                cv2.circle(image, (int(x), int(y)), 9 if v > VISIBLE else 4, dot, -1)
        cv2.putText(image, cam, (20, 60), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 4)
        views.append(cv2.resize(image, (544, 960), interpolation=cv2.INTER_AREA))
    return np.hstack(views)


def test_overlays_of_landmarks_and_masks_are_written(
    frames: tuple[dict[str, np.ndarray], ...], frame0: FrameEvidence, artifacts: Path
) -> None:
    tracked = shared_stage().frame(("pose2sim", 1), frames[1], rois_from(frame0))
    for name, images, evidence in (
        ("f000_detected", frames[0], frame0),
        ("f001_tracked", frames[1], tracked),
    ):
        path = artifacts / f"learned_overlay_pose2sim_{name}.png"
        assert cv2.imwrite(str(path), _overlay(images, evidence))
        assert path.stat().st_size > 0


def test_an_roi_from_a_person_box_gives_the_same_landmarks(
    frames: tuple[dict[str, np.ndarray], ...], frame0: FrameEvidence
) -> None:
    # what a projected 3D pose gives: an upright box around the person
    stage = shared_stage()
    for cam, persons in frame0.persons.items():
        for key, e in persons.items():
            x0, y0, x1, y1 = _landmark_box(e, 0.1)
            boxed = stage.person(frames[0][cam], Roi.from_box((x0, y0, x1, y1)))
            assert boxed.score >= 0.99, (cam, key)
            error = np.linalg.norm(boxed.landmarks - e.landmarks, axis=1)
            assert np.median(error) <= 15.0, (cam, key, np.median(error))


def test_concurrent_calls_give_the_same_result(
    frames: tuple[dict[str, np.ndarray], ...], frame0: FrameEvidence
) -> None:
    stage = shared_stage()
    e = frame0.persons["cam02"][0]
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(lambda _: stage.person(frames[0]["cam02"], e.roi), range(8)))
    for r in results:
        np.testing.assert_array_equal(r.landmarks, e.landmarks)
        np.testing.assert_array_equal(r.mask_crop, e.mask_crop)


def test_the_tiles_find_a_person_the_whole_frame_misses(
    frames: tuple[dict[str, np.ndarray], ...], frame0: FrameEvidence
) -> None:
    whole = LearnedEvidence(LearnedSettings(tile_fractions=(), max_workers=1))
    try:
        counts = {cam: len(whole.detect(image)) for cam, image in frames[0].items()}
    finally:
        whole.close()
    assert counts["cam03"] == 1  # the woman, far from the camera, is found by the tiles only
    assert len(frame0.detections["cam03"]) == 2
