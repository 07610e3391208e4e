"""What one render of one camera returns: per-pixel depth, person, body part, triangle."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BACKGROUND_PERSON = 0
"""Person map value where no triangle is hit."""

BACKGROUND_PART = -1
"""Part map value where no triangle is hit."""

NO_FACE = -1
"""Face map value where no triangle is hit."""


@dataclass(eq=False)
class RenderLayers:
    """Per-pixel layers of one camera on one (possibly reduced / region-of-interest) grid.

    depth: (H, W) float32, metres along the optical axis (z in the camera frame), inf where
        the ray hits nothing.
    person: (H, W) uint8, 0 = background, k = person k.
    part: (H, W) int16, -1 = background, else body-part id of the hit face.
    face: (H, W) int32, triangle index within its own mesh, -1 where nothing is hit.
    mesh: (H, W) int16, index of the hit mesh in the renderer's mesh list, -1 where nothing is
        hit (several meshes may share a person id).
    back_depth, back_person, back_part, back_face, back_mesh: the same for the first
        back-facing triangle along each ray (what rendering with front-face culling gives,
        paper Sec. 5.2.2); None unless rendered with ``back_faces=True``.
    back_unresolved: number of rays whose back-face search stopped at the cast bound while
        still on front faces (left as background in the back layers).
    camera_name: name of the camera rendered.
    scale: resolution factor of the grid relative to full resolution.
    roi: (x0, y0, x1, y1) full-resolution integer pixels, half-open, that the grid covers.
        Grid pixel (i, j) has its centre at full-resolution pixel
        ``Camera.pixel_grid(scale, roi)[i, j]`` (H = round((y1 - y0) * scale), W likewise).
    """

    depth: np.ndarray
    person: np.ndarray
    part: np.ndarray
    face: np.ndarray
    mesh: np.ndarray
    camera_name: str
    scale: float
    roi: tuple[int, int, int, int]
    back_depth: np.ndarray | None = None
    back_person: np.ndarray | None = None
    back_part: np.ndarray | None = None
    back_face: np.ndarray | None = None
    back_mesh: np.ndarray | None = None
    back_unresolved: int = 0

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the grid."""
        return (int(self.depth.shape[0]), int(self.depth.shape[1]))

    @property
    def has_back_faces(self) -> bool:
        """True when the back-face layers were rendered."""
        return self.back_depth is not None

    @property
    def hit(self) -> np.ndarray:
        """(H, W) bool, True where the ray hits a triangle (normal render)."""
        return self.face >= 0
