"""3D shape prior P(i in B_k^j | S, Theta, l_i) of paper Sec. 5.2.1-5.2.2, eq. (18)-(23).

Poses Theta^n of all K persons are drawn from P(Theta), a Gaussian around the previous poses
Theta^t (eq. (18)); each sample deforms the previous surfaces S^t by linear blend skinning
(``PersonState.relative_transforms``) and is rendered with the body parts of all persons into
every view c, giving the label map B_c(Theta^n) (one label per person and body part, -1 where no
body is hit). Each sample is weighted by its silhouette consistency with the unlabelled
foreground F_c of all views,

    d'_ci = I'_F(F_ci, B_ci) g'_F + I'_B(B_ci, F_ci) g'_B                         (eq. (20))
    I'_F = [i in F_c, no body part at i],  g'_F = 1
    I'_B = [a body part b of person k at i, i not in F_c],  g'_B = Z_k / Z_b

(Z_b: area of part b in B_c(Theta^n), Z_k: area of person k), w_n proportional to
exp(-beta sum_c sum_i d'_ci) (eq. (19), (21)), and the prior of label b_k^j at pixel i is
sum_n w_n [B_ci(Theta^n) = b_k^j] (eq. (22)-(23)).

Choices the paper leaves open, made here:

* P(Theta): independent Gaussians, std ``sigma_joint_rad`` per joint angle, and a root motion
  applied on the left of the root transform: a rotation with std ``sigma_rotation_rad`` about
  the posed root joint and a translation with std ``sigma_translation_m``. Sample 0 is Theta^t
  itself (``include_mean``).
* Intersections (Sec. 5.2.2): each sample is also rendered with front-face culling; the label
  becomes the culled one only where the two labels belong to different persons.
* Rendering (``renderer``): by default a z-buffer rasteriser (``worker.vision.render.raster``,
  as the paper's OpenGL renders), or Open3D ray casting (``SceneRenderer``, a BVH per sample,
  back faces by repeated casts); both give the same labels except at grazed triangle edges.
* Resolution: the samples are rendered on a reduced grid (``Camera.pixel_grid``) inside each
  view's region of interest: the previous models' projected box (``roi_margin_px``) joined with
  the foreground's box; one scale for all views, so that the widest of the models' boxes has
  ``grid_px`` pixels along its longer side. F_c enters eq. (20) as the foreground fraction of each grid cell
  (area average), and the energies are counted in full-resolution pixels (grid sums / scale^2).
* The samples render a decimated proxy of every body (``proxy.py``, ``proxy_faces``). When
  ray casting, only the rays through a body part's box are cast, and only those through two
  persons' part boxes get the back-face search (``ray_footprints.py``), with the same labels.
* beta of eq. (19): ``weighting="paper"`` is beta = 1 per full-resolution pixel, under which
  the weights collapse onto the single best sample; the default (``weighting="ess"``) sets beta
  so that the effective sample size 1 / sum w_n^2 is ``target_ess_fraction`` * n, as annealed
  particle filters do (Deutscher & Reid 2005).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import cv2
import numpy as np

from worker.vision.body.skeleton import ROOT_DOF
from worker.vision.body.twists import exp_twist, rigid_transform
from worker.vision.cameras import Camera
from worker.vision.render import (
    RenderLayers,
    RenderMesh,
    SceneRenderer,
    region_of_interest,
)
from worker.vision.render.raster import RasterGrid, rasterize_front, rasterize_labels
from worker.vision.segmentation.blas import single_threaded_blas
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.prior_view import ViewPrior
from worker.vision.segmentation.proxy import ProxyMesh, proxy_mesh, skin_lbs_batch
from worker.vision.segmentation.ray_footprints import PartBoxFootprints
from worker.vision.segmentation.settings import ShapePriorSettings
from worker.vision.segmentation.state import (
    PersonState,
    SegmentationError,
    check_persons,
    expect_shape,
)

#: Bisection steps on log(beta) for the "ess" weighting.
ESS_BISECTION_STEPS = 60
#: Relative tolerance on the effective sample size of the "ess" weighting.
ESS_TOLERANCE = 1e-3


# --------------------------------------------------------------------------- result
@dataclass(eq=False)
class ShapePrior:
    """The shape prior of one frame for all views (eq. (22)).

    labels: the label space (persons and parts). views: camera name -> ViewPrior.
    energies: (n,) float64 sum_c sum_i d'_ci(Theta^n), full-resolution pixels (eq. (19)).
    weights: (n,) float64 w_n of eq. (21). beta: the beta used, 1 / pixel.
    timings: seconds spent per stage ("sample", "render", "accumulate", "depth", "total").
    """

    labels: LabelSpace
    views: dict[str, ViewPrior]
    energies: np.ndarray
    weights: np.ndarray
    beta: float
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def effective_sample_size(self) -> float:
        return float(1.0 / np.sum(self.weights**2))


# --------------------------------------------------------------------------- sampling
def sample_relative_transforms(
    person: PersonState, n: int, settings: ShapePriorSettings, rng: np.random.Generator
) -> np.ndarray:
    """Draw n poses Theta^n from P(Theta) of eq. (18) (see the module doc) for one person.

    Returns (n, J, 4, 4) float64: T_m(Theta^n) T_m(Theta^t)^-1 per sample and joint (sample 0
    is the identity when ``settings.include_mean``).
    """
    skeleton = person.template.skeleton
    thetas = np.repeat(person.theta[None], n, axis=0)
    thetas[:, ROOT_DOF:] += rng.normal(
        0.0, settings.sigma_joint_rad, (n, skeleton.n_dof - ROOT_DOF)
    )
    rotation = rng.normal(0.0, settings.sigma_rotation_rad, (n, 3))
    translation = rng.normal(0.0, settings.sigma_translation_m, (n, 3))
    if settings.include_mean:
        thetas[0] = person.theta
        rotation[0] = 0.0
        translation[0] = 0.0
    relative = person.relative_transforms(thetas)
    # Root motion on the left: x -> R (x - c) + c + t, c the posed root joint.
    centre = skeleton.joint_positions(person.theta)[0]
    R = exp_twist(np.concatenate([np.zeros((n, 3)), rotation], axis=1))[:, :3, :3]
    delta = rigid_transform(R, centre + translation - R @ centre)
    return delta[:, None] @ relative


def _proxy_vertices(
    persons: Sequence[PersonState], proxies: Sequence[ProxyMesh], n: int, settings, rng
) -> list[np.ndarray]:
    """(n, V'_k, 3) proxy surfaces of every person under n pose samples."""
    out = []
    for person, proxy in zip(persons, proxies, strict=True):
        T = sample_relative_transforms(person, n, settings, rng)
        base = proxy.vertices_of(person.surface())
        out.append(skin_lbs_batch(base, proxy.bones, proxy.bone_weights, T))
    return out


# --------------------------------------------------------------------------- one render
def combined_labels(layers: RenderLayers, part_offset: np.ndarray, swap: bool) -> np.ndarray:
    """Label map B_c (h, w) int16 of one render: label offset[person] + part, -1 where none.

    part_offset: (256,) int64 first label of each person id (unused ids: anything).
    swap: apply the Sec. 5.2.2 rule: where the first back-facing hit belongs to another person
        than the first hit, take the back-facing hit's label (a hand inside another person's
        chest shows as the hand).
    """
    back = layers.has_back_faces
    return ray_labels(
        layers.person,
        layers.part,
        layers.back_person if back else None,
        layers.back_part if back else None,
        part_offset,
        swap,
    )


def ray_labels(
    person: np.ndarray,
    part: np.ndarray,
    back_person: np.ndarray | None,
    back_part: np.ndarray | None,
    part_offset: np.ndarray,
    swap: bool,
) -> np.ndarray:
    """``combined_labels`` of arrays of any shape: person (uint8, 0 none) and part (int16) of
    the first hits, back_person / back_part of the first back-facing hits (or None).
    Returns int16 labels of the same shape, -1 where none."""
    part = part.astype(np.int32)
    if swap and back_person is not None:
        assert back_part is not None  # given with back_person
        take = (back_person != 0) & (person != 0) & (back_person != person)
        person = np.where(take, back_person, person)
        part = np.where(take, back_part.astype(np.int32), part)
    labels = np.where(person > 0, part_offset[person] + part, -1)
    return labels.astype(np.int16)


def view_energy(
    labels: np.ndarray,
    foreground: np.ndarray,
    label_person_index: np.ndarray,
    n_persons: int,
    part_area_weighting: bool = True,
) -> float:
    """sum_i d'_ci of eq. (20) for one view, in grid pixels.

    labels: (h, w) int16 label map B_c (-1 none). foreground: (h, w) float32 fraction of each
    grid cell inside F_c, in [0, 1]. label_person_index: (L,) person position of each label.
    """
    return views_energy(
        labels.ravel(),
        foreground.ravel(),
        np.zeros(labels.size, dtype=np.int64),
        1,
        label_person_index,
        n_persons,
        part_area_weighting,
    )


def views_energy(
    labels: np.ndarray,
    foreground: np.ndarray,
    view_of_cell: np.ndarray,
    n_views: int,
    label_person_index: np.ndarray,
    n_persons: int,
    part_area_weighting: bool = True,
) -> float:
    """sum_c sum_i d'_ci of eq. (19)-(20) over the grid cells of several views, grid pixels.

    labels: (N,) int16 labels B_ci of all views' cells (-1 none). foreground: (N,) float32
    fraction of each cell inside F_c. view_of_cell: (N,) int64 view index 0..n_views-1 of each
    cell (Z_b and Z_k of g'_B are areas within the cell's own view).
    """
    covered = labels >= 0
    e_f = float(foreground[~covered].sum())  # I'_F g'_F, g'_F = 1
    n_labels = label_person_index.shape[0]
    index = view_of_cell[covered] * n_labels + labels[covered]
    size = n_views * n_labels
    area = np.bincount(index, minlength=size).astype(np.float64).reshape(n_views, n_labels)
    outside = np.bincount(index, weights=1.0 - foreground[covered], minlength=size)
    if part_area_weighting:
        owner = np.zeros((n_labels, n_persons))
        owner[np.arange(n_labels), label_person_index] = 1.0
        person_area = area @ owner  # Z_k per view
        g_b = np.divide(
            person_area[:, label_person_index], area, out=np.zeros_like(area), where=area > 0
        )  # Z_k / Z_b
    else:
        g_b = np.ones_like(area)
    return e_f + float(outside @ g_b.ravel())


def sample_weights(energies: np.ndarray, settings: ShapePriorSettings) -> tuple[np.ndarray, float]:
    """w_n of eq. (21) from the energies (n,) of eq. (19); returns (weights (n,), beta)."""
    energies = np.asarray(energies, dtype=np.float64)
    spread = energies - energies.min()
    n = energies.shape[0]

    def weights_at(beta: float) -> np.ndarray:
        w = np.exp(-beta * spread)
        return w / w.sum()

    if settings.weighting == "paper" or n == 1 or not np.any(spread > 0):
        beta = settings.energy_scale
        return weights_at(beta), beta
    target = settings.target_ess_fraction * n
    lo, hi = -30.0, 10.0  # log(beta) bracket; beta ~ 1 / energy spread lies well inside
    scale = 1.0 / float(np.median(spread[spread > 0]))
    for _ in range(ESS_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        ess = 1.0 / np.sum(weights_at(scale * np.exp(mid)) ** 2)
        if abs(ess - target) <= ESS_TOLERANCE * target:
            break
        if ess > target:
            lo = mid
        else:
            hi = mid
    beta = scale * float(np.exp(0.5 * (lo + hi)))
    return weights_at(beta), beta


# --------------------------------------------------------------------------- regions
def _foreground_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)


def _union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def prior_rois(
    cameras: Sequence[Camera],
    foregrounds: Sequence[np.ndarray],
    meshes: Sequence[RenderMesh],
    margin_px: float,
) -> tuple[list[tuple[int, int, int, int] | None], list[tuple[int, int, int, int] | None]]:
    """Per view: (the previous models' projected box grown by ``margin_px``, that box joined
    with the foreground's box); None where a box does not exist."""
    models = [region_of_interest(cam, meshes, margin_px) for cam in cameras]
    return models, [
        _union(box, _foreground_box(fg)) for box, fg in zip(models, foregrounds, strict=True)
    ]


def _check_foregrounds(cameras: Sequence[Camera], foregrounds: Sequence[np.ndarray]):
    if len(foregrounds) != len(cameras):
        raise SegmentationError(f"{len(foregrounds)} foreground masks for {len(cameras)} cameras")
    out = []
    for cam, fg in zip(cameras, foregrounds, strict=True):
        fg = np.asarray(fg)
        if fg.shape != (cam.height, cam.width):
            raise expect_shape(
                f"foreground of {cam.name}", fg.shape, f"({cam.height}, {cam.width})"
            )
        out.append(fg.astype(bool))
    return out


# --------------------------------------------------------------------------- the prior
def person_depths(
    cameras: Sequence[Camera],
    persons: Sequence[PersonState],
    rois: Sequence[tuple[int, int, int, int] | None],
    scale: float,
) -> list[np.ndarray | None]:
    """Each person's surface S^t rendered alone per view: (K, h, w) float32 depth, metres
    (inf where missed), over the view's roi at ``scale``; None for a view without roi.
    Rasterised (``worker.vision.render.raster``), the views sharing the cores."""
    active = [c for c, roi in enumerate(rois) if roi is not None]
    grids = [RasterGrid.of(cameras[c], scale, roi) for c, roi in enumerate(rois) if roi is not None]
    out: list[list[np.ndarray]] = [[] for _ in cameras]
    for person in persons:
        renders = rasterize_front(
            [cameras[c] for c in active], grids, person.surface(), person.template.faces
        )
        for c, (_, depth) in zip(active, renders, strict=True):
            out[c].append(depth.astype(np.float32))
    return [np.stack(d) if d else None for d in out]


def compute_shape_prior(
    cameras: Sequence[Camera],
    foregrounds: Sequence[np.ndarray],
    persons: Sequence[PersonState],
    settings: ShapePriorSettings | None = None,
    rng: np.random.Generator | None = None,
    executor: Executor | None = None,
) -> ShapePrior:
    """The shape prior eq. (22) of every view (module doc).

    cameras: the views. foregrounds: per view (H, W) bool unlabelled silhouette F_c of frame
    t+1. persons: every person at frame t. rng: source of the pose samples (default: seeded
    by ``settings.seed``). executor: a process pool (e.g. ``segment.view_pool``) that renders
    the samples in as many contiguous runs as it has workers when ray casting (rasterised
    samples share threads in-process instead); the samples are drawn here, so the prior is
    the same with or without it.
    """
    settings = ShapePriorSettings() if settings is None else settings
    rng = np.random.default_rng(settings.seed) if rng is None else rng
    with single_threaded_blas():
        return _compute_shape_prior(list(cameras), foregrounds, persons, settings, rng, executor)


def _compute_shape_prior(
    cameras: list[Camera],
    foregrounds: Sequence[np.ndarray],
    persons: Sequence[PersonState],
    settings: ShapePriorSettings,
    rng: np.random.Generator,
    executor: Executor | None = None,
) -> ShapePrior:
    t_start = time.perf_counter()
    cameras = list(cameras)
    persons = check_persons(list(persons))
    foregrounds = _check_foregrounds(cameras, foregrounds)
    labels = LabelSpace.of(persons)
    part_offset = np.zeros(256, dtype=np.int64)
    part_offset[labels.person_ids] = labels.offsets[:-1]
    label_person_index = labels.label_person_index

    proxies = [proxy_mesh(p.template, settings.proxy_faces) for p in persons]
    previous = [
        RenderMesh(x.vertices_of(p.surface()), x.faces, p.person_id, x.face_parts)
        for p, x in zip(persons, proxies, strict=True)
    ]
    model_rois, rois = prior_rois(cameras, foregrounds, previous, settings.roi_margin_px)
    active = [c for c, roi in enumerate(rois) if roi is not None]
    timings = {}
    if not active:
        raise SegmentationError("no view has foreground pixels or a visible person")
    scale = _grid_scale(model_rois, rois, active, settings)

    n = settings.n_samples
    t0 = time.perf_counter()
    samples = _proxy_vertices(persons, proxies, n, settings, rng)
    timings["sample"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    active_cams = [cameras[c] for c in active]
    active_rois = [roi for roi in rois if roi is not None]  # the active views' boxes
    fractions = _foreground_fractions(active_cams, active, foregrounds, rois, scale)
    job = _SampleRenders(
        previous,
        proxies,
        active_cams,
        active_rois,
        scale,
        fractions,
        part_offset,
        label_person_index,
        labels.n_persons,
        settings,
    )
    maps, energies = _render_samples(job, samples, n, len(active), settings, executor)
    energies /= scale**2  # grid pixels -> full-resolution pixels
    timings["render"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    weights, beta = sample_weights(energies, settings)
    views: dict[str, ViewPrior] = {}
    for v, c in enumerate(active):
        views[cameras[c].name] = ViewPrior(
            cameras[c].name, active_rois[v], scale, accumulate(maps[v], weights, labels.n_labels)
        )
    timings["accumulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depths = person_depths(active_cams, persons, active_rois, settings.contour_depth_scale)
    for c, depth in zip(active, depths, strict=True):
        views[cameras[c].name].depth = depth
        views[cameras[c].name].depth_scale = settings.contour_depth_scale
    timings["depth"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return ShapePrior(labels, views, energies, weights, beta, timings)


def _grid_scale(
    model_rois: list, rois: list, active: list[int], settings: ShapePriorSettings
) -> float:
    """Render scale of the prior's grids (fraction of full resolution, at most 1): the
    longest side of the models' boxes (the active regions without any) over ``grid_px``."""
    # The scale follows the models' boxes: stray foreground far away widens the grid, not its
    # resolution.
    sized = [box for box in model_rois if box is not None] or [rois[c] for c in active]
    longest = max(max(x1 - x0, y1 - y0) for x0, y0, x1, y1 in sized)
    return min(1.0, settings.grid_px / longest)


def _foreground_fractions(
    active_cams: list[Camera],
    active: list[int],
    foregrounds: Sequence[np.ndarray],
    rois: list,
    scale: float,
) -> list[np.ndarray]:
    """Per active view, the fraction of every grid pixel (area average of the region of
    interest at ``scale``) that the foreground F_c covers: (H', W') float32 in [0, 1]."""
    fractions = []
    for cam, c in zip(active_cams, active, strict=True):
        x0, y0, x1, y1 = rois[c]
        crop = foregrounds[c][y0:y1, x0:x1].astype(np.float32)
        h, w = cam.pixel_grid(scale, rois[c]).shape[:2]
        fractions.append(cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA))
    return fractions


def _render_samples(
    job: _SampleRenders,
    samples: list[np.ndarray],
    n: int,
    n_active: int,
    settings: ShapePriorSettings,
    executor: Executor | None,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Render and score the n pose samples in every active view (eq. (19)-(20)), in one run
    or, when ray casting with a pool, in one contiguous run per worker. Returns (per view
    the label maps of the samples, the energies (n,) in grid pixels)."""
    # The rasteriser shares the samples between threads in-process (its kernel releases the
    # GIL): cheaper than sending them to the pool's processes. The ray caster uses the pool.
    pooled = executor is not None and settings.renderer == "raycast"
    chunks = _chunks(n, executor_size(executor) if pooled and executor is not None else 1)
    parts = [[v[a:b] for v in samples] for a, b in chunks]
    if not pooled or len(chunks) == 1:
        done = [job(p) for p in parts]
    else:
        job.nthreads = 1  # one process per core already
        assert executor is not None  # pooled
        done = list(executor.map(job, parts))
    maps = [np.concatenate([d[0][v] for d in done]) for v in range(n_active)]
    energies = np.concatenate([d[1] for d in done])
    return maps, energies


def executor_size(executor: Executor) -> int:
    """Workers of a process or thread pool (1 for an executor that does not say)."""
    return int(getattr(executor, "_max_workers", 1) or 1)


def _chunks(n: int, parts: int) -> list[tuple[int, int]]:
    """[start, stop) of ``parts`` contiguous, near-equal, non-empty slices of range(n)."""
    edges = np.linspace(0, n, min(max(parts, 1), n) + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


@dataclass(eq=False)
class _SampleRenders:
    """Renders a run of pose samples into every active view (the render loop of eq. (19)-(20));
    picklable, so that runs of samples go to worker processes (``compute_shape_prior``'s
    executor). Each sample is rendered and scored on its own, so the maps and energies do not
    depend on how the samples are split.

    previous: the persons' proxy RenderMeshes (faces, parts); cameras, rois, scale: the grid;
    fractions: per view (h, w) float32 foreground fraction of each grid cell.
    Calling it with per person (m, V'_k, 3) sample vertices returns (per view (m, h, w) int16
    label maps B_c, (m,) float64 energies sum_c sum_i d'_ci in grid pixels).
    """

    previous: list[RenderMesh]
    proxies: list[ProxyMesh]
    cameras: list[Camera]
    rois: list[tuple[int, int, int, int]]
    scale: float
    fractions: list[np.ndarray]
    part_offset: np.ndarray
    label_person_index: np.ndarray
    n_persons: int
    settings: ShapePriorSettings
    #: Open3D cast threads (0: all cores; 1 where pool workers already fill the cores).
    nthreads: int = 0

    def __call__(self, samples: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        with single_threaded_blas():
            return self._render(samples)

    def _render(self, samples: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        if self.settings.renderer == "raster":
            return self._rasterize(samples)
        return self._ray_cast(samples)

    def _energies(self, flat: np.ndarray, sizes: list[int]) -> np.ndarray:
        """Eq. (19)-(20) of every sample: (m,) float64 grid pixels of (m, N) labels."""
        view_of_cell = np.repeat(np.arange(len(sizes)), sizes)
        foreground = np.concatenate([f.ravel() for f in self.fractions])
        return np.array(
            [
                views_energy(
                    labels,
                    foreground,
                    view_of_cell,
                    len(sizes),
                    self.label_person_index,
                    self.n_persons,
                    self.settings.part_area_weighting,
                )
                for labels in flat
            ]
        )

    def _rasterize(self, samples: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        """The samples' label maps by z-buffer rasterisation (``worker.vision.render.raster``)."""
        grids = [
            RasterGrid.of(c, self.scale, r) for c, r in zip(self.cameras, self.rois, strict=True)
        ]
        offsets = np.cumsum([0] + [p.vertices.shape[0] for p in self.previous[:-1]])
        faces = np.concatenate([p.faces + o for p, o in zip(self.previous, offsets, strict=True)])
        face_person = np.concatenate(
            [np.full(p.n_faces, p.person_id, dtype=np.int64) for p in self.previous]
        )
        face_label = np.concatenate(
            [self.part_offset[p.person_id] + p.parts_or_zero() for p in self.previous]
        ).astype(np.int16)
        flat = rasterize_labels(
            self.cameras,
            grids,
            np.concatenate(samples, axis=1),
            faces,
            face_person,
            face_label,
            back_face_swap=self.settings.back_face_swap,
            threads=self.nthreads,
        )
        sizes = [g.shape[0] * g.shape[1] for g in grids]
        starts = np.cumsum([0] + sizes)
        maps = [
            flat[:, a:b].reshape((flat.shape[0],) + g.shape)
            for a, b, g in zip(starts[:-1], starts[1:], grids, strict=True)
        ]
        return maps, self._energies(flat, sizes)

    def _ray_cast(self, samples: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        """The samples' label maps by ray casting (``SceneRenderer``, a BVH per sample)."""
        settings = self.settings
        swap = settings.back_face_swap
        m = samples[0].shape[0]
        renderer = SceneRenderer(self.previous, nthreads=self.nthreads)
        grids = [
            renderer.ray_cache.get(cam, self.scale, roi)
            for cam, roi in zip(self.cameras, self.rois, strict=True)
        ]
        # All views' cells in one cast per sample (fewer, larger Open3D calls).
        rays = np.concatenate([g.rays for g in grids])
        sizes = [g.rays.shape[0] for g in grids]
        view_of_cell = np.repeat(np.arange(len(grids)), sizes)
        foreground = np.concatenate([f.ravel() for f in self.fractions])
        # Rays through no part box miss the sample; only rays through two persons' boxes
        # can change label by the Sec. 5.2.2 rule (ray_footprints.py): exact, and cheaper.
        met = PartBoxFootprints.of(
            self.cameras, [g.rays for g in grids], [g.shape for g in grids], self.proxies
        ).persons_met(samples)
        flat = np.empty((m, rays.shape[0]), dtype=np.int16)
        energies = np.zeros(m)
        person = np.zeros(rays.shape[0], dtype=np.uint8)
        part = np.full(rays.shape[0], -1, dtype=np.int16)
        back_person, back_part = (person.copy(), part.copy()) if swap else (None, None)
        for s in range(m):
            renderer.update_vertices([v[s] for v in samples])
            cast = np.flatnonzero(met[s])
            hits = renderer.trace_labels(rays[cast], back_faces=swap, back_rays=met[s, cast] >= 2)
            person[:] = 0
            person[cast] = hits.person
            part[:] = -1
            part[cast] = hits.part
            if swap:
                assert back_person is not None and back_part is not None  # made when swap
                assert hits.back_person is not None and hits.back_part is not None  # asked for
                back_person[:] = 0
                back_person[cast] = hits.back_person
                back_part[:] = -1
                back_part[cast] = hits.back_part
            flat[s] = ray_labels(person, part, back_person, back_part, self.part_offset, swap)
            energies[s] = views_energy(
                flat[s],
                foreground,
                view_of_cell,
                len(grids),
                self.label_person_index,
                self.n_persons,
                settings.part_area_weighting,
            )
        starts = np.cumsum([0] + sizes)
        maps = [
            flat[:, a:b].reshape((m,) + g.shape)
            for a, b, g in zip(starts[:-1], starts[1:], grids, strict=True)
        ]
        return maps, energies


def accumulate(maps: np.ndarray, weights: np.ndarray, n_labels: int) -> np.ndarray:
    """Eq. (22)-(23): sum_n w_n [B_i(Theta^n) = b] for every label b and grid pixel i.

    maps: (n, h, w) int16 label maps (-1 none). weights: (n,) float64.
    Returns (L, h, w) float32.
    """
    n, h, w = maps.shape
    flat = maps.reshape(n, -1).astype(np.int64)
    covered = flat >= 0
    index = flat * (h * w) + np.arange(h * w)[None]
    sums = np.bincount(
        index[covered],
        weights=np.broadcast_to(weights[:, None], flat.shape)[covered],
        minlength=n_labels * h * w,
    )
    return sums.reshape(n_labels, h, w).astype(np.float32)
