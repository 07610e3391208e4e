"""Region of interest: the image box that the projected meshes cover."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.render.errors import RenderError
from worker.vision.render.mesh import RenderMesh

DEFAULT_ROI_MARGIN_PX = 8
"""Default margin around the projected meshes, full-resolution pixels."""

NEAR_PLANE_M = 1e-6
"""Vertices with camera-frame depth below this, metres, count as behind the camera."""


def region_of_interest(
    camera: Camera,
    meshes: Sequence[RenderMesh],
    margin_px: float = DEFAULT_ROI_MARGIN_PX,
) -> tuple[int, int, int, int] | None:
    """Bounding box of the projected mesh vertices, grown by a margin and clipped to the image.

    camera: worker.vision.cameras.Camera (projection with distortion).
    meshes: the meshes to cover.
    margin_px: margin, full-resolution pixels (>= 0), added on every side.
    Returns (x0, y0, x1, y1) integer full-resolution pixels, half-open (x0 <= u < x1), usable as
    the ``roi`` of SceneRenderer.render; the whole image when some vertex lies behind the
    camera while others are in front (a triangle crossing the camera plane can cover any pixel);
    None when nothing can be visible (every vertex behind the camera, or the box misses the
    image).

    The box bounds the triangles for a pinhole camera (a triangle projects inside the hull of
    its vertices); with lens distortion edges bow slightly, which the margin absorbs.
    """
    if margin_px < 0 or not np.isfinite(margin_px):
        raise RenderError(f"region_of_interest: margin_px must be >= 0, got {margin_px!r}")
    points = [m.vertices for m in meshes if len(m.vertices)]
    if not points:
        return None
    pixels, depth = camera.project_with_depth(np.concatenate(points))
    in_front = depth > NEAR_PLANE_M
    if not np.any(in_front):
        return None
    if not np.all(in_front):
        return (0, 0, int(camera.width), int(camera.height))
    # Pixel u covers [u - 0.5, u + 0.5): take every pixel that the grown box touches.
    lo = np.floor(pixels.min(axis=0) - margin_px + 0.5)
    hi = np.floor(pixels.max(axis=0) + margin_px + 0.5) + 1
    x0 = int(max(lo[0], 0))
    y0 = int(max(lo[1], 0))
    x1 = int(min(hi[0], camera.width))
    y1 = int(min(hi[1], camera.height))
    if x0 >= x1 or y0 >= y1:
        return None
    return (x0, y0, x1, y1)
