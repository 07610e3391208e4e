"""Multi-person segmentation end to end (paper Sec. 5) on a small synthetic hug.

Bundle: 2 persons hugging, 4 cameras of 160 x 160, 3 frames. Frame 2 is segmented given the
ground truth of frame 1 (surfaces and poses) with appearance models fitted to the ground-truth
labels of frames 0 and 1. Label maps (truth | prediction, errors yellow) go to the artifacts.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from worker.vision.bundle import load_bundle
from worker.vision.render import colorize_persons
from worker.vision.segmentation.appearance import LabelledView, fit_appearance, part_map
from worker.vision.segmentation.contours import person_boundaries
from worker.vision.segmentation.evaluate import accuracy_report, is_identity_swap
from worker.vision.segmentation.ground_truth import (
    ground_truth_person_states,
    load_bundle_templates,
)
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.segment import (
    segment_frame,
    segment_view,
    segment_view_detailed,
    view_pool,
)
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.segmentation.shape_prior import compute_shape_prior
from worker.vision.segmentation.state import SegmentationError
from worker.vision.synth.bundle_writer import SynthOptions, synthesize

#: Overall labelling accuracy required on frame 2 (measured 1.000 with the defaults; the
#: 160-pixel images leave arms 2-3 px wide, so a few pixels weigh a lot).
MIN_ACCURACY = 0.99
#: Worst camera's accuracy required (measured 1.000).
MIN_CAMERA_ACCURACY = 0.98
#: The shape prior alone (person of the largest prior) must get this share right (0.976).
MIN_PRIOR_ACCURACY = 0.95
#: Pose samples of the test (the default 300 costs 3x more and changes < 0.1 %).
N_SAMPLES = 100
#: Frame segmented, given the ground truth of the one before.
FRAME = 2
#: Largest distance of the template posed by the ground-truth theta to the true surface, metres
#: (measured 1.2 mm: the template file keeps float32 weights and bind data).
GT_SURFACE_ATOL_M = 3e-3
#: Margin of the artifact crops around the persons, pixels.
ARTIFACT_PAD_PX = 6


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("seg") / "hug"
    synthesize(
        root, SynthOptions(persons=2, cameras=4, frames=3, width=160, height=160, motion="hug")
    )
    bundle = load_bundle(root)
    templates = load_bundle_templates(root)
    cameras = list(bundle.calibration.cameras)
    previous = ground_truth_person_states(root, FRAME - 1, templates)
    first = ground_truth_person_states(root, 0, templates)
    views = []
    for frame, persons in ((0, first), (FRAME - 1, previous)):
        for cam in cameras:
            labels = bundle.ground_truth_labels(cam.name, frame)
            views.append(
                LabelledView(bundle.image(cam.name, frame), labels, part_map(cam, labels, persons))
            )
    settings = SegmentationSettings()
    settings = settings.model_copy(
        update={"prior": settings.prior.model_copy(update={"n_samples": N_SAMPLES})}
    )
    appearance = fit_appearance(views, LabelSpace.of(previous), settings.appearance)
    images = [bundle.image(c.name, FRAME) for c in cameras]
    masks = [bundle.mask(c.name, FRAME) for c in cameras]
    truth = [bundle.ground_truth_labels(c.name, FRAME) for c in cameras]
    prior = compute_shape_prior(cameras, masks, previous, settings.prior)
    return dict(
        cameras=cameras,
        previous=previous,
        appearance=appearance,
        images=images,
        masks=masks,
        truth=truth,
        prior=prior,
        settings=settings,
    )


def _save(artifacts, name, images, truth, preds, masks):
    """Per camera, cropped to the persons: image | truth | prediction, errors in yellow."""
    rows = []
    for image, gt, pred, mask in zip(images, truth, preds, masks, strict=True):
        err = colorize_persons(pred).copy()
        err[(pred != gt) & mask & (gt > 0)] = (255, 255, 0)
        ys, xs = np.nonzero(mask | (gt > 0))
        y0, y1 = max(ys.min() - ARTIFACT_PAD_PX, 0), ys.max() + ARTIFACT_PAD_PX
        x0, x1 = max(xs.min() - ARTIFACT_PAD_PX, 0), xs.max() + ARTIFACT_PAD_PX
        tiles = [a[y0:y1, x0:x1] for a in (image, colorize_persons(gt), err)]
        rows.append(np.hstack(tiles))
    width = max(r.shape[1] for r in rows)
    out = np.vstack([np.pad(r, ((0, 2), (0, width - r.shape[1]), (0, 0))) for r in rows])
    out = cv2.resize(out, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(artifacts / name), cv2.cvtColor(out, cv2.COLOR_RGB2BGR))


def test_segmentation_of_a_hug_reaches_the_accuracy(scene, artifacts):
    s = scene
    frame = segment_frame(
        s["cameras"],
        s["images"],
        s["masks"],
        s["previous"],
        s["appearance"],
        s["settings"],
        prior=s["prior"],
    )
    names = [c.name for c in s["cameras"]]
    preds = [frame.labels(n) for n in names]
    _save(artifacts, "segmentation_hug.png", s["images"], s["truth"], preds, s["masks"])
    scored = {n: m & (t > 0) for n, m, t in zip(names, s["masks"], s["truth"], strict=True)}
    report = accuracy_report(
        dict(zip(names, preds, strict=True)), dict(zip(names, s["truth"], strict=True)), scored
    )
    assert report.overall >= MIN_ACCURACY, report.per_camera
    assert report.worst_camera[1] >= MIN_CAMERA_ACCURACY, report.per_camera
    for n, pred, gt, mask in zip(names, preds, s["truth"], s["masks"], strict=True):
        assert not is_identity_swap(pred, gt)
        np.testing.assert_array_equal(pred > 0, mask)  # every foreground pixel, nothing else
        view = frame.views[n]
        assert view.energy <= view.energy_initial
        # Contours: inside the foreground; the outline against the background (away from the
        # boundaries between persons) is the pixel's own person.
        assert set(np.unique(view.contours)) <= {0, 1, 2}
        assert not np.any(view.contours[~mask])
        outline = mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
        edge = outline & (cv2.dilate((~mask).astype(np.uint8), cross) > 0)
        edge &= ~person_boundaries(pred)
        np.testing.assert_array_equal(view.contours[edge], pred[edge])


def test_shape_prior_alone_knows_the_persons(scene):
    s = scene
    labels = s["prior"].labels
    correct = total = 0
    for cam, gt, mask in zip(s["cameras"], s["truth"], s["masks"], strict=True):
        view = s["prior"].views[cam.name]
        x0, y0, x1, y1 = view.roi
        full = view.full_resolution()
        per = np.stack([full[..., labels.person_labels(k)].sum(-1) for k in range(2)], axis=-1)
        pick = labels.person_ids[np.argmax(per, axis=-1)]
        scored = (mask & (gt > 0))[y0:y1, x0:x1]
        correct += np.count_nonzero((pick == gt[y0:y1, x0:x1]) & scored)
        total += np.count_nonzero(scored)
    assert correct / total >= MIN_PRIOR_ACCURACY
    assert s["prior"].effective_sample_size == pytest.approx(
        s["settings"].prior.target_ess_fraction * N_SAMPLES, rel=0.01
    )


def test_view_pool_gives_the_same_labels(scene):
    s = scene
    single = segment_view(
        s["cameras"][0],
        s["images"][0],
        s["masks"][0],
        s["previous"],
        s["appearance"],
        s["prior"],
        s["settings"],
    )
    with view_pool(2) as pool:
        pooled = segment_frame(
            s["cameras"][:2],
            s["images"][:2],
            s["masks"][:2],
            s["previous"],
            s["appearance"],
            s["settings"],
            prior=s["prior"],
            executor=pool,
        )
    np.testing.assert_array_equal(pooled.labels(s["cameras"][0].name), single)


def test_segment_view_checks_its_input(scene):
    s = scene
    cam = s["cameras"][0]
    with pytest.raises(SegmentationError, match=r"expected shape \(160, 160, 3\)"):
        segment_view(
            cam, s["images"][0][:10], s["masks"][0], s["previous"], s["appearance"], s["prior"]
        )
    with pytest.raises(SegmentationError, match="person ids must be distinct"):
        segment_view(
            cam, s["images"][0], s["masks"][0], s["previous"] * 2, s["appearance"], s["prior"]
        )
    empty = segment_view_detailed(
        cam,
        s["images"][0],
        np.zeros_like(s["masks"][0]),
        s["previous"],
        s["appearance"],
        s["prior"],
    )
    assert not empty.labels.any()


def test_ground_truth_poses_reproduce_the_surfaces(scene):
    """theta of the loaded (frame-0 referenced) template poses it onto the true surface of
    frame 1; the synthetic surfaces are dual-quaternion skinned, as template.pose is."""
    for person in scene["previous"]:
        posed = person.template.pose(person.theta)
        assert np.abs(posed - person.vertices).max() <= GT_SURFACE_ATOL_M
        identity = person.relative_transforms(person.theta[None])[0]
        np.testing.assert_allclose(
            identity, np.repeat(np.eye(4)[None], len(identity), 0), atol=1e-9
        )
