"""Weighted triangulation of points seen in several calibrated views, robust to one bad view.

Pixels are the cameras' distorted pixels (``worker.vision.cameras``); they are undistorted to
normalised coordinates ``(x, y)`` first, so the linear system uses ``P = [R | t]`` and no
lens model. Direct linear transform (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed.,
Sec. 12.2), each view's two rows scaled by its weight ``w``::

    w (x P_3 - P_1) X = 0,   w (y P_3 - P_2) X = 0

with ``X`` homogeneous; the solution is the right singular vector of the smallest singular
value of the stacked (2V, 4) system. A view with weight 0 (not seen, or a pixel the lens model
cannot invert) takes no part. Reprojection errors are in pixels, through the full camera
model (``Camera.project``).

Robustness (``triangulate_robust``): a point seen by 3 views or more whose worst view misses
its reprojection by more than that view's ``outlier_px`` is triangulated again without that
view (once: one bad view per point is what BlazePose gives, e.g. a limb taken from another
person or a left/right swap of a single limb).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.vision.cameras import Camera


class TriangulationError(ValueError):
    """Arrays of the wrong shape for the cameras given."""


@dataclass(frozen=True)
class Triangulation:
    """Points triangulated from V views.

    points: (N, 3) float64, world metres (NaN where fewer than 2 views took part).
    errors: (V, N) float64, reprojection error in each view, px (NaN where the view did not
        see the point or the point is behind that camera).
    used: (V, N) bool, the views each point was triangulated from.
    """

    points: np.ndarray
    errors: np.ndarray
    used: np.ndarray

    def median_error(self) -> np.ndarray:
        """(N,) float64 px: each point's median error over the views that took part."""
        masked = np.where(self.used, self.errors, np.nan)
        out = np.full(masked.shape[1], np.nan)
        ok = self.used.any(axis=0)
        out[ok] = np.nanmedian(masked[:, ok], axis=0)
        return out


def _checked(cameras: Sequence[Camera], pixels: np.ndarray, weights: np.ndarray):
    px = np.asarray(pixels, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    v = len(cameras)
    if px.ndim != 3 or px.shape[0] != v or px.shape[2] != 2:
        raise TriangulationError(f"pixels: expected ({v}, N, 2), got {px.shape}")
    if w.shape != px.shape[:2]:
        raise TriangulationError(f"weights: expected {px.shape[:2]}, got {w.shape}")
    return px, w


def normalised(cameras: Sequence[Camera], pixels: np.ndarray) -> np.ndarray:
    """(V, N, 2) distorted px -> (V, N, 2) undistorted normalised coordinates (NaN where the
    lens model has no inverse or the pixel is NaN)."""
    out = np.full(pixels.shape, np.nan)
    for k, cam in enumerate(cameras):
        ok = np.all(np.isfinite(pixels[k]), axis=1)
        if np.any(ok):
            out[k, ok] = cam.pixels_to_normalized(pixels[k, ok], strict=False)
    return out


def dlt(cameras: Sequence[Camera], xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted DLT (module docstring) of N points from normalised coordinates.

    xy: (V, N, 2) undistorted normalised coordinates; weights: (V, N) >= 0 (NaN coordinates
    count as weight 0). Returns (N, 3) float64 world metres, NaN where fewer than 2 views have
    a positive weight.
    """
    w = np.where(np.all(np.isfinite(xy), axis=2), weights, 0.0)
    xy = np.nan_to_num(xy)
    poses = np.stack([np.hstack([c.R, c.t[:, None]]) for c in cameras])  # (V, 3, 4)
    rows_x = xy[..., 0:1] * poses[:, None, 2] - poses[:, None, 0]  # (V, N, 4)
    rows_y = xy[..., 1:2] * poses[:, None, 2] - poses[:, None, 1]
    a = np.concatenate([rows_x * w[..., None], rows_y * w[..., None]], axis=0)  # (2V, N, 4)
    a = np.transpose(a, (1, 0, 2))  # (N, 2V, 4)
    _, _, vt = np.linalg.svd(a)
    h = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        points = h[:, :3] / h[:, 3:4]
    points[(w > 0).sum(axis=0) < 2] = np.nan
    return points


def reprojection_errors(cameras: Sequence[Camera], points: np.ndarray, pixels: np.ndarray):
    """(V, N) float64 px: distance of each point (N, 3) m projected into each view to its
    pixel (V, N, 2); NaN for NaN points or pixels and points behind a camera."""
    out = np.full(pixels.shape[:2], np.nan)
    ok = np.all(np.isfinite(points), axis=1)
    if not np.any(ok):
        return out
    for k, cam in enumerate(cameras):
        uv, depth = cam.project_with_depth(points[ok])
        err = np.linalg.norm(uv - pixels[k, ok], axis=1)
        err[depth <= 0] = np.nan
        out[k, ok] = err
    return out


def triangulate(
    cameras: Sequence[Camera], pixels: np.ndarray, weights: np.ndarray
) -> Triangulation:
    """Weighted DLT of N points seen in V views (module docstring).

    cameras: the V views. pixels: (V, N, 2) px (NaN: not seen). weights: (V, N) >= 0, e.g.
    the landmarks' visibility.
    """
    px, w = _checked(cameras, pixels, weights)
    xy = normalised(cameras, px)
    points = dlt(cameras, xy, w)
    used = (w > 0) & np.all(np.isfinite(xy), axis=2) & np.all(np.isfinite(points), axis=1)
    return Triangulation(points, reprojection_errors(cameras, points, px), used)


def triangulate_robust(
    cameras: Sequence[Camera],
    pixels: np.ndarray,
    weights: np.ndarray,
    outlier_px: np.ndarray | float,
) -> Triangulation:
    """:func:`triangulate`, then each point seen by >= 3 views whose worst view's error
    exceeds ``outlier_px`` (scalar or (V,) px, per view) again without that view."""
    px, w = _checked(cameras, pixels, weights)
    xy = normalised(cameras, px)
    first = dlt(cameras, xy, w)
    used = (w > 0) & np.all(np.isfinite(xy), axis=2) & np.all(np.isfinite(first), axis=1)
    errors = reprojection_errors(cameras, first, px)
    limit = np.broadcast_to(np.asarray(outlier_px, dtype=np.float64).reshape(-1, 1), w.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        excess = np.where(used, np.nan_to_num(errors, nan=np.inf) / limit, -np.inf)
    excess = np.nan_to_num(excess, nan=0.0)  # inf / inf: a view without a limit
    worst = np.argmax(excess, axis=0)
    n = np.arange(w.shape[1])
    redo = (used.sum(axis=0) >= 3) & (excess[worst, n] > 1.0)
    if not np.any(redo):
        return Triangulation(first, errors, used)
    w2 = w.copy()
    w2[worst[redo], n[redo]] = 0.0
    points = first.copy()
    points[redo] = dlt(cameras, xy[:, redo], w2[:, redo])
    used = used.copy()
    used[worst[redo], n[redo]] = False
    return Triangulation(points, reprojection_errors(cameras, points, px), used)
