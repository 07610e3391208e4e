"""Coarse visual hull of the foreground by voxel carving through the calibration.

A voxel (cube of edge ``voxel_m``, world frame, metres, z up, floor z = 0) belongs to the
hull when its centre projects onto the foreground mask in every view that sees it, with at
most ``max_misses`` views disagreeing; a view sees the voxel when the centre lies in front of
the camera and projects inside the image. A voxel seen by fewer than ``min_views`` views is
dropped. This is the silhouette-consistency definition of the visual hull (Laurentini, "The
visual hull concept for silhouette-based image understanding", TPAMI 1994); ``max_misses = 1``
tolerates one view with a broken mask on real footage.

Carving is coarse-to-fine: the box is first cut into cubes ``2^L`` times larger, a cube is
kept when the disc its bounding sphere projects to reaches the foreground (a lookup in the
distance transform of the background, OpenCV), so no part of the hull is lost; kept cubes are
split into 8 and the test repeated down to ``voxel_m``, where the centre pixel decides. All
projections are vectorised numpy in chunks of ``CHUNK_POINTS`` voxels through
``Camera.project_with_depth`` (lens distortion included).

When no bounds are given the box spans the floor area seen by every camera (a floor grid of
``FLOOR_STEP_M`` projected into all views) and heights 0 .. ``HULL_TOP_M``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from worker.vision.cameras import Camera

#: Default voxel edge, metres.
DEFAULT_VOXEL_M = 0.02
#: Top of the carving box when no bounds are given, metres above the floor.
HULL_TOP_M = 2.3
#: Edge of the coarsest carving cubes is at most this, metres (coarse-to-fine levels).
COARSEST_VOXEL_M = 0.16
#: Floor grid step and half extent around the cameras used to find the common field of view, m.
FLOOR_STEP_M = 0.05
FLOOR_MARGIN_M = 6.0
#: Voxels projected per numpy chunk (memory: ~100 bytes each per camera).
CHUNK_POINTS = 400_000
#: Views that must see a voxel for it to count; views allowed to miss the foreground.
DEFAULT_MIN_VIEWS = 2
DEFAULT_MAX_MISSES = 0
#: Safety margin added to a coarse cube's projected radius, pixels.
RADIUS_MARGIN_PX = 1.0


class VisualHullError(ValueError):
    """Cameras and masks do not fit together, or the box is empty."""


@dataclass(frozen=True)
class VisualHull:
    """Voxels of the visual hull.

    points: (N, 3) float64, voxel centres, world metres.
    voxel_m: voxel edge, metres.
    origin: (3,) float64, world position of the corner of voxel index (0, 0, 0), metres;
        ``points = origin + (indices + 0.5) * voxel_m``.
    indices: (N, 3) int64, integer voxel coordinates (for connected components).
    bounds: (2, 3) float64, the carved box (min corner, max corner), metres.
    """

    points: np.ndarray
    voxel_m: float
    origin: np.ndarray
    indices: np.ndarray
    bounds: np.ndarray

    @property
    def volume_m3(self) -> float:
        """Hull volume, cubic metres."""
        return float(len(self.points)) * self.voxel_m**3


def as_camera_list(cameras: Iterable[Camera] | Mapping[str, Camera]) -> list[Camera]:
    """Cameras from a Calibration, a sequence of Camera or a name -> Camera mapping."""
    if isinstance(cameras, Mapping):
        cams = list(cameras.values())
    else:
        cams = list(cameras)
    for cam in cams:
        if not isinstance(cam, Camera):
            raise VisualHullError(f"cameras: expected Camera objects, got {type(cam).__name__}")
    return cams


def _paired(cameras, masks: Mapping[str, np.ndarray]) -> list[tuple[Camera, np.ndarray]]:
    cams = as_camera_list(cameras)
    pairs = []
    for cam in cams:
        if cam.name not in masks:
            continue
        mask = np.asarray(masks[cam.name], dtype=bool)
        if mask.shape != (cam.height, cam.width):
            raise VisualHullError(
                f"mask of camera {cam.name} is {mask.shape[1]} x {mask.shape[0]} (W x H) but the "
                f"calibration says {cam.width} x {cam.height}"
            )
        pairs.append((cam, mask))
    if len(pairs) < DEFAULT_MIN_VIEWS:
        raise VisualHullError(
            f"need masks of at least {DEFAULT_MIN_VIEWS} calibrated cameras, got {len(pairs)} "
            f"(masks for {sorted(masks)}, cameras {[c.name for c in cams]})"
        )
    return pairs


def _pixels_in_view(
    cam: Camera, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rounded pixel (u, v) (N,) int, depth (N,) metres, and whether the view sees each point."""
    pixels, depth = cam.project_with_depth(points)
    with np.errstate(invalid="ignore"):
        u = np.rint(pixels[:, 0])
        v = np.rint(pixels[:, 1])
        seen = (depth > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    u = np.where(seen, u, 0).astype(np.int64)
    v = np.where(seen, v, 0).astype(np.int64)
    return u, v, depth, seen


def floor_bounds(
    cameras: Iterable[Camera] | Mapping[str, Camera],
    *,
    top_m: float = HULL_TOP_M,
    step_m: float = FLOOR_STEP_M,
    min_views: int | None = None,
) -> np.ndarray:
    """Box over the floor area (z = 0) seen by ``min_views`` cameras (all by default).

    Returns (2, 3) float64 (min corner, max corner), metres; z from 0 to ``top_m``.
    Raises VisualHullError when no floor point is seen by that many cameras.
    """
    cams = as_camera_list(cameras)
    need = len(cams) if min_views is None else int(min_views)
    centres = np.array([c.center for c in cams])
    lo = centres[:, :2].min(axis=0) - FLOOR_MARGIN_M
    hi = centres[:, :2].max(axis=0) + FLOOR_MARGIN_M
    xs = np.arange(lo[0], hi[0] + step_m, step_m)
    ys = np.arange(lo[1], hi[1] + step_m, step_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    floor = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    count = np.zeros(len(floor), dtype=np.int32)
    for cam in cams:
        count += _pixels_in_view(cam, floor)[3]
    seen = floor[count >= need]
    if len(seen) == 0:
        raise VisualHullError(
            f"no floor point (z = 0) is seen by {need} of the {len(cams)} cameras: "
            "give bounds explicitly"
        )
    return np.array(
        [
            [seen[:, 0].min() - step_m, seen[:, 1].min() - step_m, 0.0],
            [seen[:, 0].max() + step_m, seen[:, 1].max() + step_m, float(top_m)],
        ]
    )


def _test_voxels(
    centres: np.ndarray,
    half_diagonal_m: float,
    views: list[tuple[Camera, np.ndarray, np.ndarray | None]],
    min_views: int,
    max_misses: int,
) -> np.ndarray:
    """Keep flags (N,) bool of cubes with the given centres (N, 3) and bounding-sphere radius.

    views: (camera, mask, distance transform of ~mask or None at the finest level).
    """
    keep = np.zeros(len(centres), dtype=bool)
    for start in range(0, len(centres), CHUNK_POINTS):
        chunk = centres[start : start + CHUNK_POINTS]
        seen_count = np.zeros(len(chunk), dtype=np.int32)
        misses = np.zeros(len(chunk), dtype=np.int32)
        for cam, mask, dist in views:
            u, v, depth, seen = _pixels_in_view(cam, chunk)
            if dist is None:
                hit = mask[v, u]
            else:
                focal = max(cam.K[0, 0], cam.K[1, 1])
                with np.errstate(divide="ignore", invalid="ignore"):
                    radius = focal * half_diagonal_m / np.maximum(depth - half_diagonal_m, 1e-3)
                hit = dist[v, u] <= radius + RADIUS_MARGIN_PX
            seen_count += seen
            misses += seen & ~hit
        keep[start : start + len(chunk)] = (seen_count >= min_views) & (misses <= max_misses)
    return keep


def carve(
    cameras: Iterable[Camera] | Mapping[str, Camera],
    masks: Mapping[str, np.ndarray],
    *,
    voxel_m: float = DEFAULT_VOXEL_M,
    bounds: np.ndarray | None = None,
    min_views: int = DEFAULT_MIN_VIEWS,
    max_misses: int = DEFAULT_MAX_MISSES,
) -> VisualHull:
    """Visual hull of the masks (module docstring).

    cameras: a Calibration, Camera sequence or name -> Camera; only cameras with a mask count.
    masks: camera name -> (H, W) bool foreground, the calibrated size.
    voxel_m: final voxel edge, metres (> 0).
    bounds: (2, 3) box (min corner, max corner), metres; default ``floor_bounds(cameras)``.
    min_views, max_misses: voxel test (module docstring).
    Returns the VisualHull (possibly with no points). Raises VisualHullError on bad input.
    """
    if not voxel_m > 0:
        raise VisualHullError(f"voxel_m: expected > 0, got {voxel_m}")
    pairs = _paired(cameras, masks)
    box = floor_bounds([c for c, _ in pairs]) if bounds is None else np.asarray(bounds, float)
    if box.shape != (2, 3) or not np.all(box[1] > box[0]):
        raise VisualHullError(f"bounds: expected (2, 3) min/max corners with max > min, got {box}")
    levels = max(0, int(np.floor(np.log2(COARSEST_VOXEL_M / voxel_m))))
    coarse = voxel_m * 2**levels
    shape = np.ceil((box[1] - box[0]) / coarse).astype(np.int64)
    grid = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1).reshape(
        -1, 3
    )
    distances = [
        cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        for _, m in pairs
    ]
    children = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T
    step = coarse
    for level in range(levels, -1, -1):
        centres = box[0] + (grid + 0.5) * step
        finest = level == 0
        views = [
            (cam, mask, None if finest else dist)
            for (cam, mask), dist in zip(pairs, distances, strict=True)
        ]
        keep = _test_voxels(centres, 0.5 * np.sqrt(3.0) * step, views, min_views, max_misses)
        grid = grid[keep]
        if finest:
            points = centres[keep]
            break
        grid = (2 * grid[:, None, :] + children[None, :, :]).reshape(-1, 3)
        step /= 2.0
    return VisualHull(
        points=points, voxel_m=float(voxel_m), origin=box[0].copy(), indices=grid, bounds=box
    )
