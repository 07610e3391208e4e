"""The learned-evidence stage: per person per view, an ROI in; landmarks and a soft mask out.

:class:`LearnedEvidence` runs BlazePose's detector and landmark model (MediaPipe's models via
LiteRT) over the views of one frame:

* a view with ROIs given (e.g. projected from the persons' predicted poses, or
  :meth:`PersonEvidence.next_roi` from the previous frame) gets the landmark model in each;
* a view without gets the detector first: on the whole image and on overlapping tiles
  (``tiles.py``), its detections merged, then the landmark model in each detection's ROI.

All model calls of a frame go through one bounded ``ThreadPoolExecutor`` (LiteRT releases the
GIL while it runs): first every detector pass of every view, then every (view, person). The
result of a frame is cached: the same frame key and ROIs return the same
:class:`FrameEvidence` object. Images are RGB uint8 of shape (height, width, 3); coordinates
are full-image px with pixel centres at integers.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from worker.vision.learned.detector import Detection, PoseDetector
from worker.vision.learned.landmarks import PersonEvidence, PoseLandmarker
from worker.vision.learned.models import model_paths
from worker.vision.learned.roi import Roi
from worker.vision.learned.runtime import TfliteModel
from worker.vision.learned.settings import LearnedSettings
from worker.vision.learned.tiles import Tile, merge_passes, shifted, tiles

#: ROIs of one frame: camera -> person key -> ROI.
FrameRois = Mapping[str, Mapping[Hashable, Roi]]


@dataclass(frozen=True, eq=False)
class FrameEvidence:
    """The learned evidence of one frame.

    ``persons``: camera -> person key -> evidence. Keys are the caller's for given ROIs and
    0, 1, ... (by detection score) for detected persons. ``detections``: camera -> the merged
    detections, for the views that ran the detector.
    """

    frame: Hashable
    persons: dict[str, dict[Hashable, PersonEvidence]]
    detections: dict[str, list[Detection]]

    def found(self, cam: str, min_presence: float = 0.5) -> dict[Hashable, PersonEvidence]:
        """The persons of a view whose pose presence is at least ``min_presence``."""
        return {k: e for k, e in self.persons.get(cam, {}).items() if e.score >= min_presence}


def _rois_key(rois: FrameRois | None) -> tuple:
    if rois is None:
        return ()
    return tuple(
        sorted(
            (cam, tuple(sorted(by_person.items(), key=lambda kv: repr(kv[0]))))
            for cam, by_person in rois.items()
        )
    )


class LearnedEvidence:
    """BlazePose detector + landmarks over the views of a frame, batched and cached.

    ``model_folder`` defaults to :func:`~worker.vision.learned.models.model_dir`; a missing
    model raises :class:`~worker.vision.learned.models.ModelMissingError` naming
    ``make models``. Call :meth:`close` (or use as a context manager) to stop the pool.
    """

    def __init__(
        self, settings: LearnedSettings | None = None, model_folder: Path | None = None
    ) -> None:
        self.settings = settings or LearnedSettings()
        paths = model_paths(model_folder)
        threads = self.settings.threads_per_call
        self.detector = PoseDetector(
            TfliteModel(paths.detection, threads),
            min_score=self.settings.min_detection_score,
            nms_iou=self.settings.nms_iou,
        )
        self.landmarker = PoseLandmarker(
            TfliteModel(paths.landmark, threads),
            heatmap_refinement=self.settings.heatmap_refinement,
        )
        self._pool = ThreadPoolExecutor(
            max_workers=self.settings.max_workers, thread_name_prefix="learned"
        )
        self._cache: OrderedDict[tuple, FrameEvidence] = OrderedDict()
        self._lock = threading.Lock()

    def __enter__(self) -> LearnedEvidence:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the thread pool and drop the cache."""
        self._pool.shutdown(wait=True)
        with self._lock:
            self._cache.clear()

    # -- one view ---------------------------------------------------------------------------

    def tiles(self, width: int, height: int) -> list[Tile]:
        """The detector's tiles for an image of this size (the whole frame not included)."""
        return tiles(width, height, self.settings.tile_fractions, self.settings.tile_overlap)

    def _passes(self, image: np.ndarray) -> list[Tile | None]:
        height, width = image.shape[:2]
        return ([None] if self.settings.full_frame else []) + self.tiles(width, height)

    def _detect_pass(self, image: np.ndarray, tile: Tile | None) -> list[Detection]:
        if tile is None:
            return self.detector(image)
        found = self.detector(image[tile.y0 : tile.y1, tile.x0 : tile.x1])
        moved = [shifted(d, tile.x0, tile.y0) for d in found]
        return [d for d in moved if tile.holds(d)]

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Tiled detection in one view: the persons' detections, best first (image px)."""
        passes = self._passes(image)
        results = self._pool.map(lambda t: self._detect_pass(image, t), passes)
        return merge_passes([d for found in results for d in found], self.settings.nms_iou)

    def person(self, image: np.ndarray, roi: Roi) -> PersonEvidence:
        """Landmarks and soft mask of the person in ``roi`` (one model call)."""
        return self.landmarker(image, roi)

    def _person(self, image: np.ndarray, roi: Roi) -> PersonEvidence:
        evidence = self.landmarker(image, roi)
        if self.settings.paste_masks:
            _ = evidence.mask  # pasted here, in the pool, rather than by the first reader
        return evidence

    # -- one frame --------------------------------------------------------------------------

    def frame(
        self, frame: Hashable, images: Mapping[str, np.ndarray], rois: FrameRois | None = None
    ) -> FrameEvidence:
        """The evidence of every view of a frame (cached by ``frame`` and ``rois``).

        ``images``: camera -> RGB uint8 image. ``rois``: camera -> person key -> ROI; cameras
        not in it (all when None) run the tiled detector and give each detection's ROI; a
        camera given with no ROIs gets no persons and no detector.
        The cache trusts ``frame`` to name the images: pass another key for other images.
        """
        for cam, image in images.items():
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                raise ValueError(
                    f"{cam}: an RGB uint8 image (h, w, 3) is needed, not "
                    f"{image.dtype} {image.shape}"
                )
        key = (frame, tuple(sorted(images)), _rois_key(rois))
        with self._lock:
            cached = self._cache.get(key)
            if cached is not None:
                self._cache.move_to_end(key)
                return cached
        result = self._compute(frame, images, rois or {})
        with self._lock:
            result = self._cache.setdefault(key, result)
            self._cache.move_to_end(key)
            while len(self._cache) > self.settings.cache_frames:
                self._cache.popitem(last=False)
        return result

    def _compute(
        self, frame: Hashable, images: Mapping[str, np.ndarray], rois: FrameRois
    ) -> FrameEvidence:
        to_detect = [cam for cam in images if cam not in rois]
        jobs = [(cam, tile) for cam in to_detect for tile in self._passes(images[cam])]
        found = self._pool.map(lambda job: self._detect_pass(images[job[0]], job[1]), jobs)
        by_cam: dict[str, list[Detection]] = {cam: [] for cam in to_detect}
        for (cam, _), detections in zip(jobs, found, strict=True):
            by_cam[cam] += detections
        merged = {cam: merge_passes(d, self.settings.nms_iou) for cam, d in by_cam.items()}

        requests: list[tuple[str, Hashable, Roi]] = [
            (cam, person, roi)
            for cam, by_person in rois.items()
            if cam in images
            for person, roi in by_person.items()
        ]
        scale = self.settings.roi_scale
        requests += [
            (cam, i, d.roi(scale)) for cam, ds in merged.items() for i, d in enumerate(ds)
        ]
        results = self._pool.map(lambda r: self._person(images[r[0]], r[2]), requests)
        persons: dict[str, dict[Hashable, PersonEvidence]] = {cam: {} for cam in images}
        for (cam, person, _), evidence in zip(requests, results, strict=True):
            persons[cam][person] = evidence
        return FrameEvidence(frame=frame, persons=persons, detections=merged)


def rois_from(evidence: FrameEvidence, scale: float = 1.25, min_presence: float = 0.5) -> dict:
    """The next frame's ROIs from a frame's landmarks (camera -> person key -> ROI), for the
    persons whose pose presence is at least ``min_presence``."""
    return {
        cam: {k: e.next_roi(scale) for k, e in evidence.found(cam, min_presence).items()}
        for cam in evidence.persons
    }
