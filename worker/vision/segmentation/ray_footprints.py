"""Which rays of a pose sample can hit a person, and which can meet two (paper Sec. 5.2.2).

Every triangle of a proxy lies in the axis-aligned box of its body part's vertices, so a ray
that passes through no part box of a sample misses it (it need not be cast), and the
back-face rule, which takes the first back-facing hit's label only where it belongs to
another person than the first hit, can change only rays that pass through the part boxes of
two different persons (the others need no back-face search). Both leave the labels exactly
as casting and searching every ray does. In a hug about half of a view's grid misses the
bodies and a fifth meets both persons; the back-face casts were ~40 % of the render.

The test is conservative and cheap: each box's corners are projected (pinhole, no lens
distortion) into normalised camera coordinates (x / z, y / z), where the rays meeting the box
fall inside the corners' bounding rectangle; a grid cell is taken when its column's span of
normalised x and its row's span of normalised y both overlap that rectangle (a superset of
the rays inside it, with distortion too, since the spans come from the rays themselves).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.segmentation.proxy import ProxyMesh

#: Boxes are grown by this on every side, metres: far above float32 rounding of the
#: vertices that Embree intersects (~1e-7 m a few metres from the origin).
BOX_MARGIN_M = 1e-4
#: Box corners with camera-frame depth below this, metres, make the whole view a candidate.
NEAR_M = 1e-3
#: Pose samples whose candidate masks are computed in one vectorised pass (bounds memory).
SAMPLES_PER_PASS = 32

#: (8, 3) corner selectors of a box: 0 takes the low bound, 1 the high bound, per axis.
_CORNERS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=bool)


def part_vertex_groups(proxy: ProxyMesh) -> tuple[np.ndarray, np.ndarray]:
    """(index, starts): proxy vertex indices grouped by body part (a vertex shared by faces
    of several parts is in each group), and the (P,) start of every non-empty group, so that
    ``np.minimum.reduceat(vertices[:, index], starts, axis=1)`` gives the parts' lower box
    corners."""
    groups = [np.unique(proxy.faces[proxy.face_parts == j]) for j in np.unique(proxy.face_parts)]
    starts = np.cumsum([0] + [len(g) for g in groups[:-1]]).astype(np.int64)
    return np.concatenate(groups).astype(np.int64), starts


@dataclass(eq=False)
class PartBoxFootprints:
    """The persons whose part boxes each ray of several views' grids passes through.

    rotations: (V, 3, 3) world-to-camera rotations; centres: (V, 3) optical centres, metres.
    col_lo, col_hi: (V, W) float64 span of normalised x over each grid column (padding
        columns +inf / -inf, so that they never overlap); row_lo, row_hi: (V, H) the same
        for normalised y over each grid row. gather: (N,) int64 index of every ray (views
        concatenated, row-major) into a flattened (V, H, W) grid.
    groups: per person ``part_vertex_groups`` of its proxy.
    """

    rotations: np.ndarray
    centres: np.ndarray
    col_lo: np.ndarray
    col_hi: np.ndarray
    row_lo: np.ndarray
    row_hi: np.ndarray
    gather: np.ndarray
    groups: list[tuple[np.ndarray, np.ndarray]]

    @classmethod
    def of(
        cls,
        cameras: Sequence[Camera],
        rays: Sequence[np.ndarray],
        shapes: Sequence[tuple[int, int]],
        proxies: Sequence[ProxyMesh],
    ) -> PartBoxFootprints:
        """cameras: the views; rays: per view (h*w, 6) float32 grid rays (origin, unit
        direction), row-major; shapes: per view (h, w); proxies: per person."""
        n_views = len(cameras)
        h_max = max(h for h, _ in shapes)
        w_max = max(w for _, w in shapes)
        col_lo = np.full((n_views, w_max), np.inf)
        col_hi = np.full((n_views, w_max), -np.inf)
        row_lo = np.full((n_views, h_max), np.inf)
        row_hi = np.full((n_views, h_max), -np.inf)
        gather = []
        for v, (cam, r, (h, w)) in enumerate(zip(cameras, rays, shapes, strict=True)):
            d = r[:, 3:].astype(np.float64) @ np.asarray(cam.R, dtype=np.float64).T
            z = d[:, 2]
            if np.any(z <= 0):  # a ray at or beyond 90 degrees: every cell is a candidate
                col_lo[v, :w], col_hi[v, :w] = -np.inf, np.inf
                row_lo[v, :h], row_hi[v, :h] = -np.inf, np.inf
            else:
                x = (d[:, 0] / z).reshape(h, w)
                y = (d[:, 1] / z).reshape(h, w)
                col_lo[v, :w], col_hi[v, :w] = x.min(axis=0), x.max(axis=0)
                row_lo[v, :h], row_hi[v, :h] = y.min(axis=1), y.max(axis=1)
            cells = np.arange(h)[:, None] * w_max + np.arange(w)[None]
            gather.append((v * h_max * w_max + cells).ravel())
        return cls(
            np.stack([np.asarray(c.R, dtype=np.float64) for c in cameras]),
            np.stack([np.asarray(c.center, dtype=np.float64) for c in cameras]),
            col_lo,
            col_hi,
            row_lo,
            row_hi,
            np.concatenate(gather),
            [part_vertex_groups(p) for p in proxies],
        )

    def persons_met(self, samples: Sequence[np.ndarray]) -> np.ndarray:
        """(m, N) uint8: for each sample and ray, the number of persons with a part box the
        ray passes through (0: the ray misses the sample; 2 or more: it may need the
        back-face search).

        samples: per person (m, V'_k, 3) float64 proxy vertices, metres.
        """
        m = samples[0].shape[0]
        out = np.empty((m, self.gather.shape[0]), dtype=np.uint8)
        for a in range(0, m, SAMPLES_PER_PASS):
            b = min(a + SAMPLES_PER_PASS, m)
            out[a:b] = self._persons_met([s[a:b] for s in samples])
        return out

    def _persons_met(self, samples: Sequence[np.ndarray]) -> np.ndarray:
        n_views, h_max = self.row_lo.shape
        w_max = self.col_lo.shape[1]
        covered = None
        for verts, (index, starts) in zip(samples, self.groups, strict=True):
            grouped = verts[:, index]  # (m, sum of group sizes, 3)
            lo = np.minimum.reduceat(grouped, starts, axis=1) - BOX_MARGIN_M  # (m, P, 3)
            hi = np.maximum.reduceat(grouped, starts, axis=1) + BOX_MARGIN_M
            corners = np.where(_CORNERS[None, None], hi[:, :, None], lo[:, :, None])
            # Camera-frame corners R (X - C), (m, P, 8, V) per axis (sums of three products:
            # einsum takes several times longer on these shapes).
            rel = corners[:, :, :, None] - self.centres  # (m, P, 8, V, 3)
            R = self.rotations
            x, y, z = (
                rel[..., 0] * R[:, i, 0] + rel[..., 1] * R[:, i, 1] + rel[..., 2] * R[:, i, 2]
                for i in range(3)
            )
            x, y, z = (np.moveaxis(a, 3, 1) for a in (x, y, z))  # (m, V, P, 8)
            behind = np.any(z < NEAR_M, axis=-1)  # (m, V, P)
            z = np.maximum(z, NEAR_M)
            xn, yn = x / z, y / z
            x0 = np.where(behind, -np.inf, xn.min(axis=-1))[..., None]
            x1 = np.where(behind, np.inf, xn.max(axis=-1))[..., None]
            y0 = np.where(behind, -np.inf, yn.min(axis=-1))[..., None]
            y1 = np.where(behind, np.inf, yn.max(axis=-1))[..., None]
            cols = (self.col_lo[None, :, None] <= x1) & (self.col_hi[None, :, None] >= x0)
            rows = (self.row_lo[None, :, None] <= y1) & (self.row_hi[None, :, None] >= y0)
            # Cell (i, j) is covered when some part box takes both row i and column j.
            hits = np.matmul(
                np.swapaxes(rows, -1, -2).astype(np.float32), cols.astype(np.float32)
            )  # (m, V, H, W)
            person = (hits > 0).astype(np.uint8)
            covered = person if covered is None else covered + person
        assert covered is not None  # at least one person
        flat = covered.reshape(covered.shape[0], n_views * h_max * w_max)
        return flat[:, self.gather]
