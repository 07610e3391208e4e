"""The persons' learned masks as foreground (worker/vision/foreground/learned_masks.py): the
fusion rule on small arrays, the fallback without models, and, with the real BlazePose models,
one Pose2Sim frame uploaded alone (no plate, no masks): both performers are foreground and the
visual hull of that foreground holds the two of them at their heights."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
from learned_frames import pose2sim_bundle, shared_stage

from worker.vision.bundle import load_bundle
from worker.vision.foreground import Foreground, SilhouetteSettings
from worker.vision.foreground.learned_masks import (
    PersonMasks,
    fuse_with_subtraction,
    union_mask,
)
from worker.vision.foreground.settings import LearnedMaskSettings
from worker.vision.initialisation.find_persons import find_persons

#: Heights of the two performers, metres: the man walking on the treadmill, the woman beside
#: it (Pose2Sim's own example of a per-person height list is [1.72, 1.40]), and the tolerance
#: (the hull's top is within a voxel or two of the head; the mask's hair edge is soft).
MAN_HEIGHT_M, WOMAN_HEIGHT_M, HEIGHT_TOL_M = 1.72, 1.40, 0.06
#: Each found person's projected hull against the learned mask of the same person, per view.
MIN_HULL_MASK_IOU = 0.70
#: Share of the learned union that the one-frame foreground covers, per view.
MIN_UNION_RECALL = 0.99


def _plate_scene() -> tuple[np.ndarray, np.ndarray]:
    """A 60 x 80 subtraction with a person (rows 10-49, cols 20-39) half missed and clutter
    at cols 60-75, and a soft mask of the person: 0.95 inside, 0.6 in a 2 px rim."""
    subtracted = np.zeros((60, 80), bool)
    subtracted[10:50, 20:30] = True  # the half of him that differs from the plate
    subtracted[10:50, 60:76] = True  # something moved in the room since the plate
    soft = np.zeros((60, 80), np.float32)
    soft[8:52, 18:42] = 0.6
    soft[10:50, 20:40] = 0.95
    return subtracted, soft


def test_fusion_keeps_the_confident_person_and_drops_what_is_far_from_him() -> None:
    subtracted, soft = _plate_scene()
    settings = LearnedMaskSettings(mode="fuse", reach_px=3)
    fused = fuse_with_subtraction(subtracted, soft, settings)
    person = np.zeros_like(subtracted)
    person[10:50, 20:40] = True
    assert np.array_equal(fused, person)  # the clutter 20 px away is gone
    # a subtracted pixel in the soft rim, near him, stays
    subtracted[9, 25] = True
    assert fuse_with_subtraction(subtracted, soft, settings)[9, 25]
    assert np.array_equal(union_mask(soft, 0.5), soft > 0.5)


class _Fixed(PersonMasks):
    """Learned evidence fixed in advance (camera -> soft mask or None), for the rule alone."""

    def __init__(self, soft: dict[str, np.ndarray | None], settings: LearnedMaskSettings):
        super().__init__(settings)
        self.soft = soft
        self.calls = 0

    def frame(self, sequence, index, images, expected=None):
        self.calls += 1
        return {cam: self.soft.get(cam) for cam in images}


def _two_camera_bundle(root: Path, *, plate: bool) -> Path:
    """Two cameras of 80 x 60, one frame: a still grey person (cols 20-39) on a black room."""
    from worker.vision.calibration import Calibration, write_calibration_json
    from worker.vision.cameras import Camera

    image = np.zeros((60, 80, 3), np.uint8)
    image[10:50, 20:40] = 128
    cams = []
    for k, name in enumerate(("c0", "c1")):
        (root / "cameras" / name).mkdir(parents=True)
        cv2.imwrite(str(root / "cameras" / name / "000000.png"), image)
        if plate:
            (root / "backgrounds").mkdir(exist_ok=True)
            cv2.imwrite(str(root / "backgrounds" / f"{name}.png"), np.zeros_like(image))
        K = np.array([[80.0, 0, 40], [0, 80.0, 30], [0, 0, 1]])
        cams.append(Camera(name, 80, 60, K, np.zeros(5), np.eye(3), np.array([k, 0.0, 4.0])))
    write_calibration_json(Calibration(cameras=tuple(cams)), root)
    return root


def test_without_a_plate_the_union_is_the_foreground_and_a_view_with_nobody_subtracts(
    tmp_path: Path,
) -> None:
    bundle = load_bundle(_two_camera_bundle(tmp_path / "b", plate=False))
    soft = np.zeros((60, 80), np.float32)
    soft[10:50, 20:40] = 0.9
    masks = _Fixed({"c0": soft, "c1": None}, LearnedMaskSettings())
    foreground = Foreground(bundle, person_masks=masks)
    # one frame: its own temporal background, so subtraction sees nothing; the learned mask
    # makes the still person foreground
    assert np.array_equal(foreground.camera("c0", 0), soft > 0.5)
    assert not foreground.camera("c1", 0).any()
    assert masks.calls == 1  # one learned call for the frame's views
    off = SilhouetteSettings(learned=LearnedMaskSettings(mode="off"))
    assert not Foreground(bundle, off, person_masks=masks).camera("c0", 0).any()


def test_with_a_plate_the_default_subtracts_and_fuse_fuses(tmp_path: Path) -> None:
    bundle = load_bundle(_two_camera_bundle(tmp_path / "b", plate=True))
    soft = np.zeros((60, 80), np.float32)
    soft[10:50, 20:30] = 0.95  # the model sees the left half of him only
    off = SilhouetteSettings(learned=LearnedMaskSettings(mode="off"))
    subtracted = Foreground(bundle, off).camera("c0", 0)
    assert subtracted[10:50, 20:40].mean() > 0.99  # the grey person on the black plate
    default = Foreground(bundle, person_masks=_Fixed({"c0": soft}, LearnedMaskSettings()))
    assert np.array_equal(default.camera("c0", 0), subtracted)
    fuse = SilhouetteSettings(learned=LearnedMaskSettings(mode="fuse", reach_px=4))
    fused = Foreground(bundle, fuse, person_masks=_Fixed({"c0": soft}, fuse.learned))
    mask = fused.camera("c0", 0)
    assert mask[10:50, 20:30].all()  # the confident learned mask
    assert mask[15:45, 30:34].all()  # subtraction within 4 px of it (away from the corners)
    assert not mask[:, 35:].any()  # and nothing farther


def test_missing_models_fall_back_to_subtraction_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bundle = load_bundle(_two_camera_bundle(tmp_path / "b", plate=False))
    masks = PersonMasks(model_folder=tmp_path / "no-models")
    with caplog.at_level(logging.WARNING, "worker.vision.foreground.learned_masks"):
        mask = Foreground(bundle, person_masks=masks).camera("c0", 0)
    assert not masks.available
    assert "make models" in caplog.text
    off = SilhouetteSettings(learned=LearnedMaskSettings(mode="off"))
    assert np.array_equal(mask, Foreground(bundle, off).camera("c0", 0))


# -- real models, real frames -------------------------------------------------------------


def _hull_view(points: np.ndarray, voxel_m: float, camera, shape) -> np.ndarray:
    """(H, W) bool: the voxels ``points`` (N, 3) m projected into ``camera``, each drawn as a
    disc of its projected half-diagonal."""
    uv, depth = camera.project_with_depth(points)
    focal = float(camera.K[0, 0])
    out = np.zeros(shape, np.uint8)
    for (u, v), z in zip(np.round(uv).astype(int), depth, strict=True):
        cv2.circle(out, (int(u), int(v)), max(1, int(round(0.87 * voxel_m * focal / z))), 1, -1)
    return out > 0


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / max(union, 1)


@pytest.fixture(scope="module")
def one_frame(tmp_path_factory: pytest.TempPathFactory):
    """A one-frame Pose2Sim bundle, its learned-mask source (on the tests' shared stage) and
    frame 0's foreground per camera."""
    root = pose2sim_bundle(tmp_path_factory.mktemp("pose2sim") / "bundle", count=1)
    bundle = load_bundle(root)
    person_masks = PersonMasks(stage=shared_stage())
    masks = Foreground(bundle, person_masks=person_masks).by_camera(0)
    assert person_masks.last is not None
    return bundle, person_masks.last, masks


@pytest.mark.slow
def test_one_real_frame_without_plate_gives_both_performers_as_foreground(one_frame) -> None:
    bundle, evidence, masks = one_frame
    for cam in bundle.cameras:
        found = evidence.found(cam)
        assert len(found) == 2, cam
        union = np.logical_or.reduce([e.mask > 0.5 for e in found.values()])
        assert np.count_nonzero(masks[cam] & union) >= MIN_UNION_RECALL * union.sum(), cam


@pytest.mark.slow
def test_the_hull_of_one_real_frame_holds_the_man_and_the_woman(one_frame) -> None:
    bundle, evidence, masks = one_frame
    persons = find_persons(bundle.calibration, masks)
    assert len(persons) == 2
    heights = sorted(p.height_m for p in persons)
    assert heights[0] == pytest.approx(WOMAN_HEIGHT_M, abs=HEIGHT_TOL_M)
    assert heights[1] == pytest.approx(MAN_HEIGHT_M, abs=HEIGHT_TOL_M)
    assert all(p.repair is None for p in persons)  # the masks agree as they are
    for cam in bundle.cameras:
        camera = bundle.calibration.camera(cam)
        own = [e.mask > 0.5 for e in evidence.found(cam).values()]
        for p in persons:
            drawn = _hull_view(p.points, p.voxel_m, camera, masks[cam].shape)
            best = max(_iou(drawn, m) for m in own)
            assert best >= MIN_HULL_MASK_IOU, (cam, p.height_m, best)


@pytest.mark.slow
def test_performers_who_stand_still_all_along_are_foreground(tmp_path: Path) -> None:
    # Frame 0 three times: the temporal background of every view holds both performers, so
    # subtraction finds nobody; the learned masks find both, frames 1 and 2 from the previous
    # frame's landmarks (no detector).
    root = pose2sim_bundle(tmp_path / "bundle", count=1)
    for cam_dir in (root / "cameras").iterdir():
        for i in (1, 2):
            (cam_dir / f"{i:06d}.png").write_bytes((cam_dir / "000000.png").read_bytes())
    bundle = load_bundle(root)
    person_masks = PersonMasks(stage=shared_stage())
    foreground = Foreground(bundle, person_masks=person_masks)
    off = Foreground(bundle, SilhouetteSettings(learned=LearnedMaskSettings(mode="off")))
    for i in range(3):
        masks = foreground.by_camera(i)
        evidence = person_masks.last
        assert evidence is not None and evidence.frame == (str(bundle.root), i)
        assert bool(evidence.detections) == (i == 0)  # tracked after frame 0
        for cam in bundle.cameras:
            found = evidence.found(cam)
            assert len(found) == 2, (i, cam)
            union = np.logical_or.reduce([e.mask > 0.5 for e in found.values()])
            assert np.count_nonzero(masks[cam] & union) >= MIN_UNION_RECALL * union.sum()
            assert np.count_nonzero(off.camera(cam, i)) < 0.01 * union.sum(), (i, cam)
