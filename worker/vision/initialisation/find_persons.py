"""Split the visual hull into persons by clustering on the ground plane.

1. Carve the visual hull of the foreground masks (``visual_hull.carve``) and drop its
   26-connected components smaller than ``MIN_COMPONENT_M3`` (ghost volumes where silhouettes
   of different persons intersect in space, mask noise).
2. Project the voxels of the trunk band (heights ``TRUNK_BAND_M``: hips to chest of
   1.4-2.1 m persons, below the shoulders, where two hugging persons still have two separate
   trunks) onto the floor, one sample per voxel column weighted by its voxel count, and keep
   the "core" columns filled over at least ``CORE_FRACTION`` of the band: trunks are, arms
   (thin, slanted in an A-pose or swinging) are not.
3. K persons: k-means (scikit-learn, k-means++ with ``KMEANS_INIT`` restarts, fixed seed) on
   those floor points. With K unknown, K is the smallest count (1..``MAX_PERSONS``) whose
   k-means clusters all fit one person: every cluster's radius (the ``RADIUS_QUANTILE``
   quantile of its core columns' distances to the centre) is at most ``MAX_TRUNK_RADIUS_M``.
   Core columns in floor groups (8-connected) smaller than ``MIN_TRUNK_AREA_M2`` are left out
   first: no trunk is that thin, and on real footage such specks are ghosts, where the cones of
   unrelated background changes happen to meet in every view. The number of separate floor
   blobs is no lower bound: hanging hands are blobs.
4. A person's centre is his k-means centre (the weighted mean of his core columns: the
   trunk axis, close to the pelvis); every hull voxel within ``MAX_REACH_M`` of a centre on
   the floor goes to the nearest one, and of those a person keeps the 26-connected hull
   components that hold his trunk (band voxels within ``MAX_TRUNK_RADIUS_M`` of his centre):
   ghosts far away and clutter on the floor beside him (an object that was not in the plate)
   are no part of his height or volume. A person's height is the top of his voxels.

Candidates are sorted by centre x, then y (world metres), so the order is stable for a scene
and does not depend on the clustering's random start.

Masks that do not agree (``consistent_hull``). The strict hull needs every view's foreground
to cover the person, through a calibration that projects him to the same pixels; on real
footage holes in a silhouette and calibration or sync error shave the cones. When the strict
hull holds no trunk (no floor group of core columns of ``MIN_TRUNK_AREA_M2``), the masks'
enclosed holes are filled (scipy ``binary_fill_holes``; what a filled hole adds in one view the
other views carve away) and, if that is not enough, the masks are widened by
``MASK_TOLERANCE_STEPS`` of the image diagonal, the first step whose hull holds a trunk
winning. A hull that holds a trunk as given is used unchanged. Measurements:
docs/notes/initialisation.md.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from sklearn.cluster import KMeans

from worker.vision.cameras import Camera
from worker.vision.initialisation.visual_hull import DEFAULT_VOXEL_M, VisualHull, carve

#: Most persons the estimate considers (``count=None``).
MAX_PERSONS = 4
#: Hull components smaller than this are dropped, cubic metres (a person is ~0.06 m^3).
MIN_COMPONENT_M3 = 0.004
#: Height band (floor = 0) whose voxels are clustered, metres.
TRUNK_BAND_M = (0.75, 1.30)
#: A column is "core" (trunk) when it holds voxels over this fraction of the band height.
CORE_FRACTION = 0.7
#: A cluster fits one person when this quantile of its floor distances is <= the radius, m.
RADIUS_QUANTILE = 0.9
MAX_TRUNK_RADIUS_M = 0.19
#: Floor groups of core columns smaller than this are no trunk (step 3), square metres (a
#: child's trunk: ~0.02 m^2; the hull is larger than the body).
MIN_TRUNK_AREA_M2 = 0.01
#: A person's voxels lie within this floor distance of his trunk axis, metres (A-pose hands:
#: 0.72 m; arms stretched out sideways: ~0.9 m).
MAX_REACH_M = 1.0
#: k-means restarts (k-means++ seeding) and its fixed random state.
KMEANS_INIT = 8
KMEANS_SEED = 0
#: Widenings of the masks tried in turn when the hull holds no trunk, as fractions of each
#: image's diagonal (module docstring, ``consistent_hull``); 0 is the masks with their holes filled.
MASK_TOLERANCE_STEPS = (0.0, 0.002, 0.003, 0.004, 0.006, 0.008)


class FindPersonsError(ValueError):
    """No person in the hull, or a bad requested count."""


@dataclass
class PersonCandidate:
    """One person found in the visual hull.

    centre_xy: (2,) float64, floor position of the trunk axis, metres.
    height_m: top of the person's hull voxels above the floor, metres.
    points: (M, 3) float64, the person's hull voxel centres, world metres.
    voxel_m: voxel edge of ``points``, metres.
    repair: how the masks were made to agree for the hull (``MaskRepair``); None when the
        strict hull of the masks as given was used.
    stature_m: the stature measured otherwise (the learned landmarks, ``landmark_persons``),
        which sizing takes instead of the hull's top; None: the hull's.
    """

    centre_xy: np.ndarray
    height_m: float
    points: np.ndarray
    voxel_m: float = DEFAULT_VOXEL_M
    repair: MaskRepair | None = None
    stature_m: float | None = None


@dataclass(frozen=True)
class MaskRepair:
    """What ``consistent_hull`` did to the masks: holes filled, then widened by
    ``widened_px`` pixels (the largest over the views; 0: not widened), ``fraction`` of each
    image's diagonal."""

    fraction: float
    widened_px: int

    def describe(self) -> str:
        if self.widened_px == 0:
            return "the masks' enclosed holes were filled"
        return (
            f"the masks' enclosed holes were filled and the masks widened by up to "
            f"{self.widened_px} px ({100 * self.fraction:.1f} % of the image diagonal)"
        )


def drop_small_components(hull: VisualHull, min_volume_m3: float = MIN_COMPONENT_M3) -> VisualHull:
    """The hull without its 26-connected components smaller than ``min_volume_m3``."""
    if len(hull.points) == 0:
        return hull
    idx = hull.indices - hull.indices.min(axis=0)
    grid = np.zeros(idx.max(axis=0) + 1, dtype=bool)
    grid[tuple(idx.T)] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    lab = labels[tuple(idx.T)]
    sizes = np.bincount(lab, minlength=n + 1) * hull.voxel_m**3
    keep = sizes[lab] >= min_volume_m3
    return VisualHull(
        points=hull.points[keep],
        voxel_m=hull.voxel_m,
        origin=hull.origin,
        indices=hull.indices[keep],
        bounds=hull.bounds,
    )


def _in_large_groups(cols: np.ndarray, selected: np.ndarray, min_columns: float) -> np.ndarray:
    """(C,) bool: the ``selected`` columns (of ``cols`` (C, 2) int floor indices) that lie in an
    8-connected floor group of selected columns with at least ``min_columns`` members."""
    if not np.any(selected):
        return selected
    lo = cols[selected].min(axis=0)
    rel = cols - lo
    inside = selected & np.all(rel >= 0, axis=1)
    grid = np.zeros(rel[inside].max(axis=0) + 1, dtype=bool)
    grid[tuple(rel[inside].T)] = True
    labels, _ = ndimage.label(grid, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel())
    out = np.zeros(len(cols), dtype=bool)
    out[inside] = sizes[labels[tuple(rel[inside].T)]] >= min_columns
    return out


def _component_labels(hull: VisualHull) -> np.ndarray:
    """(N,) int: the 26-connected component of every hull voxel (1..n)."""
    idx = hull.indices - hull.indices.min(axis=0)
    grid = np.zeros(idx.max(axis=0) + 1, dtype=bool)
    grid[tuple(idx.T)] = True
    labels, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    return labels[tuple(idx.T)]


def _person_voxels(
    hull: VisualHull, d: np.ndarray, owner: np.ndarray, labels: np.ndarray, j: int
) -> np.ndarray:
    """(N,) bool: the voxels of person ``j`` (step 4): nearest to his centre and within
    MAX_REACH_M, in the components that hold his trunk. d: (N, K) floor distances to the
    centres, metres; owner: (N,) nearest centre; labels: (N,) components."""
    mine = (owner == j) & (d[:, j] <= MAX_REACH_M)
    z = hull.points[:, 2]
    trunk = mine & (z >= TRUNK_BAND_M[0]) & (z <= TRUNK_BAND_M[1])
    trunk &= d[:, j] <= MAX_TRUNK_RADIUS_M
    if not np.any(trunk):
        return mine
    return mine & np.isin(labels, np.unique(labels[trunk]))


def _band_column_counts(hull: VisualHull):
    """The hull's voxel columns in the trunk band: floor indices (C, 2) int, voxel counts (C,),
    which are core (C,) bool and which are trunk columns (C,) bool (core, in a floor group of
    MIN_TRUNK_AREA_M2)."""
    z = hull.points[:, 2]
    band = (z >= TRUNK_BAND_M[0]) & (z <= TRUNK_BAND_M[1])
    if not np.any(band):
        none = np.zeros(0, bool)
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64), none, none
    cols, counts = np.unique(hull.indices[band, :2], axis=0, return_counts=True)
    core = counts >= CORE_FRACTION * (TRUNK_BAND_M[1] - TRUNK_BAND_M[0]) / hull.voxel_m
    trunk = core & _in_large_groups(cols, core, MIN_TRUNK_AREA_M2 / hull.voxel_m**2)
    return cols, counts, core, trunk


def _band_columns(hull: VisualHull) -> tuple[np.ndarray, np.ndarray]:
    """Floor points (C, 2) m of the trunk columns in the trunk band (its core columns when no
    group is large enough, all its columns when none is core) and their voxel counts (C,)."""
    cols, counts, core, trunk = _band_column_counts(hull)
    if len(cols) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    core = trunk if np.any(trunk) else core
    if np.any(core):
        cols, counts = cols[core], counts[core]
    xy = hull.origin[:2] + (cols + 0.5) * hull.voxel_m
    return xy, counts.astype(np.float64)


def holds_trunk(hull: VisualHull) -> bool:
    """Whether the hull has a floor group of core trunk-band columns of at least
    ``MIN_TRUNK_AREA_M2`` (step 3 of the module docstring)."""
    return len(hull.points) > 0 and bool(np.any(_band_column_counts(hull)[3]))


def repaired_masks(
    masks: Mapping[str, np.ndarray], fraction: float
) -> tuple[dict[str, np.ndarray], int]:
    """The masks with their enclosed holes filled, then dilated by a disc of radius
    ``round(fraction * diagonal)`` pixels (each mask's own diagonal). Returns (camera name ->
    (H, W) bool, the largest radius used, px)."""
    return _widened(_filled(masks), fraction)


def _filled(masks: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {n: ndimage.binary_fill_holes(np.asarray(m, dtype=bool)) for n, m in masks.items()}


def _widened(masks: Mapping[str, np.ndarray], fraction: float) -> tuple[dict[str, np.ndarray], int]:
    out, widest = {}, 0
    for name, m in masks.items():
        radius = int(round(fraction * float(np.hypot(*m.shape))))
        if radius > 0:
            disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
            m = cv2.dilate(m.astype(np.uint8), disc) > 0
        out[name] = m
        widest = max(widest, radius)
    return out, widest


def consistent_hull(
    cameras: Iterable[Camera] | Mapping[str, Camera],
    masks: Mapping[str, np.ndarray],
    **carve_args,
) -> tuple[VisualHull, MaskRepair | None]:
    """The cleaned hull of the masks, repaired when it holds no trunk (module docstring).

    carve_args: passed to ``visual_hull.carve``. Returns (hull, the repair used or None). When
    no repair gives a trunk the strict hull is returned, with None. Raises FindPersonsError
    when that hull is empty.
    """
    strict = drop_small_components(carve(cameras, masks, **carve_args))
    if holds_trunk(strict):
        return strict, None
    filled = _filled(masks)  # once: every widening step starts from the same filled masks
    for fraction in MASK_TOLERANCE_STEPS:
        repaired, widened = _widened(filled, fraction)
        hull = drop_small_components(carve(cameras, repaired, **carve_args))
        if holds_trunk(hull):
            return hull, MaskRepair(fraction=fraction, widened_px=widened)
    if len(strict.points) == 0:
        raise FindPersonsError("the visual hull is empty: no person found in the masks")
    return strict, None


def _kmeans(xy: np.ndarray, weights: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k-means centres (k, 2) and labels (C,) of weighted floor points."""
    model = KMeans(n_clusters=k, n_init=KMEANS_INIT, random_state=KMEANS_SEED)
    labels = model.fit_predict(xy, sample_weight=weights)
    return model.cluster_centers_, labels


def _fits_persons(xy: np.ndarray, centres: np.ndarray, labels: np.ndarray) -> bool:
    for j in range(len(centres)):
        d = np.linalg.norm(xy[labels == j] - centres[j], axis=1)
        if d.size == 0 or np.quantile(d, RADIUS_QUANTILE) > MAX_TRUNK_RADIUS_M:
            return False
    return True


def estimate_count(xy: np.ndarray, weights: np.ndarray) -> int:
    """Number of persons (1..MAX_PERSONS) on the trunk-band floor points (module docstring)."""
    most = min(MAX_PERSONS, len(xy))
    for k in range(1, most + 1):
        centres, labels = _kmeans(xy, weights, k)
        if _fits_persons(xy, centres, labels):
            return k
    return most


def split_hull(
    hull: VisualHull, count: int | None = None, repair: MaskRepair | None = None
) -> list[PersonCandidate]:
    """Persons in a (cleaned) hull: steps 2-4 of the module docstring. repair: how the hull's
    masks were repaired, copied to the candidates."""
    xy, weights = _band_columns(hull)
    if len(xy) == 0:
        raise FindPersonsError(
            f"no foreground voxel between {TRUNK_BAND_M[0]} and {TRUNK_BAND_M[1]} m above the "
            "floor: no person found (check the masks and that the calibration's floor is z = 0)"
        )
    if count is None:
        count = estimate_count(xy, weights)
    elif not 1 <= int(count) <= len(xy):
        raise FindPersonsError(f"count: expected 1..{len(xy)} (trunk voxel columns), got {count}")
    centres, _ = _kmeans(xy, weights, int(count))
    d = np.linalg.norm(hull.points[:, None, :2] - centres[None, :, :], axis=2)
    owner = np.argmin(d, axis=1)
    labels = _component_labels(hull)
    persons = []
    for j in range(len(centres)):
        pts = hull.points[_person_voxels(hull, d, owner, labels, j)]
        persons.append(
            PersonCandidate(
                centre_xy=np.asarray(centres[j], dtype=np.float64),
                height_m=float(pts[:, 2].max() + 0.5 * hull.voxel_m),
                points=pts,
                voxel_m=hull.voxel_m,
                repair=repair,
            )
        )
    persons.sort(key=lambda p: (float(p.centre_xy[0]), float(p.centre_xy[1])))
    return persons


def persons_at(
    hull: VisualHull, centres_xy: np.ndarray, repair: MaskRepair | None = None
) -> list[PersonCandidate]:
    """The hull's voxels of persons whose trunk axes are known (``centres_xy`` (K, 2) metres,
    e.g. from the learned landmarks): step 4 of the module docstring with these centres, in
    their order. A person may get no voxel (empty ``points``)."""
    centres = np.asarray(centres_xy, dtype=np.float64).reshape(-1, 2)
    if len(hull.points) == 0:
        return [
            PersonCandidate(c.copy(), 0.0, np.zeros((0, 3)), hull.voxel_m, repair) for c in centres
        ]
    d = np.linalg.norm(hull.points[:, None, :2] - centres[None, :, :], axis=2)
    owner = np.argmin(d, axis=1)
    labels = _component_labels(hull)
    out = []
    for j, centre in enumerate(centres):
        pts = hull.points[_person_voxels(hull, d, owner, labels, j)]
        top = float(pts[:, 2].max() + 0.5 * hull.voxel_m) if len(pts) else 0.0
        out.append(PersonCandidate(centre.copy(), top, pts, hull.voxel_m, repair))
    return out


def find_persons(
    cameras: Iterable[Camera] | Mapping[str, Camera],
    masks: Mapping[str, np.ndarray],
    *,
    count: int | None = None,
    voxel_m: float = DEFAULT_VOXEL_M,
    bounds: np.ndarray | None = None,
    max_misses: int = 0,
) -> list[PersonCandidate]:
    """Persons standing in the scene, from the foreground masks of one frame.

    cameras: Calibration, Camera sequence or name -> Camera (z up, floor z = 0, metres).
    masks: camera name -> (H, W) bool foreground.
    count: the number of persons when known; None estimates it (1..MAX_PERSONS).
    voxel_m, bounds, max_misses: passed to ``visual_hull.carve``.
    Returns the candidates sorted by centre x, then y; the masks are repaired first when their
    strict hull holds no trunk (``consistent_hull``). Raises FindPersonsError when the hull
    holds no person.
    """
    hull, repair = consistent_hull(
        cameras, masks, voxel_m=voxel_m, bounds=bounds, max_misses=max_misses
    )
    return split_hull(hull, count, repair)
