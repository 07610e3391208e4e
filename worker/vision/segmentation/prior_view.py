"""The shape prior of one view (paper eq. (22)) on its reduced render grid.

Kept apart from ``shape_prior`` (which renders, with Open3D) so that processes that only
segment views import nothing of the renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: cv2.resize takes at most this many channels at once.
CV_MAX_CHANNELS = 512


@dataclass(eq=False)
class ViewPrior:
    """The shape prior of one view on its reduced grid.

    camera_name: the view. roi: (x0, y0, x1, y1) full-resolution pixels, half-open, that the
        grid covers (contains every foreground pixel of the view). scale: grid resolution
        relative to full resolution (grid pixel centres: ``Camera.pixel_grid(scale, roi)``).
    probabilities: (L, h, w) float32, eq. (22): P(i in B_k^j) per label of the LabelSpace;
        sums over labels to the weighted fraction of samples covering the cell (<= 1).
    depth: (K, hd, wd) float32 metres along the optical axis, inf where the person is not
        hit: each person's previous surface S^t rendered alone over the same roi at
        ``depth_scale`` (Sec. 5.3 contour labelling), or None.
    """

    camera_name: str
    roi: tuple[int, int, int, int]
    scale: float
    probabilities: np.ndarray
    depth: np.ndarray | None = None
    depth_scale: float = 1.0

    @property
    def roi_shape(self) -> tuple[int, int]:
        """(H, W) of the roi at full resolution."""
        x0, y0, x1, y1 = self.roi
        return (y1 - y0, x1 - x0)

    def full_resolution(self) -> np.ndarray:
        """(H_roi, W_roi, L) float32: the probabilities bilinearly interpolated to every
        full-resolution pixel of the roi (the reduced grid's cells tile the roi exactly, so
        OpenCV's pixel-area-centred resize maps cell centres to the right pixels)."""
        h, w = self.roi_shape
        grid = np.ascontiguousarray(np.moveaxis(self.probabilities, 0, -1))
        out = np.empty((h, w, grid.shape[2]), dtype=np.float32)
        for start in range(0, grid.shape[2], CV_MAX_CHANNELS):
            stop = start + CV_MAX_CHANNELS
            sub = np.ascontiguousarray(grid[..., start:stop])
            resized = cv2.resize(sub, (w, h), interpolation=cv2.INTER_LINEAR)
            out[..., start:stop] = resized.reshape(h, w, -1)
        return out

    def full_resolution_depth(self) -> np.ndarray | None:
        """(K, H_roi, W_roi) float32 per-person depth, nearest-neighbour upsampled, or None."""
        if self.depth is None:
            return None
        h, w = self.roi_shape
        return np.stack(
            [cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST) for d in self.depth]
        )
