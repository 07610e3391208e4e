"""Size the parametric human template to a person found in the visual hull.

Height. A stature measured otherwise (``PersonCandidate.stature_m``: the learned landmarks)
is taken as it is. Else the top of the person's voxels, from a local re-carving of his column of space that
tolerates one view missing the foreground (``max_misses = 1``): background subtraction often
loses a head or a hand in one view (skin against a plate of similar hue), and the strict hull
of ``find_persons`` then has no head; the tolerant hull is fatter but its top is right. Only
voxels above the person's own floor footprint (his strict-hull columns, dilated by
``FOOTPRINT_DILATION_VOX``) count, so a neighbour's head does not, and only as far up as they
stack without a gap from the strict hull's top: on real footage the tolerant hull also holds
clutter above the person (plates shot at another time: moved cables and curtains whose cones
meet in all views but one), which made a 1.78 m person 2.08 m tall (real studio frame, six
cameras on one side). The stature is that top plus half a voxel; a person who stands bent
(leaning into a hug) measures shorter.

Girth. From the volume of the person's strict hull: the template's volume is
``REFERENCE_VOLUME_M3`` at girth 1 and 1.75 m (``BodyShape`` docstring) and scales about as
``girth^2 (H / 1.75)^3`` (head, hands and feet do not scale with girth: a small error), and the
visual hull is larger than the body by ``HULL_VOLUME_BIAS`` (the space between the limbs and
the trunk that no view sees empty), so ``girth = sqrt(V_hull / (bias V_ref (H/1.75)^3))``,
clipped to the template's range (the volume rather than trunk cross-sections, which an arm
next to the trunk widens: docs/notes/initialisation.md). A candidate found in widened masks
(``find_persons.consistent_hull``) has a hull larger than his body by the widening all round,
so its volume says nothing of his girth: he gets girth 1 (``BodyShape``'s average).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
from scipy import ndimage

from worker.vision.body.human_mesh import MAX_GIRTH, MAX_HEIGHT_M, MIN_GIRTH, MIN_HEIGHT_M
from worker.vision.body.human_template import BodyShape, human_template
from worker.vision.body.template import BodyTemplate
from worker.vision.cameras import Camera
from worker.vision.initialisation.find_persons import PersonCandidate
from worker.vision.initialisation.visual_hull import HULL_TOP_M, carve

#: Template volume at girth 1 and stature REFERENCE_HEIGHT_M (BodyShape docstring), m^3.
REFERENCE_VOLUME_M3 = 0.064
REFERENCE_HEIGHT_M = 1.75
#: Strict visual hull volume / body volume, dimensionless; depends on the number of cameras
#: (fewer views carve less). Measured values: docs/notes/initialisation.md.
HULL_VOLUME_BIAS = 1.12
#: Dilation of the person's floor footprint for the height carve, voxels; horizontal margin
#: of the local carving box around the footprint, metres.
FOOTPRINT_DILATION_VOX = 1
LOCAL_MARGIN_M = 0.15
#: Views allowed to miss the foreground in the height carve.
HEIGHT_MAX_MISSES = 1


class SizingError(ValueError):
    """The candidate has too few voxels to be measured."""


def _footprint(points: np.ndarray, origin_xy: np.ndarray, voxel_m: float):
    """Dilated floor footprint of ``points`` (M, 3): (grid (X, Y) bool, its corner index)."""
    cols = np.floor((points[:, :2] - origin_xy) / voxel_m).astype(np.int64)
    lo = cols.min(axis=0) - FOOTPRINT_DILATION_VOX - 1
    rel = cols - lo
    grid = np.zeros(rel.max(axis=0) + FOOTPRINT_DILATION_VOX + 2, dtype=bool)
    grid[tuple(rel.T)] = True
    grid = ndimage.binary_dilation(grid, iterations=FOOTPRINT_DILATION_VOX)
    return grid, lo


def measure_height(
    candidate: PersonCandidate,
    cameras: Iterable[Camera] | Mapping[str, Camera],
    masks: Mapping[str, np.ndarray],
) -> float:
    """Stature, metres (module docstring), clipped to the template's range."""
    v = candidate.voxel_m
    pts = candidate.points
    lo = np.append(pts[:, :2].min(axis=0) - LOCAL_MARGIN_M, 0.0)
    hi = np.append(pts[:, :2].max(axis=0) + LOCAL_MARGIN_M, HULL_TOP_M)
    hull = carve(cameras, masks, voxel_m=v, bounds=np.array([lo, hi]), max_misses=HEIGHT_MAX_MISSES)
    grid, corner = _footprint(pts, lo[:2], v)
    top = float(pts[:, 2].max())
    if len(hull.points):
        cols = np.floor((hull.points[:, :2] - lo[:2]) / v).astype(np.int64) - corner
        inside = np.all((cols >= 0) & (cols < grid.shape), axis=1)
        inside[inside] = grid[tuple(cols[inside].T)]
        if np.any(inside):
            top = _contiguous_top(top, hull.points[inside, 2], v)
    return float(np.clip(top + 0.5 * v, MIN_HEIGHT_M, MAX_HEIGHT_M))


def _contiguous_top(top: float, z: np.ndarray, voxel_m: float) -> float:
    """The highest of the voxel heights ``z`` (N,) m reached from ``top`` m upwards without an
    empty voxel layer (``top`` when none is higher)."""
    for level in np.unique(z[z > top]):
        if level - top > 1.5 * voxel_m:
            break
        top = float(level)
    return top


def measure_shape(
    candidate: PersonCandidate,
    cameras: Iterable[Camera] | Mapping[str, Camera],
    masks: Mapping[str, np.ndarray],
) -> BodyShape:
    """BodyShape (height and overall girth; part girths 1) of the candidate: the height his
    ``stature_m`` when given (clipped to the template's range), else ``measure_height``."""
    if len(candidate.points) < 10:
        raise SizingError(f"candidate has {len(candidate.points)} voxels: too few to size")
    if candidate.stature_m is not None:
        height = float(np.clip(candidate.stature_m, MIN_HEIGHT_M, MAX_HEIGHT_M))
    else:
        height = measure_height(candidate, cameras, masks)
    if candidate.repair is not None and candidate.repair.widened_px > 0:
        return BodyShape(height_m=height)  # girth 1: the widened hull's volume is no measure
    volume = len(candidate.points) * candidate.voxel_m**3
    expected = HULL_VOLUME_BIAS * REFERENCE_VOLUME_M3 * (height / REFERENCE_HEIGHT_M) ** 3
    girth = float(np.sqrt(volume / expected))
    return BodyShape(height_m=height, girth=float(np.clip(girth, MIN_GIRTH, MAX_GIRTH)))


def size_template(
    candidate: PersonCandidate,
    cameras: Iterable[Camera] | Mapping[str, Camera],
    masks: Mapping[str, np.ndarray],
    *,
    name: str = "person",
) -> tuple[BodyShape, BodyTemplate]:
    """The parametric human sized to ``candidate``: (its BodyShape, ``human_template(shape)``).

    cameras, masks: as given to ``find_persons`` (the same frame). name: template name.
    The template stands in the reference A-pose at the origin, facing +y, feet on z = 0.
    """
    shape = measure_shape(candidate, cameras, masks)
    template = human_template(shape, name=name)
    template.metadata["height_m"] = shape.height_m
    return shape, template


def template_of_height(height_m: float, *, name: str = "person") -> BodyTemplate:
    """The parametric human of stature ``height_m`` metres (clipped to the template's range)
    and average girth (1): for a person measured without a hull (the learned landmarks,
    ``landmark_persons.stature``). Stands as :func:`size_template`'s template."""
    shape = BodyShape(height_m=float(np.clip(height_m, MIN_HEIGHT_M, MAX_HEIGHT_M)))
    template = human_template(shape, name=name)
    template.metadata["height_m"] = shape.height_m
    return template
