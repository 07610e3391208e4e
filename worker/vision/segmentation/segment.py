"""Per-view multi-person segmentation (paper Sec. 5, Algorithm 2 lines 1-5) and its frame driver.

For a view c of frame t+1 (after the shape prior of all views, ``shape_prior.py``):

1. unary potential of person k at foreground pixel i, eq. (15)-(17):
       U_i(k) = -log( sum_j P(I_i | H_k^j) P(i in B_k^j) + epsilon P(I_i | H_k) ),
   P(I | H_k^j) the part mixture (``appearance.py``), P(i in B_k^j) the shape prior eq. (22)
   interpolated from its reduced grid to full resolution, and epsilon P(I | H_k) a small
   whole-body colour term (``MRFSettings.prior_floor``) so that pixels no pose sample covers
   still get a finite, appearance-driven cost (the paper's eq. (17) is 0 there);
2. the MRF eq. (12)-(14) over the view's foreground pixels, solved by alpha-expansion
   (``mrf.py``; labels 1..K, the background is fixed by the silhouette);
3. contour labelling, Sec. 5.3 (``contours.py``): a contour map giving each outline pixel to
   its person, boundary pixels between persons to the nearer one (the labels stay as the MRF
   set them).

``segment_frame`` computes the shape prior once for all views (its sample weights eq. (21) sum
over every view) and then segments the views, in worker processes when
``SegmentationSettings.processes`` > 1 or an executor is given (the per-view work imports
nothing of the renderer; only the image and silhouette inside the prior's roi travel).

Ablations of Fig. 14: ``MRFSettings.use_appearance = False`` sets P(I | H) = 1 (shape prior
only); ``use_shape_prior = False`` sets P(i in B_k^j) = 1 / (number of parts of k) (appearance
only).
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.child_processes import exit_with
from worker.vision.segmentation.appearance import AppearanceModel, colour_features
from worker.vision.segmentation.blas import single_threaded_blas
from worker.vision.segmentation.contours import label_contours
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.mrf import alpha_expansion, grid_pairs, pairwise_weights
from worker.vision.segmentation.prior_view import ViewPrior
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.segmentation.state import (
    PersonState,
    SegmentationError,
    check_persons,
    expect_shape,
)

#: Prior values at or below this are treated as 0 (the colour density is not evaluated there).
PRIOR_EVAL_MIN = 1e-6


@dataclass(eq=False)
class ViewSegmentation:
    """The segmentation of one view.

    camera_name: the view. labels: (H, W) uint8, 0 = background, k = person k.
    contours: (H, W) uint8, person id on the pixels of that person's outline (Sec. 5.3).
    energy_initial, energy: Psi of eq. (12) for the unary argmin and for the result, nats.
    moves: graph cuts solved. sigma: the contrast sigma of eq. (13) used, grey levels.
    timings: seconds per stage ("unary", "mrf", "contours", "total").
    """

    camera_name: str
    labels: np.ndarray
    contours: np.ndarray
    energy_initial: float = 0.0
    energy: float = 0.0
    moves: int = 0
    sigma: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)


@dataclass(eq=False)
class FrameSegmentation:
    """All views of one frame: camera name -> ViewSegmentation, the shape prior used, and
    seconds spent ("prior": shape prior, "segmentation": all views' unary + MRF + contours,
    wall clock)."""

    views: dict[str, ViewSegmentation]
    prior: object
    timings: dict[str, float] = field(default_factory=dict)

    def labels(self, camera_name: str) -> np.ndarray:
        return self.views[camera_name].labels


def unary_potentials(
    colors: np.ndarray,
    prior: np.ndarray,
    appearance: AppearanceModel,
    settings: SegmentationSettings,
) -> np.ndarray:
    """U_i(k) of step 1 of the module doc for N pixels: (N, K) float64 nats.

    colors: (N, 3) float64 RGB grey levels. prior: (N, L) float32 P(i in B_k^j) per label of
    ``appearance.labels``.
    """
    labels = appearance.labels
    n = colors.shape[0]
    if prior.shape != (n, labels.n_labels):
        raise expect_shape("unary_potentials prior", prior.shape, f"({n}, {labels.n_labels})")
    mrf = settings.mrf
    if mrf.use_shape_prior:
        pi = prior.astype(np.float64)
    else:
        pi = np.repeat(1.0 / np.diff(labels.offsets), np.diff(labels.offsets))[None].repeat(n, 0)
    present = pi > PRIOR_EVAL_MIN
    if mrf.use_appearance:
        return _colour_unary(colors, pi, present, appearance, mrf.prior_floor)
    log_parts = np.where(present, 0.0, -np.inf)  # P(I | H) = 1 (Fig. 14, shape prior only)
    log_bodies = np.zeros((n, labels.n_persons))
    # Sum of eq. (17) in the linear domain after a per-pixel shift (the largest log density):
    # one matrix product sums each person's parts.
    shift = np.maximum(log_parts.max(axis=1), log_bodies.max(axis=1))[:, None]
    mixed = np.exp(log_parts - shift) * np.where(present, pi, 0.0)
    owner = np.zeros((labels.n_labels, labels.n_persons))
    owner[np.arange(labels.n_labels), labels.label_person_index] = 1.0
    total = mixed @ owner + mrf.prior_floor * np.exp(log_bodies - shift)
    # A person whose colour terms all underflow still gets a finite (huge) cost.
    return -(np.log(np.maximum(total, np.finfo(np.float64).tiny)) + shift)


def _colour_unary(
    colors: np.ndarray,
    pi: np.ndarray,
    present: np.ndarray,
    appearance: AppearanceModel,
    prior_floor: float,
) -> np.ndarray:
    """U_i(k) with the colour terms of eq. (17), over the present (pixel, label) pairs only
    (about a tenth of all in a hug): per pixel the largest log density (present parts and
    bodies) is the shift, and each label adds exp(log P(I | H_b) - shift) pi_b to its person.

    colors: (N, 3) float64. pi: (N, L) float64 prior; present: (N, L) bool pairs evaluated.
    Returns (N, K) float64 nats.
    """
    features = colour_features(colors)
    log_bodies = np.stack([g.log_density_of_features(features) for g in appearance.bodies], 1)
    shift = log_bodies[:, 0].copy()  # per-pixel max, column by column (K is small)
    for k in range(1, log_bodies.shape[1]):
        np.maximum(shift, log_bodies[:, k], out=shift)
    terms = []
    for b, gmm in enumerate(appearance.parts):
        rows = np.flatnonzero(present[:, b])
        if rows.size:
            log_part = gmm.log_density_of_features(features[rows])
            shift[rows] = np.maximum(shift[rows], log_part)
            terms.append((b, rows, log_part))
    total = prior_floor * np.exp(log_bodies - shift[:, None])
    person_of = appearance.labels.label_person_index
    for b, rows, log_part in terms:
        total[rows, person_of[b]] += np.exp(log_part - shift[rows]) * pi[rows, b]
    # A person whose colour terms all underflow still gets a finite (huge) cost.
    return -(np.log(np.maximum(total, np.finfo(np.float64).tiny)) + shift[:, None])


def _segment_crop(*args) -> ViewSegmentation:
    """The work of one view on its roi crop (what a worker process receives and returns)."""
    with single_threaded_blas():
        return _segment_crop_arrays(*args)


def _segment_crop_arrays(
    camera_name: str,
    image: np.ndarray,
    fg: np.ndarray,
    appearance: AppearanceModel,
    view_prior: ViewPrior,
    settings: SegmentationSettings,
) -> ViewSegmentation:
    """Steps 1-3 of the module doc on the roi of ``view_prior``.

    image: (h, w, 3) uint8 and fg: (h, w) bool, the view's image and silhouette cropped to the
    roi. Returns a ViewSegmentation whose labels and contours are (h, w) crops too.
    """
    t_start = time.perf_counter()
    labels_space: LabelSpace = appearance.labels
    out = ViewSegmentation(camera_name, np.zeros(fg.shape, np.uint8), np.zeros(fg.shape, np.uint8))
    colors = image[fg].astype(np.float64)

    t0 = time.perf_counter()
    prior = view_prior.full_resolution()[fg]
    unary = unary_potentials(colors, prior, appearance, settings)
    out.timings["unary"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pairs, distance = grid_pairs(fg)
    weights, sigma = pairwise_weights(
        colors, pairs, distance, settings.mrf.mu, settings.mrf.kappa, settings.mrf.sigma
    )
    result = alpha_expansion(unary, pairs, weights, max_cycles=settings.mrf.max_cycles)
    out.energy_initial, out.energy = result.energies[0], result.energy
    out.moves, out.sigma = result.moves, sigma
    out.labels[fg] = labels_space.person_ids[result.labels]
    out.timings["mrf"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth = view_prior.full_resolution_depth()
    if settings.contours.enabled and depth is not None:
        out.contours = label_contours(
            out.labels, depth, labels_space.person_ids, settings.contours.radius_px
        )
    out.timings["contours"] = time.perf_counter() - t0
    out.timings["total"] = time.perf_counter() - t_start
    return out


def _crop_job(camera_name, image, foreground, appearance, view_prior, settings):
    """(arguments of _segment_crop, roi) for one view, or None when it has no foreground."""
    if not np.any(foreground):
        return None
    if view_prior is None:
        raise SegmentationError(f"view {camera_name!r}: foreground pixels but no shape prior")
    x0, y0, x1, y1 = view_prior.roi
    inside = np.count_nonzero(foreground[y0:y1, x0:x1])
    if inside != np.count_nonzero(foreground):
        raise SegmentationError(f"view {camera_name!r}: foreground outside the prior's roi")
    args = (
        camera_name,
        np.ascontiguousarray(image[y0:y1, x0:x1]),
        np.ascontiguousarray(foreground[y0:y1, x0:x1]),
        appearance,
        view_prior,
        settings,
    )
    return args, view_prior.roi


def _paste(result: ViewSegmentation, roi, shape: tuple[int, int]) -> ViewSegmentation:
    """The crop result of a view as full-image maps (H, W)."""
    labels = np.zeros(shape, np.uint8)
    contours = np.zeros(shape, np.uint8)
    if roi is not None:
        x0, y0, x1, y1 = roi
        labels[y0:y1, x0:x1] = result.labels
        contours[y0:y1, x0:x1] = result.contours
    result.labels, result.contours = labels, contours
    return result


def _check_view(camera: Camera, image: np.ndarray, foreground: np.ndarray):
    image = np.asarray(image)
    foreground = np.asarray(foreground)
    if image.shape != (camera.height, camera.width, 3):
        raise expect_shape(
            f"image of {camera.name}", image.shape, f"({camera.height}, {camera.width}, 3)"
        )
    if foreground.shape != (camera.height, camera.width):
        raise expect_shape(
            f"foreground of {camera.name}", foreground.shape, f"({camera.height}, {camera.width})"
        )
    return image, foreground.astype(bool)


def _check_labels(persons: Sequence[PersonState], appearance: AppearanceModel, prior) -> None:
    ids = [p.person_id for p in persons]
    if list(appearance.labels.person_ids) != ids:
        raise SegmentationError(
            f"appearance model persons {appearance.labels.person_ids.tolist()} != persons {ids}"
        )
    if not appearance.labels.same_as(prior.labels):
        raise SegmentationError("appearance model and shape prior have different labels")


def segment_view_detailed(
    camera: Camera,
    image: np.ndarray,
    foreground_mask: np.ndarray,
    persons: Sequence[PersonState],
    appearance: AppearanceModel,
    prior,
    settings: SegmentationSettings | None = None,
) -> ViewSegmentation:
    """``segment_view`` with energies, contours and timings (see ViewSegmentation)."""
    settings = SegmentationSettings() if settings is None else settings
    persons = check_persons(list(persons))
    _check_labels(persons, appearance, prior)
    image, foreground = _check_view(camera, image, foreground_mask)
    shape = (camera.height, camera.width)
    job = _crop_job(
        camera.name, image, foreground, appearance, prior.views.get(camera.name), settings
    )
    if job is None:
        return ViewSegmentation(camera.name, np.zeros(shape, np.uint8), np.zeros(shape, np.uint8))
    args, roi = job
    return _paste(_segment_crop(*args), roi, shape)


def segment_view(
    camera: Camera,
    image: np.ndarray,
    foreground_mask: np.ndarray,
    persons: Sequence[PersonState],
    appearance: AppearanceModel,
    prior,
    settings: SegmentationSettings | None = None,
) -> np.ndarray:
    """Label every foreground pixel of one view with its person (module doc).

    camera: the view. image: (H, W, 3) uint8 RGB frame t+1. foreground_mask: (H, W) bool
    silhouette F_c. persons: every person at frame t (ids = labels). appearance: the part
    mixtures (``fit_appearance``). prior: the frame's ShapePrior (``compute_shape_prior``).
    Returns labels (H, W) uint8: 0 background, k person k.
    """
    return segment_view_detailed(
        camera, image, foreground_mask, persons, appearance, prior, settings
    ).labels


def segment_frame(
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],
    foregrounds: Sequence[np.ndarray],
    persons: Sequence[PersonState],
    appearance: AppearanceModel,
    settings: SegmentationSettings | None = None,
    *,
    prior=None,
    executor: Executor | None = None,
) -> FrameSegmentation:
    """Segment all views of frame t+1 (Algorithm 2 before the per-person tracking).

    cameras, images, foregrounds: per view, as in ``segment_view``. persons: at frame t.
    prior: a precomputed ShapePrior, else computed here (``settings.prior``).
    executor: where the views run (e.g. ``view_pool(n)`` kept across frames); default a pool
    of ``settings.processes`` workers for this call, or in-process when 1.
    """
    settings = SegmentationSettings() if settings is None else settings
    cameras = list(cameras)
    persons = check_persons(list(persons))
    if not len(images) == len(foregrounds) == len(cameras):
        raise SegmentationError(
            f"{len(cameras)} cameras, {len(images)} images, {len(foregrounds)} foregrounds"
        )
    checked = [_check_view(c, i, f) for c, i, f in zip(cameras, images, foregrounds, strict=True)]
    timings = {}
    t0 = time.perf_counter()
    if prior is None:
        from worker.vision.segmentation.shape_prior import compute_shape_prior

        prior = compute_shape_prior(cameras, [f for _, f in checked], persons, settings.prior)
    timings["prior"] = time.perf_counter() - t0
    _check_labels(persons, appearance, prior)

    t0 = time.perf_counter()
    jobs = [
        _crop_job(c.name, img, fg, appearance, prior.views.get(c.name), settings)
        for c, (img, fg) in zip(cameras, checked, strict=True)
    ]
    work = [job[0] for job in jobs if job is not None]
    if executor is None and settings.processes > 1:
        with view_pool(settings.processes) as pool:
            done = list(pool.map(_segment_star, work))
    elif executor is not None:
        done = list(executor.map(_segment_star, work))
    else:
        done = [_segment_crop(*a) for a in work]
    finished = iter(done)
    results = []
    for cam, job in zip(cameras, jobs, strict=True):
        shape = (cam.height, cam.width)
        if job is None:
            empty = ViewSegmentation(cam.name, np.zeros(shape, np.uint8), np.zeros(shape, np.uint8))
            results.append(empty)
        else:
            results.append(_paste(next(finished), job[1], shape))
    timings["segmentation"] = time.perf_counter() - t0
    return FrameSegmentation({r.camera_name: r for r in results}, prior, timings)


def view_pool(processes: int) -> ProcessPoolExecutor:
    """A process pool for ``segment_frame(executor=...)``, to keep across frames.

    Workers start from a fork server (``multiprocessing`` "forkserver" context), not by
    forking the caller: the caller runs Open3D's and OpenCV's thread pools, whose locks a
    forked child could inherit held. A view's work imports only this module's dependencies
    (NumPy, OpenCV, PyMaxflow); the shape prior's samples and the part maps sent to the pool
    import the renderer. Every worker exits on its own when the caller's process is gone
    (``exit_with``), e.g. after a SIGKILL, instead of waiting forever for work.
    """
    return ProcessPoolExecutor(
        max_workers=int(processes),
        mp_context=get_context("forkserver"),
        initializer=exit_with,
        initargs=(os.getpid(),),
    )


def _segment_star(args: tuple) -> ViewSegmentation:
    return _segment_crop(*args)
