"""Labelling accuracy and identity swaps (worker.vision.segmentation.evaluate)."""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.segmentation.evaluate import (
    accuracy_report,
    identity_assignment,
    identity_swaps,
    is_identity_swap,
    label_accuracy,
)

#: Accuracies are ratios of pixel counts.
ACCURACY_ATOL = 1e-12
#: min_pixels of the swap tests, pixels.
MIN_PIXELS = 5


def _scene() -> np.ndarray:
    gt = np.zeros((10, 10), dtype=np.uint8)
    gt[1:9, 1:5] = 1  # 32 px
    gt[1:9, 5:9] = 2  # 32 px
    return gt


def test_accuracy_counts_only_foreground_pixels():
    gt = _scene()
    pred = gt.copy()
    pred[1:9, 4] = 2  # 8 wrong pixels of 64
    pred[0, 0] = 1  # background labelled: not scored
    assert label_accuracy(pred, gt) == pytest.approx(56 / 64, abs=ACCURACY_ATOL)
    scored = gt > 0
    scored[1:9, 4] = False  # the caller scores fewer pixels
    assert label_accuracy(pred, gt, scored) == pytest.approx(1.0, abs=ACCURACY_ATOL)
    assert label_accuracy(pred, np.zeros_like(gt)) == 1.0  # nothing to score


def test_report_pools_cameras_and_frames():
    gt = _scene()
    wrong = gt.copy()
    wrong[1:9, 1:5] = 2
    report = accuracy_report({"a": gt, "b": wrong}, {"a": gt, "b": gt})
    assert report.per_camera == {"a": 1.0, "b": 0.5}
    assert report.overall == pytest.approx(0.75, abs=ACCURACY_ATOL)
    assert report.worst_camera == ("b", 0.5)
    stacked = accuracy_report({"a": np.stack([gt, wrong])}, {"a": np.stack([gt, gt])})
    assert stacked.per_camera["a"] == pytest.approx(0.75, abs=ACCURACY_ATOL)
    assert set(report.to_dict()) == {"overall", "mean_camera", "per_camera"}


def test_identity_swap_is_detected():
    gt = _scene()
    swapped = np.where(gt > 0, 3 - gt, 0).astype(np.uint8)
    assert identity_assignment(swapped, gt, min_pixels=MIN_PIXELS) == {1: 2, 2: 1}
    assert is_identity_swap(swapped, gt, min_pixels=MIN_PIXELS)
    noisy = gt.copy()
    noisy[1:9, 4] = 2  # boundary errors are no swap
    assert not is_identity_swap(noisy, gt, min_pixels=MIN_PIXELS)
    swaps = identity_swaps([{"a": (gt, gt, None), "b": (swapped, gt, None)}], MIN_PIXELS)
    assert [(s.frame, s.camera) for s in swaps] == [(0, "b")]


def test_a_lost_person_is_no_swap_but_costs_accuracy():
    """All pixels under label 1: person 1 keeps its label, person 2 is lost (not swapped)."""
    gt = _scene()
    merged = np.where(gt > 0, 1, 0).astype(np.uint8)
    assert identity_assignment(merged, gt, min_pixels=MIN_PIXELS) == {1: 1, 2: 2}
    assert not is_identity_swap(merged, gt, min_pixels=MIN_PIXELS)
    assert label_accuracy(merged, gt) == pytest.approx(0.5, abs=ACCURACY_ATOL)
