"""Algorithm 2, lines 1-5, as the tracker uses it: segment every view of frame t+1 into the
persons, given their poses and surfaces at frame t, so that each person is then tracked on his
own silhouette (Algorithm 1).

Appearance models (eq. (16)-(17)) are refitted every frame from the labelled pixels of the
first frame and of the previous frame (paper Sec. 5.2). The first frame's labels come from the
templates, which are posed at frame 0: a foreground pixel takes the person whose rendered model
covers it (front-most), else the nearest rendered person.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.segmentation.appearance import (
    AppearanceModel,
    LabelledView,
    appearance_from_arrays,
    appearance_to_arrays,
    fit_appearance,
    part_maps,
)
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.model_labels import label_foreground
from worker.vision.segmentation.proxy import proxy_mesh
from worker.vision.segmentation.segment import segment_frame, view_pool
from worker.vision.segmentation.separation import label_by_boxes, separated_views
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.segmentation.shape_prior import compute_shape_prior
from worker.vision.segmentation.state import PersonState


def labels_from_models(
    cameras: Sequence[Camera], foregrounds: Sequence[np.ndarray], persons: Sequence[PersonState]
) -> list[np.ndarray]:
    """Label maps (H, W) uint8 of the foreground from the persons' rendered surfaces: covered
    pixels go to the front-most person, the others to the nearest rendered person."""
    from worker.vision.render import RenderMesh

    meshes = [RenderMesh(p.surface(), p.template.faces, p.person_id) for p in persons]
    ids = np.array([0, *(p.person_id for p in persons)], dtype=np.uint8)
    return [ids[lab] for lab in label_foreground(cameras, foregrounds, meshes, distance_mask=3)]


def _warm_up(index: int) -> int:
    """A view-pool worker's first task: import what its later tasks need (the renderer and
    its compiled kernels for the part maps, scikit-learn for the mixture fits)."""
    import sklearn.cluster  # noqa: F401

    from worker.vision.render.raster import load_kernels

    load_kernels()
    return index


class FrameSegmenter:
    """Segments the frames of one sequence, one after the other (see module docstring).

    cameras: the calibrated views. settings: SegmentationSettings. seed: the shape prior's
    pose samples are drawn from a generator seeded by (seed, frame index), so a resumed run
    draws the same samples. processes: worker processes segmenting the views of a frame in
    parallel (``segment.view_pool``, started once and kept across frames; the larger of this
    and ``settings.processes``); 1: in-process. The labels do not depend on it. ``close()``
    (or a ``with`` block) stops the pool. ``timings``: wall seconds of the last ``segment``
    ("appearance": part maps and mixture fits, "prior": the shape prior, "views": unary, MRF
    and contours of all views, "total"). A frame whose persons stand apart in every view is
    labelled by nearest box instead (``worker.vision.segmentation.separation``; counted in
    ``separated_frames``). ``appearance``: the last fitted AppearanceModel, the start of the
    next frame's EM when ``settings.appearance.warm_start`` (``appearance_arrays`` /
    ``load_appearance_arrays`` carry it through a checkpoint, so a resumed run fits the same).
    """

    def __init__(
        self,
        cameras: Sequence[Camera],
        settings: SegmentationSettings | None = None,
        seed: int = 0,
        processes: int = 1,
    ):
        self.cameras = list(cameras)
        self.settings = settings or SegmentationSettings()
        self.seed = seed
        self.first_views: list[LabelledView] | None = None
        self.timings: dict[str, float] = {}
        self.separated_frames = 0  # frames labelled by nearest box (separation.py)
        self.appearance: AppearanceModel | None = None
        n = max(int(processes), self.settings.processes)
        self._pool = view_pool(min(n, len(self.cameras))) if n > 1 else None
        if self._pool is not None:  # start the workers and their imports now, not at frame 1
            for k in range(min(n, len(self.cameras))):
                self._pool.submit(_warm_up, k)

    def close(self) -> None:
        """Stop the view pool, if any (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> FrameSegmenter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def appearance_arrays(self) -> dict[str, np.ndarray]:
        """The last fitted model as arrays (``appearance_to_arrays``; empty before any fit)."""
        return {} if self.appearance is None else appearance_to_arrays(self.appearance)

    def load_appearance_arrays(
        self, arrays: dict[str, np.ndarray], persons: Sequence[PersonState]
    ) -> None:
        """Restore ``appearance_arrays()`` (of these persons); empty arrays: no model."""
        labels = LabelSpace.of(list(persons))
        self.appearance = appearance_from_arrays(arrays, labels) if arrays else None

    def _labelled(self, images, labels, persons) -> list[LabelledView]:
        parts = part_maps(self.cameras, labels, persons, executor=self._pool)
        return [
            LabelledView(img, lab, part)
            for img, lab, part in zip(images, labels, parts, strict=True)
        ]

    def start(self, images, foregrounds, persons: Sequence[PersonState]) -> list[np.ndarray]:
        """Frame 0: labels from the templates; remembered for every later appearance fit."""
        labels = labels_from_models(self.cameras, foregrounds, persons)
        self.first_views = self._labelled(images, labels, persons)
        for person in persons:  # build (and cache) the prior's proxies now, not at frame 1
            proxy_mesh(person.template, self.settings.prior.proxy_faces)
        return labels

    def segment(
        self,
        frame_index: int,
        images: Sequence[np.ndarray],
        foregrounds: Sequence[np.ndarray],
        persons: Sequence[PersonState],
        previous_images: Sequence[np.ndarray],
        previous_labels: Sequence[np.ndarray],
    ) -> list[np.ndarray]:
        """Label maps (H, W) uint8 (0 background, k person k) of frame ``frame_index``, given
        the persons at the previous frame and that frame's images and labels."""
        if self.first_views is None:
            raise RuntimeError("FrameSegmenter.start (frame 0) must run before segment")
        t0 = time.perf_counter()
        apart = separated_views(self.cameras, persons, self.settings.separation_margin_fraction)
        if apart is not None:  # nothing contested in any view (separation.py)
            ids = [p.person_id for p in persons]
            labels = [label_by_boxes(fg, b, ids) for fg, b in zip(foregrounds, apart, strict=True)]
            total = time.perf_counter() - t0
            self.timings = {"appearance": 0.0, "prior": 0.0, "views": total, "total": total}
            self.separated_frames += 1
            return labels
        views = self.first_views + self._labelled(previous_images, previous_labels, persons)
        appearance = fit_appearance(
            views,
            LabelSpace.of(list(persons)),
            self.settings.appearance,
            executor=self._pool,
            start=self.appearance if self.settings.appearance.warm_start else None,
        )
        self.appearance = appearance
        t1 = time.perf_counter()
        rng = np.random.default_rng([self.seed, frame_index])
        prior = compute_shape_prior(
            self.cameras,
            foregrounds,
            list(persons),
            self.settings.prior,
            rng=rng,
            executor=self._pool,
        )
        seg = segment_frame(
            self.cameras,
            images,
            foregrounds,
            list(persons),
            appearance,
            self.settings,
            prior=prior,
            executor=self._pool,
        )
        t2 = time.perf_counter()
        self.timings = {
            "appearance": t1 - t0,
            "prior": prior.timings["total"],
            "views": seg.timings["segmentation"],
            "total": t2 - t0,
        }
        return [seg.labels(cam.name) for cam in self.cameras]
