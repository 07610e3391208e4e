"""Segmentation quality against ground truth (paper Sec. 6.2.2) and identity-swap detection.

Labelling accuracy (the paper's measure): the fraction of foreground pixels whose predicted
person label equals the true one. Foreground here is the set of pixels the caller scores,
by default the true foreground (gt > 0); with noisy silhouettes pass ``mask & (gt > 0)`` to
score only the pixels the segmentation was asked to label.

Identity swap: in a view, the assignment of predicted to true persons that maximises the
overlap (Hungarian method, scipy's ``linear_sum_assignment``) is not the identity, i.e. the
segmentation put (most of) person a's pixels under person b's label (a person lost altogether,
all its pixels under other labels, is no swap: the accuracy shows it). Persons with fewer than
``min_pixels`` true pixels in the view are left out (a sliver cannot swap meaningfully).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from worker.vision.segmentation.state import expect_shape

#: Persons with fewer true pixels than this in a view do not count for identity swaps.
SWAP_MIN_PIXELS = 50


def _scored(pred: np.ndarray, gt: np.ndarray, foreground: np.ndarray | None):
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise expect_shape("prediction", pred.shape, f"{gt.shape} (H, W) like the ground truth")
    fg = gt > 0 if foreground is None else np.asarray(foreground, dtype=bool)
    if fg.shape != gt.shape:
        raise expect_shape("foreground", fg.shape, str(gt.shape))
    return pred, gt, fg


def label_counts(
    pred: np.ndarray, gt: np.ndarray, foreground: np.ndarray | None = None
) -> tuple[int, int]:
    """(correct, scored) foreground pixel counts of one view."""
    pred, gt, fg = _scored(pred, gt, foreground)
    return int(np.count_nonzero(fg & (pred == gt))), int(np.count_nonzero(fg))


def label_accuracy(pred: np.ndarray, gt: np.ndarray, foreground: np.ndarray | None = None) -> float:
    """Fraction of foreground pixels labelled with their true person (1.0 if none scored).

    pred, gt: (H, W) uint8 labels (0 background, k person k). foreground: (H, W) bool, pixels
    scored (default gt > 0).
    """
    correct, scored = label_counts(pred, gt, foreground)
    return correct / scored if scored else 1.0


@dataclass
class AccuracyReport:
    """Labelling accuracy per camera and overall.

    per_camera: camera name -> accuracy (fraction). correct, scored: pixel counts per camera.
    overall: all cameras' pixels pooled. mean_camera: mean of the per-camera accuracies.
    """

    per_camera: dict[str, float]
    correct: dict[str, int]
    scored: dict[str, int]

    @property
    def overall(self) -> float:
        total = sum(self.scored.values())
        return sum(self.correct.values()) / total if total else 1.0

    @property
    def mean_camera(self) -> float:
        return float(np.mean(list(self.per_camera.values()))) if self.per_camera else 1.0

    @property
    def worst_camera(self) -> tuple[str, float]:
        name = min(self.per_camera, key=self.per_camera.get)  # type: ignore[arg-type]  # dict.get overload
        return name, self.per_camera[name]

    def to_dict(self) -> dict:
        """JSON-ready: {"overall": .., "mean_camera": .., "per_camera": {..}}."""
        return {
            "overall": self.overall,
            "mean_camera": self.mean_camera,
            "per_camera": dict(self.per_camera),
        }


def accuracy_report(
    preds: Mapping[str, np.ndarray],
    gts: Mapping[str, np.ndarray],
    foregrounds: Mapping[str, np.ndarray] | None = None,
) -> AccuracyReport:
    """Per-camera and overall accuracy; several frames of a camera may be pooled by passing
    stacked (F, H, W) arrays."""
    per, correct, scored = {}, {}, {}
    for name, pred in preds.items():
        gt = gts[name]
        fg = None if foregrounds is None else foregrounds[name]
        pred2, gt2 = np.asarray(pred), np.asarray(gt)
        if pred2.ndim == 3:  # (F, H, W): pool frames side by side
            pred2 = np.concatenate(list(pred2), axis=1)
            gt2 = np.concatenate(list(gt2), axis=1)
            fg = None if fg is None else np.concatenate(list(np.asarray(fg)), axis=1)
        c, s = label_counts(pred2, gt2, fg)
        correct[name], scored[name] = c, s
        per[name] = c / s if s else 1.0
    return AccuracyReport(per, correct, scored)


def identity_assignment(
    pred: np.ndarray,
    gt: np.ndarray,
    foreground: np.ndarray | None = None,
    min_pixels: int = SWAP_MIN_PIXELS,
) -> dict[int, int]:
    """The overlap-maximising map true person -> predicted person of one view (module doc),
    over the true persons with at least ``min_pixels`` scored pixels."""
    pred, gt, fg = _scored(pred, gt, foreground)
    true_ids = [
        int(k)
        for k in np.unique(gt[fg])
        if k > 0 and np.count_nonzero(fg & (gt == k)) >= min_pixels
    ]
    pred_ids = sorted(set(int(k) for k in np.unique(pred[fg]) if k > 0) | set(true_ids))
    if not true_ids:
        return {}
    overlap = np.array(
        [[np.count_nonzero(fg & (gt == t) & (pred == p)) for p in pred_ids] for t in true_ids]
    )
    rows, cols = linear_sum_assignment(-overlap)
    return {true_ids[r]: pred_ids[c] for r, c in zip(rows, cols, strict=True)}


def is_identity_swap(
    pred: np.ndarray,
    gt: np.ndarray,
    foreground: np.ndarray | None = None,
    min_pixels: int = SWAP_MIN_PIXELS,
) -> bool:
    """True when the best assignment of one view maps some person to another label."""
    return any(t != p for t, p in identity_assignment(pred, gt, foreground, min_pixels).items())


@dataclass(frozen=True)
class IdentitySwap:
    """One view of one frame where identities are swapped: assignment true -> predicted."""

    frame: int
    camera: str
    assignment: dict[int, int]


def identity_swaps(
    frames: Sequence[Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray | None]]],
    min_pixels: int = SWAP_MIN_PIXELS,
) -> list[IdentitySwap]:
    """Every swapped (frame, camera) of a sequence.

    frames: per frame, camera name -> (pred, gt, foreground or None).
    """
    out = []
    for f, views in enumerate(frames):
        for name, (pred, gt, fg) in views.items():
            assignment = identity_assignment(pred, gt, fg, min_pixels)
            if any(t != p for t, p in assignment.items()):
                out.append(IdentitySwap(f, name, assignment))
    return out
