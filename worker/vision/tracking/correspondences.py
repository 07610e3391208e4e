"""3D-2D correspondences (V_i, x_i) of the local optimisation (paper Sec. 4.1.1).

Two kinds, both tying a model vertex V_i to a pixel x_i of frame t+1 in one camera:

* **contour**: the model's contour vertices in a view (vertices of the projected posed surface
  that lie on its outline), each matched to the closest point of the image silhouette's contour
  (``scipy.spatial.cKDTree``), within a search radius.
* **texture**: SIFT features (OpenCV, Lowe [52]) of frames t and t+1 matched by the ratio test
  and a cross-check; each frame-t feature is tied to the visible model vertex it lies on through
  a ray cast into the frame-t posed surface (the triangle hit, then its vertex nearest the hit).
  Keypoints whose blob reaches the person's silhouette edge are dropped first (the setting
  ``local.sift_min_inside_sizes``): they describe the occluding contour, not the surface.

Model contour vertices. A vertex is on the outline of the projected surface when it lies on a
*contour-generator* edge (an edge between a triangle facing the camera and one facing away,
judged from the optical centre, so perspective is exact) and its projection lies on the
boundary of the rendered mask of the surface (within ``CONTOUR_BOUNDARY_TOLERANCE_PX`` render
pixels of a background pixel) without a nearer surface rendered at its pixel (another limb in
front): contour-generator edges inside the outline (folds, limbs in front of the trunk) and
hidden ones are dropped. The mask is ray-cast (worker.vision.render) over the projected box
only, about ``local.contour_render_side_px`` pixels along its longer side (None: full
resolution, as the paper), with pinholes (rays threading between touching limbs) filled.
The edge test gives exact vertex positions, which a boundary-pixel lookup alone would not.

Closest points with compatible orientation. The image contour point matched to a model contour
vertex is the nearest one whose outward normal (from the gradient of the blurred silhouette)
points within ``CONTOUR_NORMAL_MAX_ANGLE_DEG`` of the vertex's projected outward normal. Plain
nearest points (the paper's wording) would snap a limb's inner edge to the neighbouring limb's
edge across the gap between them. Where no compatible point is among the ``CONTOUR_NEIGHBOURS`` nearest
inside the search radius, the vertex gets no correspondence.

Sub-pixel image points. The image contour (``ViewObservation.contour``) is the centres of the
silhouette's boundary pixels, on average half a pixel inside the edge; the matched point is
moved ``CONTOUR_EDGE_OFFSET_PX`` outward along the contour normal and then along the tangent to
the foot of the perpendicular from the projected vertex (at most ``CONTOUR_TANGENT_CLIP_PX``):
the closest point of the continuous contour rather than of its samples.

Everything is returned as one ``Correspondences`` table: vertex index, camera index (position
in the list of views), pixel (x, y) in frame t+1, kind and (contour rows) the image normal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from worker.vision.cameras import Camera
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.render.raster import RasterGrid, rasterize_front
from worker.vision.render.roi import region_of_interest
from worker.vision.tracking.observations import ViewObservation
from worker.vision.tracking.settings import LocalOptimisationSettings

#: Value of ``Correspondences.kind`` for contour correspondences.
CONTOUR = 0
#: Value of ``Correspondences.kind`` for texture (SIFT) correspondences.
TEXTURE = 1

#: Longer side of the contour render grid, render pixels (capped at full resolution; setting
#: ``local.contour_render_side_px``, 192); None: full resolution.
CONTOUR_RENDER_SIDE_PX = LocalOptimisationSettings().contour_render_side_px
#: A contour-generator vertex counts as on the outline when its projection is at most this far
#: (render pixels) from the nearest background pixel of the rendered mask.
CONTOUR_BOUNDARY_TOLERANCE_PX = 1.0
#: A contour-generator vertex is hidden when the surface rendered at its pixel is nearer than
#: the vertex by more than this, metres (another limb in front; the vertex's own surface at
#: grazing incidence stays within it).
CONTOUR_OCCLUSION_DEPTH_M = 0.03
#: Enclosed background specks of the contour render up to this area, render pixels, are filled
#: (rays threading between touching limbs), so that they do not count as outline.
CONTOUR_PINHOLE_AREA_PX = 4
#: Margin of the contour render box around the projected vertices, full-resolution pixels.
CONTOUR_RENDER_MARGIN_PX = 4
#: Largest angle between the model's and the image's outward contour normals of a match, degrees.
CONTOUR_NORMAL_MAX_ANGLE_DEG = 60.0
#: Nearest image contour points examined per model contour vertex for a compatible normal
#: (first a few, then more for the vertices that found none).
CONTOUR_FIRST_NEIGHBOURS = 4
CONTOUR_NEIGHBOURS = 24
#: Standard deviation of the blur of the silhouette whose gradient gives contour normals, px.
CONTOUR_NORMAL_BLUR_PX = 1.5
#: The image contour is the centres of the silhouette's boundary pixels, on average half a
#: pixel inside the edge they sample; matched points are moved this far outward along the
#: contour normal, pixels.
CONTOUR_EDGE_OFFSET_PX = 0.5
#: Matched points slide along the contour tangent to the foot of the perpendicular from the
#: projected vertex, at most this far from the matched boundary pixel, pixels (the spacing of
#: the contour samples).
CONTOUR_TANGENT_CLIP_PX = 1.0
#: Frame-t SIFT keypoints are searched inside the given mask dilated by this radius, pixels.
FEATURE_MASK_DILATION_PX = 3


class CorrespondenceError(ValueError):
    """Inconsistent inputs to a correspondence search."""


@dataclass(eq=False)
class Correspondences:
    """A table of 3D-2D correspondences (V_i, x_i), one row each.

    vertex: (N,) int64, index into the template's vertices.
    camera: (N,) int64, index into the list of views (observations / cameras) of the frame.
    pixel: (N, 2) float64, image position x_i (x right, y down), pixels, frame t+1.
    kind: (N,) int8, CONTOUR or TEXTURE.
    normal: (N, 2) float64, unit outward normal of the image contour at x_i for CONTOUR rows
        (the local optimisation lets x_i slide along the contour tangent), zeros for TEXTURE
        rows; all zeros when not given.
    """

    vertex: np.ndarray
    camera: np.ndarray
    pixel: np.ndarray
    kind: np.ndarray
    normal: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertex = np.asarray(self.vertex, dtype=np.int64).reshape(-1)
        self.camera = np.asarray(self.camera, dtype=np.int64).reshape(-1)
        self.pixel = np.asarray(self.pixel, dtype=np.float64).reshape(-1, 2)
        self.kind = np.asarray(self.kind, dtype=np.int8).reshape(-1)
        n = len(self.vertex)
        if self.normal is None:
            self.normal = np.zeros((n, 2))
        self.normal = np.asarray(self.normal, dtype=np.float64).reshape(-1, 2)
        for name in ("camera", "pixel", "kind", "normal"):
            if len(getattr(self, name)) != n:
                raise CorrespondenceError(
                    f"Correspondences.{name}: {len(getattr(self, name))} rows, vertex has {n}"
                )

    def __len__(self) -> int:
        return len(self.vertex)

    @classmethod
    def empty(cls) -> Correspondences:
        return cls(np.zeros(0), np.zeros(0), np.zeros((0, 2)), np.zeros(0))

    @classmethod
    def concatenate(cls, parts: Sequence[Correspondences]) -> Correspondences:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(
            np.concatenate([p.vertex for p in parts]),
            np.concatenate([p.camera for p in parts]),
            np.concatenate([p.pixel for p in parts]),
            np.concatenate([p.kind for p in parts]),
            np.concatenate([p.normal for p in parts]),
        )

    def select(self, rows: np.ndarray) -> Correspondences:
        """The rows given by a boolean mask (N,) or an index array."""
        assert self.normal is not None  # __post_init__ fills it
        return Correspondences(
            self.vertex[rows],
            self.camera[rows],
            self.pixel[rows],
            self.kind[rows],
            self.normal[rows],
        )

    @property
    def contour(self) -> Correspondences:
        return self.select(self.kind == CONTOUR)

    @property
    def texture(self) -> Correspondences:
        return self.select(self.kind == TEXTURE)


#: SIFT matches between frames t and t+1 tied to model vertices: a Correspondences table whose
#: rows are all of kind TEXTURE (pixel = position in frame t+1).
TextureMatches = Correspondences


# ----------------------------------------------------------------------------- contours
class ContourGenerator:
    """Contour-generator edges of a fixed mesh topology (module docstring).

    faces: (F, 3) int64, counter-clockwise seen from outside. Edges shared by exactly two
    faces are kept (open borders and non-manifold edges cannot be judged and are ignored).
    """

    def __init__(self, faces: np.ndarray):
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise CorrespondenceError(f"faces: expected shape (F, 3), got {faces.shape}")
        self.faces = faces
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        owner = np.tile(np.arange(len(faces)), 3)
        key = np.sort(edges, axis=1)
        order = np.lexsort((key[:, 1], key[:, 0]))
        key, owner = key[order], owner[order]
        same = np.all(key[1:] == key[:-1], axis=1)
        # a manifold edge appears exactly twice: rows i, i+1 equal, and not i-1 nor i+2
        start = np.flatnonzero(same)
        before = np.concatenate([[False], same])[start]
        after = np.concatenate([same, [False]])[start + 1]
        pair = start[~before & ~after]
        self.edges = key[pair]  # (E, 2)
        self.edge_faces = np.stack([owner[pair], owner[pair + 1]], axis=1)  # (E, 2)

    def face_planes(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F, 3) unnormalised outward face normals n_f and (F,) offsets n_f . v0_f of the
        posed surface ``vertices`` (V, 3) metres, for ``candidate_vertices``."""
        v0 = vertices[self.faces[:, 0]]
        normal = np.cross(vertices[self.faces[:, 1]] - v0, vertices[self.faces[:, 2]] - v0)
        return normal, np.einsum("fd,fd->f", normal, v0)

    def candidate_vertices(
        self,
        vertices: np.ndarray,
        camera_center: np.ndarray,
        planes: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Vertices on contour-generator edges seen from ``camera_center`` (3,) metres.

        vertices: (V, 3) float64, metres, posed; planes: ``face_planes(vertices)`` when the
        caller has them (they do not depend on the camera). Returns (K,) int64 unique vertex
        indices.
        """
        normal, offset = self.face_planes(vertices) if planes is None else planes
        # a face is front-facing when the centre lies on its outer side: n . (C - v0) > 0
        front = normal @ np.asarray(camera_center, dtype=np.float64) > offset
        flip = front[self.edge_faces[:, 0]] != front[self.edge_faces[:, 1]]
        return np.unique(self.edges[flip])


def _render_scale(roi: tuple[int, int, int, int], side_px: int | None) -> float:
    """Render scale (fraction of full resolution) that gives about ``side_px`` render pixels
    along the longer side of ``roi`` (x0, y0, x1, y1), capped at 1; side_px None: 1."""
    if side_px is None:
        return 1.0
    side = max(roi[2] - roi[0], roi[3] - roi[1])
    return min(1.0, side_px / max(side, 1))


def _grid_coordinates(pixels: np.ndarray, roi: tuple[int, int, int, int], shape) -> np.ndarray:
    """Full-resolution pixels (N, 2) -> continuous grid coordinates (N, 2) of a render grid
    (inverse of Camera.pixel_grid: reduced pixel j has its centre at x0 - 0.5 + (j + 0.5) s)."""
    x0, y0, x1, y1 = roi
    sx = (x1 - x0) / shape[1]
    sy = (y1 - y0) / shape[0]
    return np.stack(
        [(pixels[:, 0] - x0 + 0.5) / sx - 0.5, (pixels[:, 1] - y0 + 0.5) / sy - 0.5], axis=1
    )


def _fill_pinholes(mask: np.ndarray) -> np.ndarray:
    """mask (H, W) bool with enclosed background components of at most
    CONTOUR_PINHOLE_AREA_PX pixels filled (cv2.connectedComponentsWithStats)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), 4)  # type: ignore[call-overload]  # bug: 4 ignored
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] <= CONTOUR_PINHOLE_AREA_PX)
    small = small[small > 0]  # label 0 is the mask itself
    if small.size == 0:
        return mask
    x, y = stats[small, cv2.CC_STAT_LEFT], stats[small, cv2.CC_STAT_TOP]
    w, h = stats[small, cv2.CC_STAT_WIDTH], stats[small, cv2.CC_STAT_HEIGHT]
    H, W = mask.shape
    small = small[(x > 0) & (y > 0) & (x + w < W) & (y + h < H)]
    return mask | np.isin(labels, small) if small.size else mask


def outline_vertices(
    vertices: np.ndarray,
    generator: ContourGenerator,
    cameras: Sequence[Camera],
    render_side_px: int | None = CONTOUR_RENDER_SIDE_PX,
) -> list[np.ndarray]:
    """The model contour vertices of the posed surface in each camera (module docstring).

    vertices: (V, 3) float64, metres, world frame, posed surface (topology of ``generator``).
    cameras: the views. render_side_px: pixels of the mask render along the longer side of
        the largest projected box (capped at full resolution); None: full.
    Returns per camera a (K_c,) int64 array of vertex indices, sorted.
    The mask and depth renders are rasterised (``worker.vision.render.raster``): a pass over the
    triangles costs a fraction of building a ray-casting BVH for every pose.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise CorrespondenceError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    mesh = RenderMesh(vertices, generator.faces, person_id=1)
    cameras = list(cameras)
    rois = [region_of_interest(c, [mesh], CONTOUR_RENDER_MARGIN_PX) for c in cameras]
    out: list[np.ndarray] = [np.zeros(0, dtype=np.int64) for _ in cameras]
    visible = [i for i, r in enumerate(rois) if r is not None]
    # one scale for all views, from the largest box
    scale = min((_render_scale(r, render_side_px) for r in rois if r is not None), default=1.0)
    grids = [RasterGrid.of(cameras[i], scale, r) for i, r in enumerate(rois) if r is not None]
    layers = [
        (face >= 0, depth, rois[i], grid.shape)
        for i, grid, (face, depth) in zip(
            visible,
            grids,
            rasterize_front([cameras[i] for i in visible], grids, vertices, generator.faces),
            strict=True,
        )
    ]
    planes = generator.face_planes(vertices)
    for i, (mask, depth_map, roi, shape) in zip(visible, layers, strict=True):
        assert roi is not None  # i is visible
        camera = cameras[i]
        candidates = generator.candidate_vertices(vertices, camera.center, planes)
        if candidates.size == 0:
            continue
        pixels, depth = camera.project_with_depth(vertices[candidates])
        # pinholes where rays thread between touching limbs are not part of the outline
        inside = _fill_pinholes(mask).astype(np.uint8)
        # distance of every mask pixel to the nearest background pixel (0 outside), render px
        to_outside = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        grid = np.rint(_grid_coordinates(pixels, roi, shape)).astype(np.int64)
        h, w = shape
        in_grid = (grid[:, 0] >= 0) & (grid[:, 0] < w) & (grid[:, 1] >= 0) & (grid[:, 1] < h)
        dist = np.zeros(len(candidates), dtype=np.float32)
        dist[in_grid] = to_outside[grid[in_grid, 1], grid[in_grid, 0]]
        # hidden: the surface seen at the vertex's pixel is clearly nearer than the vertex
        seen = np.full(len(candidates), np.inf, dtype=np.float64)
        seen[in_grid] = depth_map[grid[in_grid, 1], grid[in_grid, 0]]
        hidden = seen < depth - CONTOUR_OCCLUSION_DEPTH_M
        keep = (depth > 0) & (dist <= CONTOUR_BOUNDARY_TOLERANCE_PX) & ~hidden
        out[i] = candidates[keep]
    return out


def contour_normals(silhouette: np.ndarray, contour: np.ndarray) -> np.ndarray:
    """Outward unit normals (N, 2) at the contour pixels (N, 2) (x, y) of a mask (H, W) bool:
    minus the gradient of the blurred mask (cv2.GaussianBlur, cv2.Sobel)."""
    soft = cv2.GaussianBlur(silhouette.astype(np.float32), (0, 0), CONTOUR_NORMAL_BLUR_PX)
    gx = cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)
    x = contour[:, 0].astype(np.int64)
    y = contour[:, 1].astype(np.int64)
    n = -np.stack([gx[y, x], gy[y, x]], axis=1).astype(np.float64)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _contour_index(
    observation: ViewObservation, cache: dict | None
) -> tuple[cKDTree, np.ndarray] | None:
    """KD-tree and outward normals of a view's image contour, cached per observation."""
    if len(observation.contour) == 0:
        return None
    key = id(observation)
    if cache is not None and key in cache and cache[key][0] is observation:
        return cache[key][1]
    index = (
        cKDTree(observation.contour),
        contour_normals(observation.silhouette, observation.contour),
    )
    if cache is not None:
        cache[key] = (observation, index)
    return index


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted outward unit vertex normals (V, 3) of a mesh (V, 3), faces (F, 3).

    Sums with bincount over the corners taken column by column (every face's first corner,
    then the second, then the third): the order, and so the rounding, of ``np.add.at`` per
    column, in under half its time (4.5 against 10.2 ms on a 10 242-vertex sphere)."""
    v0 = vertices[faces[:, 0]]
    fn = np.cross(vertices[faces[:, 1]] - v0, vertices[faces[:, 2]] - v0)
    corners = np.asarray(faces).T.ravel()  # (3F,): column 0, then 1, then 2
    n = np.empty(np.shape(vertices), dtype=np.float64)
    for axis in range(3):
        n[:, axis] = np.bincount(corners, np.tile(fn[:, axis], 3), minlength=len(vertices))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def projected_normals(
    camera: Camera, points: np.ndarray, normals: np.ndarray, step_m: float = 1e-3
) -> np.ndarray:
    """Image directions (N, 2), unit, of 3D normals (N, 3) at points (N, 3) metres: the
    projection of points + step_m * normal minus that of the points."""
    d = camera.project(points + step_m * normals) - camera.project(points)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def match_contour(
    pixels: np.ndarray,
    normals: np.ndarray,
    tree: cKDTree,
    contour_normals_: np.ndarray,
    search_px: float,
) -> np.ndarray:
    """Index (N,) into the image contour of the nearest compatible point of each projected
    vertex (module docstring), -1 where none. pixels (N, 2), normals (N, 2) unit image
    directions; tree over the contour, contour_normals_ (M, 2)."""
    out = np.full(len(pixels), -1, dtype=np.int64)
    todo = np.arange(len(pixels))
    min_cos = np.cos(np.deg2rad(CONTOUR_NORMAL_MAX_ANGLE_DEG))
    # most vertices find a compatible point among the first few: ask for more only where not
    for k in (CONTOUR_FIRST_NEIGHBOURS, CONTOUR_NEIGHBOURS):
        k = min(k, tree.n)
        dist, idx = tree.query(pixels[todo], k=k, distance_upper_bound=search_px)
        dist, idx = dist.reshape(len(todo), k), idx.reshape(len(todo), k)
        found = np.isfinite(dist)
        safe = np.where(found, idx, 0)
        cos = np.einsum("nkd,nd->nk", contour_normals_[safe], normals[todo])
        ok = found & (cos >= min_cos)
        first = np.argmax(ok, axis=1)
        rows = np.arange(len(todo))
        hit = ok[rows, first]
        out[todo[hit]] = idx[rows[hit], first[hit]]
        # rows whose k-th neighbour is already beyond the radius cannot do better
        todo = todo[~hit & found[:, -1]]
        if todo.size == 0 or k == tree.n:
            break
    return out


def contour_point_near(samples: np.ndarray, normals: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """The continuous contour's point nearest each pixel, from its matched contour samples.

    samples: (N, 2) boundary pixel centres (x, y); normals: (N, 2) their outward unit normals;
    pixels: (N, 2) the projected vertices matched to them. Each sample is moved
    ``CONTOUR_EDGE_OFFSET_PX`` outward onto the pixel edge, then along the contour's tangent to
    the foot of the perpendicular from its pixel (at most ``CONTOUR_TANGENT_CLIP_PX``).
    Returns (N, 2) float64 pixel coordinates.
    """
    point = samples + CONTOUR_EDGE_OFFSET_PX * normals
    tangent = np.stack([-normals[:, 1], normals[:, 0]], axis=1)
    along = np.einsum("nd,nd->n", pixels - point, tangent)
    return (
        point + np.clip(along, -CONTOUR_TANGENT_CLIP_PX, CONTOUR_TANGENT_CLIP_PX)[:, None] * tangent
    )


def contour_correspondences(
    vertices: np.ndarray,
    generator: ContourGenerator,
    observations: Sequence[ViewObservation],
    *,
    search_px: float,
    max_per_view: int | None = None,
    tree_cache: dict | None = None,
    outline: Sequence[np.ndarray] | None = None,
    render_side_px: int | None = CONTOUR_RENDER_SIDE_PX,
) -> Correspondences:
    """Contour correspondences of the posed surface in every view.

    vertices: (V, 3) float64, metres, posed surface. observations: one ViewObservation per
        camera (frame t+1); the camera index of a row is the position in this list.
    search_px: largest distance, pixels, from the projected vertex to its image contour point.
    max_per_view: keep at most this many per view, evenly spread over the outline vertices
        (in vertex order); None keeps all.
    tree_cache: dict kept by the caller across calls of the same frame so that each view's
        contour KD-tree is built once. outline: the model outline vertices of ``vertices`` per
        view (``outline_vertices``), when the caller has them already.
    render_side_px: resolution of the outline render when ``outline`` is None
        (``outline_vertices``). Matches need compatible contour orientations (module docstring).
    Vertices projecting onto ``observation.contour_hidden`` pixels (another person's pixels
    grown by the occlusion margin) are skipped: their own contour is hidden by that person, or
    may be, so the closest image contour point would be the occluder's edge or a contour
    further off.
    Returns a Correspondences table of kind CONTOUR.
    """
    cameras = [o.camera for o in observations]
    if outline is None:
        outline = outline_vertices(vertices, generator, cameras, render_side_px)
    normals3d = vertex_normals(vertices, generator.faces)
    parts = []
    for c, (obs, idx) in enumerate(zip(observations, outline, strict=True)):
        index = _contour_index(obs, tree_cache)
        if index is None or idx.size == 0:
            continue
        if max_per_view is not None and idx.size > max_per_view:
            idx = idx[np.linspace(0, idx.size - 1, max_per_view).round().astype(np.int64)]
        pixels = obs.camera.project(vertices[idx])
        normals = projected_normals(obs.camera, vertices[idx], normals3d[idx])
        nearest = match_contour(pixels, normals, index[0], index[1], search_px)
        keep = nearest >= 0
        hidden_px = obs.occluded if obs.contour_hidden is None else obs.contour_hidden
        if hidden_px is not None:
            px = np.rint(pixels).astype(np.int64)
            h, w = hidden_px.shape
            on = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
            hidden = np.zeros(len(idx), dtype=bool)
            hidden[on] = hidden_px[px[on, 1], px[on, 0]]
            keep &= ~hidden
        n = int(keep.sum())
        matched = nearest[keep]
        normal = index[1][matched]
        pixel = contour_point_near(obs.contour[matched], normal, pixels[keep])
        parts.append(Correspondences(idx[keep], np.full(n, c), pixel, np.full(n, CONTOUR), normal))
    return Correspondences.concatenate(parts)


# ----------------------------------------------------------------------------- texture
@dataclass(eq=False)
class Features:
    """SIFT features of one image.

    points: (K, 2) float64 keypoint positions (x, y), pixels. descriptors: (K, 128) float32.
    sizes: (K,) float64 keypoint sizes (``cv2.KeyPoint.size``, blob diameters), pixels, or
    None where not known.
    """

    points: np.ndarray
    descriptors: np.ndarray
    sizes: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)


def detect_features(
    image: np.ndarray,
    mask: np.ndarray | None = None,
    min_inside_sizes: float = 0.0,
    min_inside_relative: float = 0.0,
) -> Features:
    """SIFT keypoints and descriptors (cv2.SIFT_create, default parameters).

    image: (H, W, 3) uint8 RGB or (H, W) uint8 grey. mask: (H, W) bool, where to look (dilated
    by FEATURE_MASK_DILATION_PX), or None for the whole image. Only the mask's bounding box
    is searched, which keeps the cost proportional to the person's size in the image.
    min_inside_sizes: with a mask, keep only keypoints at least this many keypoint sizes
    (``cv2.KeyPoint.size``, the blob's diameter) inside the undilated mask
    (``LocalOptimisationSettings.sift_min_inside_sizes``); 0 keeps all.
    min_inside_relative: with min_inside_sizes, a keypoint is also kept when it lies at least
    this fraction of the silhouette's local half-width inside (the largest distance to the
    mask's edge within one keypoint size of it): body-relative, so that a limb only a few
    keypoint sizes wide keeps the keypoints along its middle at any resolution
    (``LocalOptimisationSettings.sift_min_inside_relative``); 0: the absolute test alone.
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        grey = cv2.cvtColor(np.ascontiguousarray(image, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    elif image.ndim == 2:
        grey = np.ascontiguousarray(image, dtype=np.uint8)
    else:
        raise CorrespondenceError(f"image: expected (H, W, 3) or (H, W), got {image.shape}")
    x0, y0 = 0, 0
    m8: np.ndarray | None = None
    inside = None
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != grey.shape:
            raise CorrespondenceError(f"mask: expected shape {grey.shape}, got {mask.shape}")
        if not mask.any():
            return Features(np.zeros((0, 2)), np.zeros((0, 128), dtype=np.float32))
        r = FEATURE_MASK_DILATION_PX
        m8 = mask.astype(np.uint8)
        if r > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            m8 = cv2.dilate(m8, kernel)
        ys, xs = np.nonzero(m8)
        # a border so that SIFT's edge handling sees real pixels near the mask
        pad = 16
        x0, y0 = max(int(xs.min()) - pad, 0), max(int(ys.min()) - pad, 0)
        x1 = min(int(xs.max()) + pad + 1, grey.shape[1])
        y1 = min(int(ys.max()) + pad + 1, grey.shape[0])
        grey = grey[y0:y1, x0:x1]
        m8 = np.ascontiguousarray(m8[y0:y1, x0:x1] * 255)
        if min_inside_sizes > 0:
            crop = np.ascontiguousarray(mask[y0:y1, x0:x1], dtype=np.uint8)
            inside = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sift = cv2.SIFT_create()  # type: ignore[attr-defined]  # cv2 stub lacks
    keypoints = sift.detect(grey, m8)
    if inside is not None and keypoints:
        # A keypoint whose blob reaches the silhouette describes the occluding contour (a
        # head's whole dark disc, a limb's edge), which does not move with the surface: on
        # a turning head such matches pull the pose back towards the previous frame.
        keypoints = [
            k for k in keypoints if _inside_enough(inside, k, min_inside_sizes, min_inside_relative)
        ]
    descriptors = None
    if keypoints:
        keypoints, descriptors = sift.compute(grey, keypoints)
    if not keypoints:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), dtype=np.float32))
    points = np.array([k.pt for k in keypoints], dtype=np.float64) + [x0, y0]
    sizes = np.array([k.size for k in keypoints], dtype=np.float64)
    return Features(points, np.asarray(descriptors, dtype=np.float32), sizes)


def _inside_enough(inside: np.ndarray, k, min_sizes: float, relative: float) -> bool:
    """Whether keypoint k (cv2.KeyPoint, crop pixels) is deep enough in the silhouette whose
    distance-to-edge map (pixels) is ``inside``: min_sizes keypoint sizes, or (relative > 0)
    ``relative`` times the map's largest value within one keypoint size of k."""
    h, w = inside.shape
    y, x = min(int(k.pt[1]), h - 1), min(int(k.pt[0]), w - 1)
    depth = inside[y, x]
    if depth >= min_sizes * k.size:
        return True
    if relative <= 0 or depth <= 0:
        return False
    r = max(int(np.ceil(k.size)), 1)
    local = inside[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1].max()
    return bool(depth >= relative * local)


def match_features(a: Features, b: Features, ratio: float) -> np.ndarray:
    """Matches a -> b passing Lowe's ratio test whose b-feature's best match is the same a.

    ratio: best distance / second best below this (e.g. 0.75). Returns (M, 2) int64 rows
    (index in a, index in b).
    """
    if len(a) < 1 or len(b) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    forward = matcher.knnMatch(a.descriptors, b.descriptors, k=2)
    backward = matcher.match(b.descriptors, a.descriptors)
    best_back = np.full(len(b), -1, dtype=np.int64)
    for m in backward:
        best_back[m.queryIdx] = m.trainIdx
    rows = [
        (pair[0].queryIdx, pair[0].trainIdx)
        for pair in forward
        if len(pair) == 2
        and pair[0].distance < ratio * pair[1].distance
        and best_back[pair[0].trainIdx] == pair[0].queryIdx
    ]
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


def surface_points(
    renderer: SceneRenderer, camera: Camera, pixels: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the renderer's mesh 0 shows at ``pixels`` (N, 2) of ``camera``.

    faces: (F, 3) int64 of mesh 0. Returns (hit (N,) bool: a front-facing triangle of mesh 0 is
    the first hit; face (N,) int64; point (N, 3) float64 metres, world, the hit point).
    """
    origins, dirs = camera.backproject(pixels, strict=False)
    ok = np.all(np.isfinite(dirs), axis=1)
    hit = np.zeros(len(pixels), dtype=bool)
    face = np.full(len(pixels), -1, dtype=np.int64)
    point = np.zeros((len(pixels), 3))
    if not ok.any():
        return hit, face, point
    res = renderer.intersect(origins[ok], dirs[ok])
    good = (res["mesh"] == 0) & ~res["back"] & np.isfinite(res["t"])
    idx = np.flatnonzero(ok)[good]
    hit[idx] = True
    face[idx] = res["face"][good]
    point[idx] = origins[idx] + res["t"][good, None] * dirs[idx]
    return hit, face, point


def texture_correspondences(
    vertices_t: np.ndarray,
    faces: np.ndarray,
    cameras: Sequence[Camera],
    features_t: Sequence[Features],
    features_t1: Sequence[Features],
    *,
    ratio: float,
    renderer: SceneRenderer | None = None,
) -> TextureMatches:
    """SIFT texture correspondences between frames t and t+1 (paper Sec. 4.1.1).

    vertices_t: (V, 3) float64, metres, the posed surface at frame t (faces (F, 3)).
    cameras: the views; features_t, features_t1: per camera, the SIFT features of frames t
        and t+1 (``detect_features``; the caller may reuse frame t+1's as the next frame t's).
    ratio: Lowe's ratio (settings.local.sift_ratio). renderer: SceneRenderer to reuse.
    Each frame-t feature matched into t+1 is cast into the frame-t surface; where a front-
    facing triangle is the first hit, the triangle's vertex nearest the hit point is V_i. The
    pixel x_i is the t+1 feature position shifted by the vertex's offset from the feature in
    frame t (proj_t(V_i) - feature_t): to first order the vertex sits at that offset from the
    feature in frame t+1 too, which removes the up-to-half-an-edge error of snapping to the
    vertex.
    Returns a TextureMatches table (kind TEXTURE) with pixels in frame t+1.
    """
    cameras = list(cameras)
    if not (len(cameras) == len(features_t) == len(features_t1)):
        raise CorrespondenceError(
            f"{len(cameras)} cameras, {len(features_t)} frame-t and {len(features_t1)}"
            " frame-t+1 feature sets"
        )
    vertices_t = np.asarray(vertices_t, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    mesh = RenderMesh(vertices_t, faces, person_id=1)
    if renderer is None:
        renderer = SceneRenderer([mesh])
    else:
        renderer.update([mesh])
    parts = []
    for c, (camera, fa, fb) in enumerate(zip(cameras, features_t, features_t1, strict=True)):
        pairs = match_features(fa, fb, ratio)
        if len(pairs) == 0:
            continue
        pa, pb = fa.points[pairs[:, 0]], fb.points[pairs[:, 1]]
        hit, face, point = surface_points(renderer, camera, pa, faces)
        if not hit.any():
            continue
        pa, pb, face, point = pa[hit], pb[hit], face[hit], point[hit]
        corners = faces[face]  # (n, 3)
        gap = vertices_t[corners] - point[:, None, :]
        nearest = corners[np.arange(len(face)), np.argmin(np.einsum("nkd,nkd->nk", gap, gap), 1)]
        offset = camera.project(vertices_t[nearest]) - pa
        n = len(nearest)
        parts.append(Correspondences(nearest, np.full(n, c), pb + offset, np.full(n, TEXTURE)))
    return Correspondences.concatenate(parts)
