"""Frames whose persons stand apart in every view are labelled by nearest box, not by the MRF
(worker/vision/segmentation/separation.py).

Bundles: 2 persons walking on a circle, apart (4 cameras of 160 x 160, 3 frames), and 2
persons hugging (the same size). Frame 2 is segmented given the ground truth of frame 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.bundle import load_bundle
from worker.vision.segmentation.for_tracking import FrameSegmenter
from worker.vision.segmentation.ground_truth import (
    ground_truth_person_states,
    load_bundle_templates,
)
from worker.vision.segmentation.separation import (
    boxes_apart,
    label_by_boxes,
    person_boxes,
    separated_views,
)
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.synth.bundle_writer import SynthOptions, synthesize

#: Frame segmented, given the ground truth of the one before.
FRAME = 2
#: Foreground pixels labelled with their true person, both ways (measured 1.000 on the walk).
MIN_ACCURACY = 0.995


def _bundle(tmp_path_factory, motion: str):
    root = tmp_path_factory.mktemp("sep") / motion
    synthesize(
        root, SynthOptions(persons=2, cameras=4, frames=3, width=160, height=160, motion=motion)
    )
    return root


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    return _bundle(tmp_path_factory, "walk")


def _segment(root, settings: SegmentationSettings):
    """Frame FRAME's labels from FrameSegmenter given the truth of frames 0 and FRAME - 1."""
    bundle = load_bundle(root)
    templates = load_bundle_templates(root)
    cameras = list(bundle.calibration.cameras)
    names = [c.name for c in cameras]
    first = ground_truth_person_states(root, 0, templates)
    previous = ground_truth_person_states(root, FRAME - 1, templates)
    segmenter = FrameSegmenter(cameras, settings)
    segmenter.start([bundle.image(c, 0) for c in names], [bundle.mask(c, 0) for c in names], first)
    labels = segmenter.segment(
        FRAME,
        [bundle.image(c, FRAME) for c in names],
        [bundle.mask(c, FRAME) for c in names],
        previous,
        [bundle.image(c, FRAME - 1) for c in names],
        [bundle.ground_truth_labels(c, FRAME - 1) for c in names],
    )
    truth = [bundle.ground_truth_labels(c, FRAME) for c in names]
    return segmenter, labels, truth, cameras, previous


def _accuracy(labels, truth) -> float:
    fg = np.concatenate([(t > 0).ravel() for t in truth])
    lab = np.concatenate([a.ravel() for a in labels])
    tru = np.concatenate([t.ravel() for t in truth])
    return float(np.mean(lab[fg] == tru[fg]))


def test_boxes_apart_and_nearest_box_labels():
    boxes = np.array([[0.0, 0.0, 4.0, 4.0], [10.0, 0.0, 14.0, 4.0]])
    assert boxes_apart(boxes)
    assert not boxes_apart(np.array([[0.0, 0.0, 4.0, 4.0], [3.0, 3.0, 6.0, 6.0]]))
    fg = np.zeros((5, 16), bool)
    fg[2, [1, 6, 8, 12]] = True  # in box 1, nearer box 1, nearer box 2, in box 2
    labels = label_by_boxes(fg, boxes, [3, 7])
    assert labels[2, [1, 6, 8, 12]].tolist() == [3, 3, 7, 7]
    assert labels[~fg].max() == 0


def test_walkers_apart_are_labelled_without_the_mrf(walk):
    segmenter, labels, truth, cameras, previous = _segment(walk, SegmentationSettings())
    assert separated_views(cameras, previous, 0.1) is not None
    assert segmenter.separated_frames == 1
    assert segmenter.timings["prior"] == 0.0
    assert _accuracy(labels, truth) >= MIN_ACCURACY
    # The full segmentation of the paper agrees with it.
    full, mrf_labels, _, _, _ = _segment(
        walk, SegmentationSettings(separation_margin_fraction=None)
    )
    assert full.separated_frames == 0
    assert _accuracy(mrf_labels, truth) >= MIN_ACCURACY
    agree = _accuracy(
        labels, [np.where(t > 0, m, 0) for t, m in zip(truth, mrf_labels, strict=True)]
    )
    assert agree >= MIN_ACCURACY


def test_hugging_persons_are_segmented_in_full(tmp_path_factory):
    root = _bundle(tmp_path_factory, "hug")
    templates = load_bundle_templates(root)
    cameras = list(load_bundle(root).calibration.cameras)
    previous = ground_truth_person_states(root, FRAME - 1, templates)
    assert separated_views(cameras, previous, 0.1) is None
    assert separated_views(cameras, previous[:1], 0.1) is None  # one person: nothing to split
    boxes = person_boxes(cameras[0], previous, 0.0)
    assert boxes.shape == (2, 4) and np.all(boxes[:, 2:] > boxes[:, :2])
