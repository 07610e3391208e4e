"""Persons of one frame from the learned landmarks (worker.vision.initialisation.association,
reacquisition, triangulation, landmark_persons).

Triangulation on seeded random cameras (round trip, one corrupted view dropped); then the real
BlazePose models on real frames: Pose2Sim Demo_MultiPerson frames 0, 50 and 99, each alone
(4 views of 1088x1920, the man on the force-plate platform, the woman on the mats beside it).
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from learned_frames import pose2sim_bundle, pose2sim_calibration, pose2sim_frame, shared_stage

from worker.vision.cameras import Camera
from worker.vision.initialisation.association import (
    FLIP,
    LIMBS,
    MAX_TORSO_COST,
    Association,
    permutation,
    plausible_torso,
)
from worker.vision.initialisation.landmark_persons import LandmarkPerson, landmark_persons
from worker.vision.initialisation.triangulation import triangulate, triangulate_robust
from worker.vision.learned import LANDMARK_NAMES

FRAMES = (0, 50, 99)
VIEWS = ("cam01", "cam02", "cam03", "cam04")
#: The woman's and the man's statures (Pose2Sim's participant_height), metres, and the
#: tolerance of the stature from one frame's landmarks.
HEIGHTS_M, HEIGHT_TOL_M = (1.40, 1.72), 0.06
#: The woman stands still: her hull centre in frame 0 (docs/notes/learned.md), metres, and how
#: far her hip centre may lie from it.
WOMAN_XY_M, WOMAN_TOL_M = (0.21, -0.39), 0.15
#: A person initialised from the landmarks stands where they put him, metres (the same
#: landmarks, re-detected in another bundle's frame: floating point only).
CENTRE_TOL_M = 0.01
#: Reprojection error bounds, px: a person's median over all his views and landmarks, and the
#: median in each of his views (the views are 1088x1920, the persons 500-1500 px tall).
MAX_MEDIAN_ERROR_PX, MAX_VIEW_MEDIAN_ERROR_PX = 30.0, 45.0
#: A group's projected landmarks lie this close to its member's own landmarks in each view,
#: as a fraction of that member's torso length (median over the landmarks).
MAX_PROJECTED_OFFSET = 0.25
#: Synthetic rig: round-trip tolerance, metres; pixel noise, px; corrupted view's offset, px.
ROUND_TRIP_M, NOISE_PX, CORRUPTION_PX = 1e-9, 0.5, 80.0


def _rig(seed: int, count: int = 4) -> list[Camera]:
    """``count`` cameras on a circle of 4 m about the origin, 1.8 m high, looking at the
    centre 1 m high, with lens distortion."""
    rng = np.random.default_rng(seed)
    K = np.array([[1600.0, 0.0, 540.0], [0.0, 1600.0, 960.0], [0.0, 0.0, 1.0]])
    cameras = []
    for k in range(count):
        angle = 2 * np.pi * k / count + rng.uniform(-0.3, 0.3)
        eye = (4 * np.cos(angle), 4 * np.sin(angle), 1.8)
        dist = np.array([-0.05, 0.14, 0.0006, 0.0007, 0.0])
        cameras.append(Camera.look_at(f"c{k}", 1088, 1920, K, eye, (0, 0, 1.0), dist=dist))
    return cameras


def test_triangulation_returns_the_points_it_projected() -> None:
    cameras = _rig(0)
    rng = np.random.default_rng(1)
    points = rng.uniform((-0.5, -0.5, 0.0), (0.5, 0.5, 1.8), size=(33, 3))
    pixels = np.stack([c.project(points) for c in cameras])
    weights = rng.uniform(0.2, 1.0, size=pixels.shape[:2])
    result = triangulate(cameras, pixels, weights)
    assert np.max(np.abs(result.points - points)) < ROUND_TRIP_M
    assert np.nanmax(result.errors) < 1e-6
    assert result.used.all()


def test_triangulation_drops_one_bad_view_and_ignores_unseen_points() -> None:
    cameras = _rig(2)
    rng = np.random.default_rng(3)
    points = rng.uniform((-0.5, -0.5, 0.0), (0.5, 0.5, 1.8), size=(20, 3))
    pixels = np.stack([c.project(points) for c in cameras])
    pixels += rng.normal(0, NOISE_PX, pixels.shape)
    pixels[1, :10] += CORRUPTION_PX  # view 1 wrong for half the points
    weights = np.ones(pixels.shape[:2])
    weights[3, 15:] = 0.0  # view 3 did not see the last five
    pixels[3, 15:] = np.nan
    plain = triangulate(cameras, pixels, weights)
    robust = triangulate_robust(cameras, pixels, weights, outlier_px=10 * NOISE_PX)
    assert not robust.used[1, :10].any() and robust.used[1, 10:].all()
    assert not robust.used[3, 15:].any()
    error = np.linalg.norm(robust.points - points, axis=1)
    assert error.max() < 0.01  # metres; the corrupted view moved the plain points more
    assert np.linalg.norm(plain.points[:10] - points[:10], axis=1).min() > error.max()


def test_a_labeling_swap_is_a_permutation_of_left_and_right() -> None:
    assert np.array_equal(FLIP[FLIP], np.arange(33))
    for i, j in enumerate(FLIP):
        name = LANDMARK_NAMES[i]
        expected = name.replace("left", "#").replace("right", "left").replace("#", "right")
        assert LANDMARK_NAMES[j] == expected
    legs = permutation(False, frozenset({"legs"}))
    left, right = LIMBS["legs"]
    assert list(legs[list(left)]) == list(right) and list(legs[list(right)]) == list(left)
    assert np.array_equal(legs[:25], np.arange(25))


def test_a_torso_must_be_a_persons() -> None:
    torso = np.array([[0.2, 0.0, 1.4], [-0.2, 0.0, 1.4], [0.1, 0.0, 0.9], [-0.1, 0.0, 0.9]])
    assert plausible_torso(torso)
    assert not plausible_torso(torso * (1, 1, 0.2))  # hips at the floor
    assert not plausible_torso(torso * (3, 1, 1))  # shoulders 1.2 m apart


@cache
def _frame(index: int):
    """(cameras, images, evidence, persons) of one Pose2Sim frame, the persons woman first."""
    calibration = pose2sim_calibration()
    cameras = [calibration.camera(cam) for cam in VIEWS]
    images = pose2sim_frame(index)
    stage = shared_stage()
    evidence = stage.frame(("pose2sim-association", index), images)
    persons = landmark_persons(cameras, images, evidence, stage)
    return cameras, images, evidence, sorted(persons, key=lambda p: p.height_m)


def _median_offset(camera: Camera, person: LandmarkPerson, cam: str) -> float:
    """Median distance, over the torso length, of the person's triangulated landmarks
    projected into ``cam`` to his own landmarks there (same labeling)."""
    member = person.evidence[cam]
    order = permutation(cam in person.flipped, person.limbs.get(cam, frozenset()))
    own = member.landmarks[order]
    ok = np.all(np.isfinite(person.landmarks), axis=1)
    projected = camera.project(person.landmarks[ok])
    torso = np.linalg.norm(own[[11, 12]].mean(0) - own[[23, 24]].mean(0))
    return float(np.median(np.linalg.norm(projected - own[ok], axis=1)) / torso)


@pytest.mark.slow
@pytest.mark.parametrize("index", FRAMES)
def test_each_frame_gives_both_performers_with_their_heights(index: int) -> None:
    _, _, _, persons = _frame(index)
    assert len(persons) == 2, [(p.views, p.height_m) for p in persons]
    woman, man = persons
    for person, expected in zip(persons, HEIGHTS_M, strict=True):
        assert person.height_m == pytest.approx(expected, abs=HEIGHT_TOL_M)
        assert len(person.views) >= 3, person.views
        assert float(np.nanmedian(person.errors)) <= MAX_MEDIAN_ERROR_PX
        seen = person.errors[np.isfinite(person.errors).any(axis=1)]
        assert len(seen) == len(person.views)
        per_view = np.nanmedian(seen, axis=1)
        assert per_view.max() <= MAX_VIEW_MEDIAN_ERROR_PX, per_view
    assert np.linalg.norm(woman.centre_xy - WOMAN_XY_M) < WOMAN_TOL_M
    assert np.linalg.norm(man.centre_xy - woman.centre_xy) > 0.5


@pytest.mark.slow
@pytest.mark.parametrize("index", FRAMES)
def test_each_group_lies_on_its_own_person_in_every_view(index: int) -> None:
    cameras, _, _, persons = _frame(index)
    by_name = {c.name: c for c in cameras}
    for person in persons:
        other = next(p for p in persons if p is not person)
        for cam in person.views:
            camera = by_name[cam]
            assert _median_offset(camera, person, cam) < MAX_PROJECTED_OFFSET, (cam, index)
            # his member's hips are nearer his own projected hips than the other's
            hips = person.evidence[cam].landmarks[[23, 24]].mean(0)
            own = camera.project(person.landmarks[[23, 24]].mean(0, keepdims=True))[0]
            theirs = camera.project(other.landmarks[[23, 24]].mean(0, keepdims=True))[0]
            assert np.linalg.norm(hips - own) < np.linalg.norm(hips - theirs), (cam, index)
            if cam in other.views:
                assert other.evidence[cam] is not person.evidence[cam]


@pytest.mark.slow
def test_the_views_that_missed_a_person_find_him_again() -> None:
    # frame 50: the detector finds nobody in cam03 (the two overlap: one box, presence 0.49)
    # and misses the man in cam01 (arms up)
    _, _, evidence, (woman, man) = _frame(50)
    assert not evidence.found("cam03") and len(evidence.found("cam01")) == 1
    assert "cam03" in woman.reacquired and set(woman.views) == set(VIEWS)
    assert "cam01" in man.reacquired and {"cam01", "cam02", "cam04"} <= set(man.views)
    # frame 99: cam03 sees one person (the man); the woman behind him is found again
    _, _, evidence, (woman, man) = _frame(99)
    assert len(evidence.found("cam03")) == 1
    assert "cam03" in woman.reacquired and "cam03" in man.views


@pytest.mark.slow
def test_a_person_labelled_as_seen_from_behind_is_flipped() -> None:
    # frame 50: in cam02 the man faces the camera, but BlazePose labels him as if seen from
    # behind (his left landmarks on the image's left); cam04 sees his back, labelled right.
    # (cam01's re-acquired pose, presence 0.26, fits either labeling about as well.)
    _, _, _, (woman, man) = _frame(50)
    assert "cam02" in man.flipped and "cam04" not in man.flipped
    assert woman.flipped == ()
    # frame 0 with one member's labels swapped by hand: found swapped, same landmarks
    cameras, _, evidence, (woman, man) = _frame(0)
    assert man.flipped == () and woman.flipped == ()
    persons = [evidence.found(cam) for cam in VIEWS]
    key = next(k for k, e in persons[1].items() if e is man.evidence["cam02"])
    e = persons[1][key]
    persons[1] = {
        **persons[1],
        key: replace(e, landmarks=e.landmarks[FLIP], visibility=e.visibility[FLIP]),
    }
    groups = Association(cameras, persons).associate()
    (group,) = [g for g in groups if any(m.view == 1 and m.key == key for m in g.members)]
    assert [m.flipped for m in group.members if m.view == 1] == [True]
    assert not any(m.flipped for m in group.members if m.view != 1)
    assert group.cost <= MAX_TORSO_COST
    assert np.nanmax(np.abs(group.points - man.landmarks)) < 1e-6


@pytest.mark.slow
def test_a_one_frame_upload_of_frame_50_gives_both_persons(tmp_path: Path) -> None:
    from worker.vision.bundle import load_bundle
    from worker.vision.initialisation.auto import initialise_persons
    from worker.vision.initialisation.first_pose import FirstPoseSettings

    lean = FirstPoseSettings(headings=4, top_seeds=1, iterations=4, particles=60, rounds=1)
    bundle = load_bundle(pose2sim_bundle(tmp_path / "bundle", count=1, first=50))
    found, warnings = initialise_persons(bundle, persons="auto", settings=lean)
    assert warnings == []
    heights = sorted(p.height_m for p in found)
    assert len(heights) == 2
    for height, expected in zip(heights, HEIGHTS_M, strict=True):
        assert height == pytest.approx(expected, abs=HEIGHT_TOL_M)
    assert all(p.theta.size for p in found)
    # the hull of that frame does not give the two (docs/notes/learned.md): the landmarks' do
    _, _, _, persons = _frame(50)
    for person in persons:
        gap = min(np.linalg.norm(p.centre_xy - person.centre_xy) for p in found)
        assert gap < CENTRE_TOL_M
