"""Camera rays of a (reduced / region-of-interest) pixel grid, cached per camera and grid.

Cameras do not move between frames, while the renderer draws the same views hundreds of times
per frame (pose samples of the shape prior, paper Sec. 5.2.1), so the rays of each grid are
computed once (``Camera.pixel_rays``: exact undistortion) and kept in a small LRU cache.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from worker.vision.cameras import Camera

RAY_CACHE_MAX_BYTES = 512 * 2**20
"""Default bound on the memory held by a RayCache, bytes (one 1000 x 1000 grid is ~32 MB)."""


@dataclass(frozen=True, eq=False)
class GridRays:
    """The rays of one camera's pixel grid, in the layout Open3D's ``cast_rays`` takes.

    rays: (H*W, 6) float32, rows (ox, oy, oz, dx, dy, dz): the optical centre (metres, world)
        and the unit direction (world) of each grid pixel, row-major over the grid.
    depth_factor: (H*W,) float64, ``dot(direction, optical_axis)``; depth along the optical
        axis (metres) is ``t_hit * depth_factor``.
    shape: (H, W) of the grid.
    scale, roi: the grid (see ``Camera.pixel_grid``); roi resolved to (x0, y0, x1, y1).
    """

    rays: np.ndarray
    depth_factor: np.ndarray
    shape: tuple[int, int]
    scale: float
    roi: tuple[int, int, int, int]

    @property
    def nbytes(self) -> int:
        """Memory held, bytes."""
        return int(self.rays.nbytes + self.depth_factor.nbytes)


def resolve_roi(camera: Camera, roi: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) full-resolution half-open pixel box; the whole image for None."""
    if roi is None:
        return (0, 0, int(camera.width), int(camera.height))
    return tuple(int(v) for v in roi)  # type: ignore[return-value]


def grid_rays(
    camera: Camera, scale: float = 1.0, roi: tuple[int, int, int, int] | None = None
) -> GridRays:
    """Compute the rays of ``camera``'s pixel grid at ``scale`` inside ``roi`` (no cache).

    camera: a worker.vision.cameras.Camera (distortion is undone exactly by ``pixel_rays``).
    scale: resolution factor > 0 (1 = full resolution).
    roi: (x0, y0, x1, y1) full-resolution integer pixels, half-open, or None for the image.
    Bad scale or roi raise worker.vision.cameras.CameraError.
    """
    dirs = camera.pixel_rays(scale=scale, roi=roi)
    h, w = dirs.shape[:2]
    dirs = dirs.reshape(-1, 3)
    rays = np.empty((dirs.shape[0], 6), dtype=np.float32)
    rays[:, :3] = camera.center
    rays[:, 3:] = dirs
    depth_factor = dirs @ camera.R[2]
    return GridRays(rays, depth_factor, (int(h), int(w)), float(scale), resolve_roi(camera, roi))


def _camera_key(camera: Camera, scale: float, roi: tuple[int, int, int, int] | None) -> bytes:
    """Digest of everything the rays depend on (cameras compare by identity, not content)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((camera.name, camera.width, camera.height, float(scale))).encode())
    h.update(repr(None if roi is None else tuple(int(v) for v in roi)).encode())
    for array in (camera.K, camera.dist, camera.R, camera.t):
        h.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return h.digest()


class RayCache:
    """LRU cache of GridRays keyed by camera content, scale and roi.

    max_bytes: bound on the memory held, bytes; the least recently used grids are dropped
        first (a single grid larger than the bound is returned but not kept).
    """

    def __init__(self, max_bytes: int = RAY_CACHE_MAX_BYTES) -> None:
        self.max_bytes = int(max_bytes)
        self._entries: OrderedDict[bytes, GridRays] = OrderedDict()
        self._bytes = 0

    def get(
        self, camera: Camera, scale: float = 1.0, roi: tuple[int, int, int, int] | None = None
    ) -> GridRays:
        """The rays of ``camera``'s grid (see :func:`grid_rays`), from the cache when there."""
        key = _camera_key(camera, scale, roi)
        found = self._entries.get(key)
        if found is not None:
            self._entries.move_to_end(key)
            return found
        computed = grid_rays(camera, scale, roi)
        if computed.nbytes <= self.max_bytes:
            self._entries[key] = computed
            self._bytes += computed.nbytes
            while self._bytes > self.max_bytes:
                _, dropped = self._entries.popitem(last=False)
                self._bytes -= dropped.nbytes
        return computed

    def clear(self) -> None:
        """Drop every cached grid."""
        self._entries.clear()
        self._bytes = 0

    def __len__(self) -> int:
        return len(self._entries)
