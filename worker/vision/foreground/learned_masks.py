"""Foreground from the persons' learned masks (BlazePose's segmentation, ``worker.vision.learned``).

Per camera the learned evidence is the pixelwise maximum ``L`` of the soft masks (H, W) in
[0, 1] of the persons the stage finds in the view (pose presence at least
``LearnedMaskSettings.min_presence``). How it enters a camera's foreground
(``LearnedMaskSettings.mode``, applied by ``source.Foreground``):

* no plate (``without_plate`` and ``fuse``): the foreground is ``L > threshold``, the union of
  the persons' masks. A temporal background holds whoever stands still (``background.py``) and
  one frame has no background at all; the learned masks need neither.
* a plate (``fuse`` only): ``(S and near(L > threshold)) or L > confident``, with S the
  background subtraction (Sec. 3) and ``near`` a dilation by ``reach_px``. Subtraction keeps
  its exact edges, but only near a person, so what changed in the room since the plate was
  shot (clutter, other persons the model does not report) is dropped; where the model is sure,
  a person whose clothes match the plate is foreground even though subtraction misses him.
  With ``without_plate`` a plate means subtraction alone.
* a view where the stage finds nobody: the old rule (subtraction against the plate or the
  temporal background), since no detection says nothing about what is there.

Frames are run through one shared stage per ``LearnedSettings`` (``shared_stage``): frame i of
a bundle after frame i - 1 takes its ROIs from frame i - 1's landmarks (the landmark model
only); the first frame asked, and a view whose persons were lost, run the tiled detector.
While tracking, a tracked person the stage lost in a view (no person it found there was
paired with him in the previous frame: a kick, arms raised across the face) is looked for
again in the ROI his previous pose projects to (``expected``, from the tracker, with where
his landmarks should lie), and a view with expected ROIs runs no detector. Whom the landmark
model finds there is kept only if he is the one expected (``checked_expected``: not someone
the stage has already, and his landmarks near the projected joints): in a crop that holds
two persons the model may take the other one, or a mixture of both. A person who enters a
view later is not picked up while the others there are tracked.

Missing model files are not an error here: ``PersonMasks.frame`` logs one warning that names
``make models`` and returns no evidence, so the foreground falls back to subtraction.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from worker.vision.foreground.settings import LearnedMaskSettings
from worker.vision.learned import (
    FrameEvidence,
    LearnedEvidence,
    LearnedSettings,
    ModelMissingError,
    PersonEvidence,
    Roi,
    rois_from,
)
from worker.vision.learned.landmarks import swapped_sides

log = logging.getLogger(__name__)

#: (H, W) float32 in [0, 1] per camera, or None where the stage found nobody.
SoftMasks = dict[str, np.ndarray | None]


#: Person key prefix of the persons looked for in an expected ROI.
EXPECTED = "expected"


def expected_key(frame: int, k: int) -> tuple[str, int, int]:
    """The stage's key of the k-th person expected in a view at frame ``frame``; he keeps it
    in the frames after, tracked by the stage from his own landmarks."""
    return (EXPECTED, frame, k)


@dataclass(frozen=True)
class ExpectedPerson:
    """Where the tracker expects a person the learned stage lost in a view.

    roi: the ROI his pose projects to (``tracking.sequence.expected_rois``). landmarks:
    (33, 2) px, where his BlazePose landmarks would lie (his projected joints), NaN for the
    landmarks his rig has no joint for.
    """

    roi: Roi
    landmarks: np.ndarray


def with_expected(
    rois: Mapping[str, Mapping[Hashable, Roi]],
    expected: Mapping[str, Sequence[ExpectedPerson]],
    images: Mapping[str, np.ndarray],
    frame: int,
) -> dict[str, dict[Hashable, Roi]]:
    """The stage's ROIs (camera -> person key -> Roi) with the ROIs of the persons expected
    at frame ``frame`` in the cameras of ``images`` added under ``expected_key(frame, k)``."""
    out = {cam: dict(r) for cam, r in rois.items()}
    for cam, wanted in expected.items():
        if cam in images and wanted:
            have = out.setdefault(cam, {})
            for k, person in enumerate(wanted):
                have[expected_key(frame, k)] = person.roi
    return {cam: r for cam, r in out.items() if r}


#: Two persons of a view are one when their hip centres lie closer than this fraction of the
#: smaller ROI's side and their landmarks too (median, either labeling): a person found in an
#: expected ROI who is already there, or two of the stage's tracks that drifted onto the same
#: person (on Pose2Sim cam03 the man's track moved onto the woman behind him).
DUPLICATE_FRACTION = 0.1
#: A person found in an expected ROI is the one expected only when the median distance of his
#: landmarks from where the expected person's would lie (either labeling: BlazePose mirrors
#: some back views) is at most this fraction of the ROI's side. Pose2Sim cam03 (the man, ROI
#: sides 1000-1150 px at 1088 x 1920): 14-34 px where the model found him, 40-250 px where it
#: took the woman behind him or a mixture of the two (docs/notes/learned.md).
MATCH_FRACTION = 0.05


def landmark_mismatch(found: PersonEvidence, where: np.ndarray, min_visibility: float) -> float:
    """Median px distance between ``found``'s landmarks of visibility at least
    ``min_visibility`` and ``where`` (33, 2) px (NaN: no expectation), the smaller of his
    labels as given and mirrored; inf when no landmark is both seen and expected."""
    best = float("inf")
    for marks, seen in (
        (found.landmarks, found.visibility),
        (swapped_sides(found.landmarks), swapped_sides(found.visibility)),
    ):
        use = (np.asarray(seen) >= min_visibility) & np.isfinite(where).all(axis=1)
        if use.any():
            d = np.linalg.norm(np.asarray(marks)[use, :2] - where[use], axis=1)
            best = min(best, float(np.median(d)))
    return best


def same_person(a: PersonEvidence, b: PersonEvidence) -> bool:
    """Whether two persons the stage found in a view are one (DUPLICATE_FRACTION): hip
    centres (landmarks 23, 24) and landmarks (all 33, median) within that fraction of the
    smaller ROI's side."""
    bound = DUPLICATE_FRACTION * min(a.roi.size, b.roi.size)
    hips = np.linalg.norm(a.landmarks[[23, 24]].mean(axis=0) - b.landmarks[[23, 24]].mean(axis=0))
    if hips >= bound:
        return False
    return landmark_mismatch(a, np.asarray(b.landmarks)[:, :2], min_visibility=0.0) < bound


def checked_expected(
    evidence: FrameEvidence,
    expected: Mapping[str, Sequence[ExpectedPerson]],
    frame: int,
    min_presence: float,
    min_visibility: float = 0.5,
) -> FrameEvidence:
    """``evidence`` without the persons found in the ROIs expected at frame ``frame`` (keys
    ``expected_key(frame, k)``, k the index into ``expected[cam]``) who are not the expected
    person: those who are someone the stage found otherwise (``same_person``, pose presence
    at least ``min_presence``) and those whose landmarks lie farther than MATCH_FRACTION of
    the ROI's side from the expected ones (``landmark_mismatch``; not tested where no
    landmark is expected, a rig without their joints)."""
    persons: dict[str, dict[Hashable, PersonEvidence]] = {}
    for cam, by_key in evidence.persons.items():
        new = {expected_key(frame, k): e for k, e in enumerate(expected.get(cam, ()))}
        others = [e for k, e in by_key.items() if k not in new and e.score >= min_presence]
        persons[cam] = {
            key: found
            for key, found in by_key.items()
            if key not in new or _is_the_expected(found, new[key], others, min_visibility)
        }
    return FrameEvidence(frame=evidence.frame, persons=persons, detections=evidence.detections)


def _is_the_expected(
    found: PersonEvidence,
    wanted: ExpectedPerson,
    others: Sequence[PersonEvidence],
    min_visibility: float,
) -> bool:
    """``checked_expected``'s test of a person found in ``wanted``'s ROI."""
    if any(same_person(found, o) for o in others):
        return False
    if not np.isfinite(wanted.landmarks).any():
        return True  # a rig without the landmarks' joints: nothing to judge him by
    mismatch = landmark_mismatch(found, wanted.landmarks, min_visibility)
    return mismatch <= MATCH_FRACTION * found.roi.size


def without_converged(evidence: FrameEvidence, min_presence: float) -> FrameEvidence:
    """``evidence`` with one person kept of each group the stage found twice in a view
    (``same_person``; persons of pose presence at least ``min_presence``): the one of higher
    presence, the first key on a tie. Two of the stage's tracks that drifted onto one person
    would otherwise give the tracker that person's landmarks for both of the tracked persons
    they are paired with."""
    persons: dict[str, dict[Hashable, PersonEvidence]] = {}
    for cam, by_key in evidence.persons.items():
        order = sorted(by_key, key=lambda k: -by_key[k].score)  # stable: first key on a tie
        kept: list[Hashable] = []
        for key in order:
            e = by_key[key]
            if e.score >= min_presence and not any(same_person(e, by_key[k]) for k in kept):
                kept.append(key)
        persons[cam] = {k: e for k, e in by_key.items() if k in kept or e.score < min_presence}
    return FrameEvidence(frame=evidence.frame, persons=persons, detections=evidence.detections)


def union_mask(soft: np.ndarray, threshold: float) -> np.ndarray:
    """The persons' union: (H, W) bool where the maximum soft mask ``soft`` (H, W) float32
    exceeds ``threshold``."""
    return np.asarray(soft) > threshold


def fuse_with_subtraction(
    subtracted: np.ndarray, soft: np.ndarray, settings: LearnedMaskSettings
) -> np.ndarray:
    """The ``fuse`` rule with a plate (module docstring): ``(S and near(L > threshold)) or
    L > confident``. subtracted: (H, W) bool S; soft: (H, W) float32 L. Returns (H, W) bool."""
    if subtracted.shape != soft.shape:
        raise ValueError(f"subtraction is {subtracted.shape}, learned mask is {soft.shape}")
    near = union_mask(soft, settings.threshold)
    r = settings.reach_px
    if r > 0:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        near = cv2.dilate(near.astype(np.uint8), disc) > 0
    return (subtracted & near) | (soft > settings.confident)


def max_soft_mask(evidence: FrameEvidence, cam: str, min_presence: float) -> np.ndarray | None:
    """Pixelwise maximum of the soft masks of the persons found in ``cam`` (presence at least
    ``min_presence``): (H, W) float32, or None when nobody was found."""
    found = evidence.found(cam, min_presence)
    if not found:
        return None
    masks = iter(found.values())
    out = np.array(next(masks).mask, dtype=np.float32)
    for person in masks:
        np.maximum(out, person.mask, out=out)
    return out


@cache
def shared_stage(settings: LearnedSettings) -> LearnedEvidence:
    """One learned-evidence stage per settings for the process (its pool and models are
    kept). Raises ModelMissingError when the model files are not installed."""
    return LearnedEvidence(settings)


class PersonMasks:
    """The persons' learned soft masks of a sequence's frames, per camera (module docstring).

    settings: the learned-mask settings. stage: the learned-evidence stage (default: the
    shared stage of ``LearnedSettings()``, or a stage of its own on ``model_folder`` when that
    is given; missing models then give no evidence and one logged warning).
    """

    def __init__(
        self,
        settings: LearnedMaskSettings | None = None,
        stage: LearnedEvidence | None = None,
        *,
        model_folder: Path | None = None,
    ) -> None:
        self.settings = settings or LearnedMaskSettings()
        self._stage = stage
        self._model_folder = model_folder
        self._missing = False
        self._previous: tuple[Hashable, int, FrameEvidence] | None = None
        self._lock = threading.Lock()

    @property
    def last(self) -> FrameEvidence | None:
        """The learned evidence of the last frame asked (every person found, with his
        landmarks and mask), or None."""
        with self._lock:
            return None if self._previous is None else self._previous[2]

    @property
    def available(self) -> bool:
        """False once the model files were found missing."""
        return not self._missing

    @property
    def stage(self) -> LearnedEvidence | None:
        """The learned-evidence stage the frames go through (None once the model files were
        found missing)."""
        return self._get_stage()

    def _get_stage(self) -> LearnedEvidence | None:
        if self._stage is None and not self._missing:
            try:
                if self._model_folder is None:
                    self._stage = shared_stage(LearnedSettings())
                else:
                    self._stage = LearnedEvidence(LearnedSettings(), self._model_folder)
            except ModelMissingError as exc:
                self._missing = True
                log.warning("learned masks off, foreground by background subtraction: %s", exc)
        return self._stage

    def frame(
        self,
        sequence: Hashable,
        index: int,
        images: Mapping[str, np.ndarray],
        expected: Mapping[str, Sequence[ExpectedPerson]] | None = None,
    ) -> SoftMasks:
        """Frame ``index`` of ``sequence`` (any key naming the footage): camera -> maximum soft
        mask (H, W) float32 of the persons found, or None. ``images``: camera -> RGB uint8
        (H, W, 3). ``expected``: camera -> the tracked persons expected there (module
        docstring), or None. Without the models every camera gets None."""
        stage = self._get_stage()
        if stage is None:
            return dict.fromkeys(images)
        with self._lock:
            previous = self._previous
        rois = None
        if previous is not None and previous[0] == sequence and previous[1] == index - 1:
            tracked = rois_from(previous[2], min_presence=self.settings.min_presence)
            rois = {cam: r for cam, r in tracked.items() if r and cam in images}
        if expected:
            rois = with_expected(rois or {}, expected, images, index)
        evidence = stage.frame((sequence, index), images, rois)
        if expected:
            evidence = checked_expected(evidence, expected, index, self.settings.min_presence)
        evidence = without_converged(evidence, self.settings.min_presence)
        with self._lock:
            self._previous = (sequence, index, evidence)
        return {cam: max_soft_mask(evidence, cam, self.settings.min_presence) for cam in images}
