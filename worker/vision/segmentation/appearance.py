"""Appearance models of paper eq. (16)-(17): an RGB Gaussian mixture H_k^j per body part.

"The color distributions H_k^j are modeled in the RGB color space using Gaussian Mixture Models
(GMMs) [...] updated during tracking by estimating the GMMs from the labeled pixels of the first
and the previous tracked frame." The labelled pixels of person k come from the segmentation of
those frames; their body part from the person's model of that frame rendered into the view
(``part_map``): a pixel labelled k where the render shows person k gets the rendered part.

Fitting is scikit-learn's EM algorithm (k-means++ initialisation, full covariances; OpenCV 5 no
longer ships ``cv2.ml``) written for a batch of mixtures at once (``batch_em.py``: the same fits
to rounding, ~5x less CPU than one ``sklearn.mixture.GaussianMixture`` per part), with
``min_variance`` added to every covariance diagonal (flat synthetic colours would otherwise give
singular covariances).
Evaluation is vectorised NumPy on the fitted parameters, only for the pixels and parts where the
shape prior is non-zero (``segment._colour_unary``; ``log_part_densities(which=...)`` for
one model's densities).

Besides the part mixtures, each person has a whole-body mixture (all of the person's pixels):
the fallback of parts with too few pixels and the colour term of pixels the shape prior does
not cover (``MRFSettings.prior_floor``).

Colours are RGB grey levels 0..255 as float64; densities are per grey level^3.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

from worker.vision.segmentation.blas import single_threaded_blas
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.settings import AppearanceSettings
from worker.vision.segmentation.state import SegmentationError, expect_shape

#: log(2 pi) * 3 / 2: the normaliser of a 3-D Gaussian without its determinant.
_LOG_NORM_3D = 1.5 * np.log(2.0 * np.pi)


def colour_features(colors: np.ndarray) -> np.ndarray:
    """(N, 10) float64 monomials (r^2, g^2, b^2, rg, rb, gb, r, g, b, 1) of (N, 3) colours,
    grey levels: a Gaussian's log density is linear in them (``GaussianMixture``)."""
    c = np.asarray(colors, dtype=np.float64)
    out = np.empty((c.shape[0], 10))
    np.multiply(c, c, out=out[:, 0:3])
    np.multiply(c[:, 0], c[:, 1], out=out[:, 3])
    np.multiply(c[:, 0], c[:, 2], out=out[:, 4])
    np.multiply(c[:, 1], c[:, 2], out=out[:, 5])
    out[:, 6:9] = c
    out[:, 9] = 1.0
    return out


@dataclass(frozen=True, eq=False)
class GaussianMixture:
    """An RGB Gaussian mixture.

    weights: (M,) float64, sum 1. means: (M, 3) float64 grey levels.
    covariances: (M, 3, 3) float64 grey levels^2, symmetric positive definite.

    Evaluation (eq. (16)): log(w_m N(c; mu_m, Sigma_m)) of every component is one product
    ``colour_features(c) @ coefficients``, the quadratic form expanded with P = Sigma^-1:
    -1/2 c'Pc + mu'Pc - 1/2 mu'P mu + log w_m - 1/2 log det(2 pi Sigma_m). The expansion
    costs ~1e-11 nats of rounding (terms of ~1e4 nats at most for colours in 0..255 and
    variances of a few grey levels^2) and is ~3x faster than one (N, 3) product per component.
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.weights).shape[0]
        if np.asarray(self.means).shape != (m, 3):
            raise expect_shape("GaussianMixture.means", np.asarray(self.means).shape, f"({m}, 3)")
        if np.asarray(self.covariances).shape != (m, 3, 3):
            raise expect_shape(
                "GaussianMixture.covariances", np.asarray(self.covariances).shape, f"({m}, 3, 3)"
            )
        chol = np.linalg.cholesky(self.covariances)  # raises LinAlgError if not SPD
        inv_chol = np.linalg.inv(chol)
        log_det = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        log_const = np.log(np.maximum(self.weights, 1e-300)) - _LOG_NORM_3D - 0.5 * log_det
        P = np.swapaxes(inv_chol, 1, 2) @ inv_chol  # Sigma^-1 = L^-T L^-1
        Pmu = np.einsum("mij,mj->mi", P, np.asarray(self.means, dtype=np.float64))
        coefficients = np.empty((10, m))
        coefficients[0:3] = -0.5 * np.diagonal(P, axis1=1, axis2=2).T
        coefficients[3] = -P[:, 0, 1]
        coefficients[4] = -P[:, 0, 2]
        coefficients[5] = -P[:, 1, 2]
        coefficients[6:9] = Pmu.T
        coefficients[9] = log_const - 0.5 * np.einsum("mi,mi->m", self.means, Pmu)
        object.__setattr__(self, "_coefficients", coefficients)

    @property
    def n_components(self) -> int:
        return int(self.weights.shape[0])

    def log_density(self, colors: np.ndarray) -> np.ndarray:
        """log P(I | H) of (N, 3) RGB colours (grey levels) -> (N,) float64."""
        colors = np.asarray(colors, dtype=np.float64)
        if colors.ndim != 2 or colors.shape[1] != 3:
            raise expect_shape("log_density colors", colors.shape, "(N, 3)")
        return self.log_density_of_features(colour_features(colors))

    def log_density_of_features(self, features: np.ndarray) -> np.ndarray:
        """``log_density`` of (N, 10) ``colour_features`` -> (N,) float64."""
        # (M, N), finite; rows, not a max / sum over a short last axis (numpy's reductions
        # along 3 columns cost several times the arithmetic).
        per = self._coefficients.T @ features.T  # type: ignore[attr-defined]  # set in __post_init__
        top = per[0].copy()
        for row in per[1:]:
            np.maximum(top, row, out=top)
        if per.shape[0] == 1:
            return top
        total = np.zeros_like(top)
        for row in per:
            row -= top
            total += np.exp(row, out=row)
        return np.log(total) + top


#: Mixtures fitted in one EM batch at most: a frame's ~30 part mixtures split in two batches
#: that the view pool's two workers fit side by side.
EM_BATCH = 16


def fit_mixture(
    samples: np.ndarray, components: int, settings: AppearanceSettings, seed: int = 0
) -> GaussianMixture:
    """Fit an RGB mixture to (N, 3) colours (grey levels) by EM (``fit_mixtures`` of one).

    Fewer than 10 samples per component: a single Gaussian (sample mean and covariance).
    ``settings.min_variance`` is added to every covariance diagonal.
    """
    return fit_mixtures([(samples, components, seed)], settings)[0]


def fit_mixtures(jobs: Sequence[tuple], settings: AppearanceSettings) -> list[GaussianMixture]:
    """Fit one RGB mixture per job (samples (N, 3) grey levels, components, seed, and
    optionally a start: a GaussianMixture or None): EM as scikit-learn's from a k-means++
    start, or from the job's start when it has ``components`` Gaussians (``batch_em.py``),
    mixtures with the same number of components in batches of ``EM_BATCH`` (in job order); a
    job with fewer than 10 samples per component gets a single Gaussian (sample mean and
    covariance). ``settings.min_variance`` is added to every covariance diagonal."""
    out: list[GaussianMixture | None] = [None] * len(jobs)
    groups: dict[int, list[int]] = {}
    floor = settings.min_variance * np.eye(3)
    for j, (samples, components, *_) in enumerate(jobs):
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 2 or samples.shape[1] != 3:
            raise expect_shape("fit_mixture samples", samples.shape, "(N, 3)")
        if samples.shape[0] < 2:
            raise SegmentationError(f"fit_mixture: need at least 2 samples, got {samples.shape[0]}")
        if components > 1 and samples.shape[0] >= 10 * components:
            groups.setdefault(int(components), []).append(j)
        else:
            cov = np.cov(samples, rowvar=False) + floor
            out[j] = GaussianMixture(np.ones(1), samples.mean(axis=0)[None], cov[None])
    for components, group in groups.items():
        for start in range(0, len(group), EM_BATCH):
            _fit_batch(jobs, group[start : start + EM_BATCH], components, settings, out)
    return cast(list[GaussianMixture], out)  # every job fitted


def _fit_batch(jobs, members: list[int], components: int, settings, out: list) -> None:
    """EM of the jobs ``members`` (all with ``components`` Gaussians) in one batch, into out."""
    from worker.vision.segmentation.batch_em import fit_mixtures as em

    fitted = em(
        [np.asarray(jobs[j][0], dtype=np.float64) for j in members],
        components,
        [jobs[j][2] for j in members],
        settings.min_variance,
        settings.em_iterations,
        [_start_of(jobs[j], components) for j in members],
    )
    for j, (weights, means, covariances) in zip(members, fitted, strict=True):
        # Too few distinct colours for the components: some may empty (or coincide).
        keep = weights > 1e-6
        out[j] = GaussianMixture(
            weights[keep] / weights[keep].sum(), means[keep], covariances[keep]
        )


def _start_of(job: tuple, components: int) -> tuple | None:
    """The (weights, means, covariances) EM of ``job`` starts from, or None (k-means++): its
    start mixture when it has ``components`` Gaussians (a fit can lose empty ones)."""
    start = job[3] if len(job) > 3 else None
    if start is None or start.weights.shape[0] != components:
        return None
    return start.weights, start.means, start.covariances


@dataclass(frozen=True, eq=False)
class LabelledView:
    """Pixels of one view of one frame with known person and body part.

    image: (H, W, 3) uint8 RGB. persons: (H, W) uint8 person id per pixel (0 = background).
    parts: (H, W) int16 part index within the pixel's person, -1 where unknown.
    """

    image: np.ndarray
    persons: np.ndarray
    parts: np.ndarray

    def __post_init__(self) -> None:
        h, w = np.asarray(self.persons).shape[:2]
        if np.asarray(self.image).shape != (h, w, 3):
            raise expect_shape("LabelledView.image", np.asarray(self.image).shape, f"({h}, {w}, 3)")
        if np.asarray(self.persons).shape != (h, w):
            raise expect_shape("LabelledView.persons", np.asarray(self.persons).shape, "(H, W)")
        if np.asarray(self.parts).shape != (h, w):
            raise expect_shape("LabelledView.parts", np.asarray(self.parts).shape, f"({h}, {w})")


def part_map(camera, persons_map: np.ndarray, persons) -> np.ndarray:
    """Body part of every labelled pixel from the persons' models rendered into ``camera``.

    camera: worker.vision.cameras.Camera. persons_map: (H, W) uint8 person labels (0 = background).
    persons: the PersonStates of that frame (their surfaces S and template parts).
    Returns (H, W) int16: the rendered part where the render shows the pixel's own person,
    -1 elsewhere.
    """
    return _part_map_of_meshes(camera, persons_map, _part_meshes(persons))


def part_maps(cameras, persons_maps, persons, executor: Executor | None = None) -> list:
    """``part_map`` of every view: (H, W) int16 per camera; executor: where the views are
    rendered (e.g. the view pool; the same maps either way)."""
    meshes = _part_meshes(persons)
    jobs = [(cam, lab, meshes) for cam, lab in zip(cameras, persons_maps, strict=True)]
    if executor is None:
        return [_part_map_of_meshes(*job) for job in jobs]
    return list(executor.map(_part_map_star, [job + (1,) for job in jobs]))


def _part_meshes(persons) -> list:
    from worker.vision.render import RenderMesh

    return [
        RenderMesh(
            p.surface(), p.template.faces, p.person_id, p.template.face_parts.astype(np.int16)
        )
        for p in persons
    ]


def _part_map_star(job: tuple) -> np.ndarray:
    return _part_map_of_meshes(*job)


def _part_map_of_meshes(
    camera, persons_map: np.ndarray, meshes: list, nthreads: int = 0
) -> np.ndarray:
    """``part_map`` with the persons' surfaces given as RenderMeshes (with face parts).

    The meshes are rasterised at full resolution inside their projected box
    (``worker.vision.render.raster.raster_layers``: one pass over the triangles, no BVH to build);
    nthreads is accepted for the pool's calls (one view is one thread here).
    """
    from worker.vision.render import region_of_interest
    from worker.vision.render.raster import raster_layers

    persons_map = np.asarray(persons_map)
    if persons_map.shape != (camera.height, camera.width):
        raise expect_shape(
            "part_map persons_map", persons_map.shape, f"({camera.height}, {camera.width})"
        )
    out = np.full(persons_map.shape, -1, dtype=np.int16)
    roi = region_of_interest(camera, meshes, 2)
    if roi is None:
        return out
    x0, y0, x1, y1 = roi
    (layers,) = raster_layers([camera], meshes, 1.0, [roi], threads=1)
    crop = persons_map[y0:y1, x0:x1]
    own = (crop > 0) & (layers.person == crop)
    out[y0:y1, x0:x1] = np.where(own, layers.part, -1)
    return out


def _eroded(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.erode(mask.astype(np.uint8), kernel).astype(bool)


def _draw(samples: list[np.ndarray], limit: int, rng: np.random.Generator) -> np.ndarray:
    pool = np.concatenate(samples) if samples else np.zeros((0, 3))
    if pool.shape[0] > limit:
        pool = pool[rng.choice(pool.shape[0], limit, replace=False)]
    return pool.astype(np.float64)


@dataclass(frozen=True, eq=False)
class AppearanceModel:
    """The mixtures H_k^j of every label b_k^j and each person's whole-body mixture.

    labels: the label space. parts: L mixtures, label order. bodies: K mixtures, person order.
    part_fallback: (L,) bool, True where the part had too few pixels and uses the body mixture.
    """

    labels: LabelSpace
    parts: tuple[GaussianMixture, ...]
    bodies: tuple[GaussianMixture, ...]
    part_fallback: np.ndarray

    def log_part_densities(self, colors: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """log P(I_i | H_b) for (N, 3) colours: (N, L) float64.

        which: optional (N, L) bool; entries that are False are not evaluated (-inf).
        """
        features = colour_features(colors)
        out = np.full((features.shape[0], self.labels.n_labels), -np.inf)
        for b, gmm in enumerate(self.parts):
            if which is None:
                out[:, b] = gmm.log_density_of_features(features)
            else:
                rows = np.flatnonzero(which[:, b])
                if rows.size:
                    out[rows, b] = gmm.log_density_of_features(features[rows])
        return out


def appearance_to_arrays(model: AppearanceModel) -> dict[str, np.ndarray]:
    """The mixtures of ``model`` as flat arrays (a checkpoint's npz): "counts" (L + K,) int64
    Gaussians per mixture (parts in label order, then bodies), "weights" (M,), "means"
    (M, 3), "covariances" (M, 3, 3) float64 of all M Gaussians in that order, and
    "part_fallback" (L,) bool."""
    mixtures = [*model.parts, *model.bodies]
    return {
        "counts": np.array([g.weights.shape[0] for g in mixtures], dtype=np.int64),
        "weights": np.concatenate([g.weights for g in mixtures]),
        "means": np.concatenate([g.means for g in mixtures]),
        "covariances": np.concatenate([g.covariances for g in mixtures]),
        "part_fallback": np.asarray(model.part_fallback, dtype=bool),
    }


def appearance_from_arrays(arrays: dict[str, np.ndarray], labels: LabelSpace) -> AppearanceModel:
    """The AppearanceModel of ``appearance_to_arrays`` for ``labels`` (the same persons)."""
    counts = np.asarray(arrays["counts"], dtype=np.int64)
    if counts.shape != (labels.n_labels + labels.n_persons,):
        raise expect_shape(
            "appearance counts", counts.shape, f"({labels.n_labels + labels.n_persons},)"
        )
    ends = np.cumsum(counts)
    mixtures = [
        GaussianMixture(
            np.asarray(arrays["weights"][a:b], dtype=np.float64),
            np.asarray(arrays["means"][a:b], dtype=np.float64),
            np.asarray(arrays["covariances"][a:b], dtype=np.float64),
        )
        for a, b in zip(ends - counts, ends, strict=True)
    ]
    fallback = np.asarray(arrays["part_fallback"], dtype=bool)
    return AppearanceModel(
        labels, tuple(mixtures[: labels.n_labels]), tuple(mixtures[labels.n_labels :]), fallback
    )


def fit_appearance(
    views: Sequence[LabelledView],
    labels: LabelSpace,
    settings: AppearanceSettings | None = None,
    seed: int = 0,
    executor: Executor | None = None,
    start: AppearanceModel | None = None,
) -> AppearanceModel:
    """Fit H_k^j to the labelled pixels of ``views`` (e.g. every view of the first and of the
    previous frame), eroded by ``fit_erosion_px`` (mixed colours at the edges; a region that
    erosion empties is used whole). Parts with fewer than ``min_samples`` pixels use the
    person's whole-body mixture. executor: where the EM fits run (e.g. the view pool of
    ``segment.view_pool``); the samples are drawn here either way, so the model is the same.

    start: a model of the same labels (e.g. the previous frame's): every mixture that had a
    fit of its own there with all its Gaussians starts EM from that fit instead of k-means++
    (the colours change little from frame to frame, so EM converges in fewer steps); None, or
    a model of other labels: k-means++ everywhere."""
    settings = AppearanceSettings() if settings is None else settings
    if start is not None and not start.labels.same_as(labels):
        start = None
    with single_threaded_blas():
        return _fit_appearance(views, labels, settings, seed, executor, start)


def _region_samples(
    image: np.ndarray, regions: np.ndarray, n_regions: int, radius: int, min_samples: int
) -> list[np.ndarray | None]:
    """Colours of every region of a label image, eroded (``_eroded`` of each region's mask).

    image: (h, w, 3) uint8. regions: (h, w) int16 region id per pixel, -1 for none.
    Returns per region id 0..n_regions-1 its (N, 3) colours in row-major pixel order: those
    of its eroded mask when that keeps at least ``min_samples`` pixels (at least 1 when
    min_samples is 0), else of the whole mask; None for a region without pixels.

    A pixel lies in the eroded mask of region r iff the minimum and the maximum of the
    region ids over the structuring element both equal r (one erosion and one dilation of
    the label image for all regions; the image border counts as inside, as for cv2.erode).
    """
    if radius > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        low = cv2.erode(regions, kernel)
        high = cv2.dilate(regions, kernel)
        core = (low == regions) & (high == regions) & (regions >= 0)
    else:
        core = regions >= 0
    inside = regions >= 0
    ids = regions[inside].astype(np.int64)
    n_mask = np.bincount(ids, minlength=n_regions)
    n_core = np.bincount(regions[core].astype(np.int64), minlength=n_regions)
    use_core = n_core >= max(min_samples, 1)
    take = np.where(use_core[np.maximum(regions, 0)], core, inside)
    chosen = regions[take].astype(np.int64)
    colors = image[take]
    order = np.argsort(chosen, kind="stable")
    counts = np.bincount(chosen, minlength=n_regions)
    groups = np.split(colors[order], np.cumsum(counts)[:-1])
    return [groups[r] if n_mask[r] else None for r in range(n_regions)]


def _fit_appearance(
    views: Sequence[LabelledView],
    labels: LabelSpace,
    settings: AppearanceSettings,
    seed: int,
    executor: Executor | None,
    start: AppearanceModel | None = None,
) -> AppearanceModel:
    rng = np.random.default_rng(seed)
    body_samples, part_samples = _labelled_colours(views, labels, settings)
    # Draw every pool first (in the order of the generator), then fit (possibly elsewhere).
    body_pools = []
    for k in range(labels.n_persons):
        pool = _draw(body_samples[k], settings.max_samples, rng)
        if pool.shape[0] < settings.min_samples:
            raise SegmentationError(
                f"person {int(labels.person_ids[k])}: {pool.shape[0]} labelled pixels, "
                f"need at least {settings.min_samples} to fit an appearance model"
            )
        body_pools.append(pool)
    part_pools = [_draw(part_samples[b], settings.max_samples, rng) for b in range(labels.n_labels)]
    fallback = np.array([p.shape[0] < settings.min_samples for p in part_pools], dtype=bool)
    body_starts = [None] * labels.n_persons if start is None else list(start.bodies)
    part_starts = [
        None if start is None or start.part_fallback[b] else start.parts[b]
        for b in range(labels.n_labels)
    ]
    jobs = [
        (pool, settings.body_components, seed + 1000 + k, body_starts[k])
        for k, pool in enumerate(body_pools)
    ] + [
        (pool, settings.components, seed + b, part_starts[b])
        for b, pool in enumerate(part_pools)
        if not fallback[b]
    ]
    fitted = _fit_jobs(jobs, settings, executor)
    bodies = fitted[: labels.n_persons]
    rest = iter(fitted[labels.n_persons :])
    person_of = labels.label_person_index
    parts = [bodies[person_of[b]] if fallback[b] else next(rest) for b in range(labels.n_labels)]
    return AppearanceModel(labels, tuple(parts), tuple(bodies), fallback)


def _labelled_colours(
    views: Sequence[LabelledView], labels: LabelSpace, settings: AppearanceSettings
) -> tuple[list[list[np.ndarray]], list[list[np.ndarray]]]:
    """Colour samples of the labelled pixels, eroded by ``fit_erosion_px``: per person
    (whole body; a region that erosion empties is used whole) and per body-part label
    (regions with fewer than ``min_samples`` pixels left out). Returns (body samples, part
    samples), each a list per person / label of (M, 3) colour arrays, one per view."""
    part_samples: list[list[np.ndarray]] = [[] for _ in range(labels.n_labels)]
    body_samples: list[list[np.ndarray]] = [[] for _ in range(labels.n_persons)]
    radius = settings.fit_erosion_px
    slot = np.full(256, -1, dtype=np.int16)  # person id -> person position
    slot[labels.person_ids] = np.arange(labels.n_persons)
    for view in views:
        persons = np.asarray(view.persons)
        ys, xs = np.nonzero(persons)
        if ys.size == 0:
            continue
        # The labelled pixels' box, grown so that erosion sees the same neighbourhoods.
        y0, y1 = max(int(ys.min()) - radius - 1, 0), int(ys.max()) + radius + 2
        x0, x1 = max(int(xs.min()) - radius - 1, 0), int(xs.max()) + radius + 2
        image = np.asarray(view.image)[y0:y1, x0:x1]
        who = slot[persons[y0:y1, x0:x1]]  # person position, -1 background / other ids
        # Bodies: a region that erosion empties is used whole ("core.any()").
        for k, colors in enumerate(_region_samples(image, who, labels.n_persons, radius, 1)):
            if colors is not None:
                body_samples[k].append(colors)
        parts = np.asarray(view.parts)[y0:y1, x0:x1].astype(np.int64)
        n_parts = np.diff(labels.offsets)[np.maximum(who, 0)]
        valid = (who >= 0) & (parts >= 0) & (parts < n_parts)
        label = np.where(valid, labels.offsets[:-1][np.maximum(who, 0)] + parts, -1)
        found = _region_samples(
            image, label.astype(np.int16), labels.n_labels, radius, settings.min_samples
        )
        for b, colors in enumerate(found):
            if colors is not None:
                part_samples[b].append(colors)
    return body_samples, part_samples


def _fit_jobs(
    jobs: list, settings: AppearanceSettings, executor: Executor | None
) -> list[GaussianMixture]:
    """Fit the mixtures of ``jobs`` (pool, components, seed, start) in-process, or in the
    pool in the same batches (EM_BATCH mixtures of one size). Returns them in job order."""
    if executor is None:
        fitted = fit_mixtures(jobs, settings)
    else:  # the same batches as in-process (EM_BATCH mixtures of one size), in the pool
        sizes = [c if c > 1 and len(p) >= 10 * c else 1 for p, c, *_ in jobs]
        batches = []
        for c in sorted(set(sizes)):
            group = [j for j, size in enumerate(sizes) if size == c]
            batches += [group[a : a + EM_BATCH] for a in range(0, len(group), EM_BATCH)]
        results = executor.map(
            _fit_star, [[jobs[j] for j in b] for b in batches], [settings] * len(batches)
        )
        fitted = cast(list[GaussianMixture], [None] * len(jobs))  # filled below
        for batch, done in zip(batches, results, strict=True):
            for j, gmm in zip(batch, done, strict=True):
                fitted[j] = gmm
    return fitted


def _fit_star(jobs: list, settings: AppearanceSettings) -> list[GaussianMixture]:
    """``fit_mixtures`` in a worker process, with one BLAS thread."""
    with single_threaded_blas():
        return fit_mixtures(jobs, settings)
