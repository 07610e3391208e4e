"""Z-buffer rasteriser of body-part labels for many pose samples (paper Sec. 5.2.1-5.2.2).

The shape prior draws n = 300 pose samples of every person per frame and renders each, with
the body parts of all persons, into every view on a reduced grid; for intersections it needs a
second render with front faces culled (the first *back-facing* surface along each pixel's ray,
Sec. 5.2.2). The paper renders with OpenGL. Ray casting (``scene.SceneRenderer``) must build a
BVH for every sample (Open3D cannot move a scene's vertices), which dominated the prior's cost,
and needs repeated casts to find back faces; a rasteriser needs neither: every triangle is drawn
once, into the front z-buffer and, when it faces away from the camera, into the back z-buffer.

Hand-written (numba) because no CPU library rasterises labels with a z-buffer without an OpenGL
context (Open3D's and pyrender's renderers need EGL / a display; OpenCV's ``fillPoly`` has no
depth test), and hundreds of small renders per frame must not pay per-call overhead.

Conventions, matching the ray caster on the same grid (``Camera.pixel_grid``):
- vertices are projected with the camera's full model (OpenCV 5-coefficient distortion), then
  triangles are straight in the image: on the prior's reduced grid (cells of ~4 cm on the body)
  the curvature of an edge under lens distortion is far below a cell;
- a cell is covered when its centre lies inside the projected triangle (edges included);
- depth is the camera-frame z, interpolated as 1/z linearly in the image (exact for a pinhole),
  so the nearest triangle along the cell's ray wins, as the first ray hit does; under lens
  distortion the interpolation is across the triangle's straight image (0.13 mm off for the
  ~8 cm triangles of tests/test_raster.py, centimetres for metre-sized ones);
- a triangle faces away from the camera when its outward normal (counter-clockwise winding)
  points along the ray, ``n . (V0 - C) > 0``, as ``scene._Hits.back``.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import cast

import numba
import numpy as np

from worker.vision.cameras import Camera
from worker.vision.child_processes import available_cores
from worker.vision.render.errors import RenderError, expect_shape

#: Triangles with a vertex nearer the camera than this, metres, are not drawn (as a ray
#: caster, a rasteriser cannot draw geometry at or behind the optical centre).
NEAR_M = 1e-3
#: Projected triangles with twice their area below this, grid cells^2, cover no cell centre
#: robustly and are skipped (a ray through such a sliver would hit a neighbour just as well).
MIN_AREA2 = 1e-12


@dataclass(frozen=True)
class RasterGrid:
    """One view's reduced pixel grid (``Camera.pixel_grid`` of ``scale`` and ``roi``).

    x0, y0: the roi's top-left full-resolution pixel; sx, sy: full-resolution pixels per grid
    cell; shape: (h, w) cells. Cell (i, j) has its centre at full-resolution pixel
    (x0 - 0.5 + (j + 0.5) sx, y0 - 0.5 + (i + 0.5) sy).
    """

    x0: int
    y0: int
    sx: float
    sy: float
    shape: tuple[int, int]

    @classmethod
    def of(cls, camera: Camera, scale: float, roi: tuple[int, int, int, int]) -> RasterGrid:
        x0, y0, x1, y1 = (int(v) for v in roi)
        if not np.isfinite(scale) or scale <= 0 or x1 <= x0 or y1 <= y0:
            raise RenderError(f"raster grid: bad scale {scale!r} or roi {roi!r}")
        w = max(1, int(round((x1 - x0) * scale)))
        h = max(1, int(round((y1 - y0) * scale)))
        return cls(x0, y0, (x1 - x0) / w, (y1 - y0) / h, (h, w))


def _camera_rows(cameras: Sequence[Camera], grids: Sequence[RasterGrid]) -> np.ndarray:
    """(V, 24) float64 per view: R (9), t (3), fx, skew, cx, fy, cy, k1, k2, p1, p2, k3,
    then the grid's x0, y0 (full-resolution pixels), sx, sy."""
    rows = np.empty((len(cameras), 24))
    for v, (cam, g) in enumerate(zip(cameras, grids, strict=True)):
        K = np.asarray(cam.K, dtype=np.float64)
        rows[v, 0:9] = np.asarray(cam.R, dtype=np.float64).ravel()
        rows[v, 9:12] = np.asarray(cam.t, dtype=np.float64)
        rows[v, 12:17] = (K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2])
        rows[v, 17:22] = np.asarray(cam.dist, dtype=np.float64)
        rows[v, 22:24] = (g.x0, g.y0)
    return rows


@numba.njit(cache=True, nogil=True)
def _project_view(vertices, cam, gx0, gy0, sx, sy, gx, gy, pc):
    """Grid coordinates (gx, gy: cell centres at integers) and camera-frame points pc (N, 3)
    of (N, 3) world vertices."""
    for i in range(vertices.shape[0]):
        X, Y, Z = vertices[i, 0], vertices[i, 1], vertices[i, 2]
        xc = cam[0] * X + cam[1] * Y + cam[2] * Z + cam[9]
        yc = cam[3] * X + cam[4] * Y + cam[5] * Z + cam[10]
        zc = cam[6] * X + cam[7] * Y + cam[8] * Z + cam[11]
        pc[i, 0] = xc
        pc[i, 1] = yc
        pc[i, 2] = zc
        if zc <= NEAR_M:
            gx[i] = 0.0
            gy[i] = 0.0
            continue
        x = xc / zc
        y = yc / zc
        k1, k2, p1, p2, k3 = cam[17], cam[18], cam[19], cam[20], cam[21]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xy2 = 2.0 * x * y
        xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
        u = cam[12] * xd + cam[13] * yd + cam[14]
        v = cam[15] * yd + cam[16]
        gx[i] = (u - gx0 + 0.5) / sx - 0.5
        gy[i] = (v - gy0 + 0.5) / sy - 0.5


@numba.njit(cache=True, nogil=True)
def _draw_view(vertices, faces, cam, grid, h, w, front, back, zfront, zback, gx, gy, pc):
    """Draw every triangle into the view's front z-buffer and the back-facing ones into the
    back z-buffer; front / back get the triangle index (-1 none), (h*w,) each."""
    _project_view(vertices, cam, grid[0], grid[1], grid[2], grid[3], gx, gy, pc)
    for c in range(h * w):
        front[c] = -1
        back[c] = -1
        zfront[c] = np.inf
        zback[c] = np.inf
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        za, zb, zc = pc[a, 2], pc[b, 2], pc[c, 2]
        if za <= NEAR_M or zb <= NEAR_M or zc <= NEAR_M:
            continue
        ax, ay, bx, by, cx, cy = gx[a], gy[a], gx[b], gy[b], gx[c], gy[c]
        area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if abs(area2) < MIN_AREA2:
            continue
        i0 = max(int(np.ceil(min(ay, by, cy))), 0)
        i1 = min(int(np.floor(max(ay, by, cy))), h - 1)
        j0 = max(int(np.ceil(min(ax, bx, cx))), 0)
        j1 = min(int(np.floor(max(ax, bx, cx))), w - 1)
        if i0 > i1 or j0 > j1:
            continue
        # Facing in the camera frame (centre at the origin): n . V0 > 0 faces away.
        e1x, e1y, e1z = pc[b, 0] - pc[a, 0], pc[b, 1] - pc[a, 1], zb - za
        e2x, e2y, e2z = pc[c, 0] - pc[a, 0], pc[c, 1] - pc[a, 1], zc - za
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        faces_away = nx * pc[a, 0] + ny * pc[a, 1] + nz * za > 0.0
        inv = 1.0 / area2
        ia, ib, ic = 1.0 / za, 1.0 / zb, 1.0 / zc
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                # Barycentric weights of the cell centre (j, i), all >= 0 inside.
                la = ((bx - j) * (cy - i) - (by - i) * (cx - j)) * inv
                lb = ((cx - j) * (ay - i) - (cy - i) * (ax - j)) * inv
                lc = 1.0 - la - lb
                if la < 0.0 or lb < 0.0 or lc < 0.0:
                    continue
                depth = 1.0 / (la * ia + lb * ib + lc * ic)
                cell = i * w + j
                if depth < zfront[cell]:
                    zfront[cell] = depth
                    front[cell] = f
                if faces_away and depth < zback[cell]:
                    zback[cell] = depth
                    back[cell] = f


@numba.njit(cache=True, nogil=True)
def _label_sample(
    vertices, faces, face_person, face_label, cams, grids, starts, swap, out,
    front, back, zfront, zback, gx, gy, pc,
):  # fmt: skip
    """Labels of one sample in every view into ``out`` (total cells,) int16 (-1 none)."""
    for v in range(cams.shape[0]):
        h, w = int(grids[v, 4]), int(grids[v, 5])
        n = h * w
        _draw_view(
            vertices, faces, cams[v], grids[v], h, w,
            front[:n], back[:n], zfront[:n], zback[:n], gx, gy, pc,
        )  # fmt: skip
        o = starts[v]
        for c in range(n):
            f = front[c]
            if f < 0:
                out[o + c] = -1
                continue
            g = back[c]
            # Sec. 5.2.2: the front-face-culled label where it belongs to another person.
            if swap and g >= 0 and face_person[g] != face_person[f]:
                out[o + c] = face_label[g]
            else:
                out[o + c] = face_label[f]


@numba.njit(cache=True, nogil=True)
def _label_samples(vertices, faces, face_person, face_label, cams, grids, starts, swap, out):
    """``_label_sample`` of every sample in turn (buffers allocated once)."""
    most = 0
    for v in range(grids.shape[0]):
        most = max(most, int(grids[v, 4] * grids[v, 5]))
    front = np.empty(most, dtype=np.int64)
    back = np.empty(most, dtype=np.int64)
    zfront = np.empty(most)
    zback = np.empty(most)
    gx = np.empty(vertices.shape[1])
    gy = np.empty(vertices.shape[1])
    pc = np.empty((vertices.shape[1], 3))
    for s in range(vertices.shape[0]):
        _label_sample(
            vertices[s], faces, face_person, face_label, cams, grids, starts, swap, out[s],
            front, back, zfront, zback, gx, gy, pc,
        )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _front_view(vertices, faces, cam, grid, face_out, depth_out):
    """The first triangle (index, -1 none) and its camera z (inf none) of every cell of one
    view, (h*w,) each."""
    h, w = int(grid[4]), int(grid[5])
    n = h * w
    back = np.empty(n, dtype=np.int64)
    zback = np.empty(n)
    gx = np.empty(vertices.shape[0])
    gy = np.empty(vertices.shape[0])
    pc = np.empty((vertices.shape[0], 3))
    _draw_view(vertices, faces, cam, grid, h, w, face_out, back, depth_out, zback, gx, gy, pc)


def rasterize_front(
    cameras: Sequence[Camera],
    grids: Sequence[RasterGrid],
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    threads: int = 0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The nearest triangle and its depth in every cell of several views (a normal render).

    vertices: (N, 3) float64, metres, world; faces: (F, 3) int vertex indices.
    Returns per view ((h, w) int64 triangle index, -1 where none; (h, w) float64 depth along
    the optical axis, metres, inf where none). threads: threads sharing the views (0: one
    per core).
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise expect_shape("rasterize_front vertices", vertices.shape, "(N, 3)")
    faces = _checked_faces(faces, vertices.shape[0], "rasterize_front")
    cams = _camera_rows(cameras, grids)
    out = [(np.empty(g.shape, dtype=np.int64), np.empty(g.shape, dtype=np.float64)) for g in grids]

    def run(v: int) -> None:
        g = grids[v]
        table = np.array([g.x0, g.y0, g.sx, g.sy, g.shape[0], g.shape[1]], dtype=np.float64)
        _front_view(vertices, faces, cams[v], table, out[v][0].ravel(), out[v][1].ravel())

    threads = available_cores() if threads <= 0 else int(threads)
    if threads <= 1 or len(grids) <= 1:
        for v in range(len(grids)):
            run(v)
    else:  # the kernel releases the GIL: plain threads share the views
        with ThreadPoolExecutor(min(threads, len(grids))) as pool:
            list(pool.map(run, range(len(grids))))
    return out


def _checked_faces(faces: np.ndarray, n_vertices: int, what: str) -> np.ndarray:
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise expect_shape(f"{what} faces", faces.shape, "(F, 3)")
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise RenderError(f"{what} faces: vertex index out of range")
    return faces


def rasterize_labels(
    cameras: Sequence[Camera],
    grids: Sequence[RasterGrid],
    vertices: np.ndarray,
    faces: np.ndarray,
    face_person: np.ndarray,
    face_label: np.ndarray,
    *,
    back_face_swap: bool = True,
    threads: int = 0,
) -> np.ndarray:
    """Label maps of m samples of one scene (all persons' meshes merged) in several views.

    cameras, grids: the views and their reduced grids. vertices: (m, N, 3) float64, metres,
    world, the merged meshes' vertices of every sample. faces: (F, 3) int counter-clockwise
    vertex indices. face_person: (F,) int person id of each face (> 0). face_label: (F,)
    int16 label of each face (its person's offset + body part). back_face_swap: Sec. 5.2.2,
    a cell takes the label of the first back-facing triangle where that belongs to another
    person than the first triangle. threads: threads sharing the samples (0: one per core).
    Returns (m, sum_v h_v w_v) int16 labels, -1 where no triangle covers the cell, views
    concatenated in order, each row-major.
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if vertices.ndim != 3 or vertices.shape[2] != 3:
        raise expect_shape("rasterize_labels vertices", vertices.shape, "(m, N, 3)")
    faces = _checked_faces(faces, vertices.shape[1], "rasterize_labels")
    face_person = np.ascontiguousarray(face_person, dtype=np.int64)
    face_label = np.ascontiguousarray(face_label, dtype=np.int16)
    if face_person.shape != (faces.shape[0],) or face_label.shape != (faces.shape[0],):
        raise expect_shape("rasterize_labels face_person / face_label", face_label.shape, "(F,)")
    cams = _camera_rows(cameras, grids)
    table = np.array([(g.x0, g.y0, g.sx, g.sy, g.shape[0], g.shape[1]) for g in grids], float)
    sizes = [g.shape[0] * g.shape[1] for g in grids]
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    out = np.empty((vertices.shape[0], int(sum(sizes))), dtype=np.int16)
    threads = available_cores() if threads <= 0 else int(threads)
    bounds = np.linspace(0, vertices.shape[0], min(threads, vertices.shape[0]) + 1).astype(int)

    def run(a: int, b: int) -> None:
        _label_samples(
            vertices[a:b], faces, face_person, face_label, cams, table, starts,
            bool(back_face_swap), out[a:b],
        )  # fmt: skip

    if len(bounds) <= 2:
        run(0, vertices.shape[0])
    else:  # the kernel releases the GIL: plain threads share the samples
        with ThreadPoolExecutor(len(bounds) - 1) as pool:
            list(pool.map(run, bounds[:-1], bounds[1:]))
    return out


def raster_layers(
    cameras: Sequence[Camera],
    meshes: Sequence,
    scale: float = 1.0,
    rois: Sequence[tuple[int, int, int, int] | None] | None = None,
    *,
    threads: int = 0,
) -> list:
    """Front layers of several persons' meshes in several views, rasterised: the
    ``RenderLayers`` (depth, person, part, face, mesh) that ``SceneRenderer.render`` gives
    without back faces, up to cell centres grazing a triangle edge.

    meshes: RenderMeshes. scale: grid resolution factor. rois: per camera (x0, y0, x1, y1)
    or None for the whole image. Returns one RenderLayers per camera.
    """
    from worker.vision.render.layers import RenderLayers

    meshes = list(meshes)
    rois = [None] * len(cameras) if rois is None else list(rois)
    boxes = [
        (0, 0, int(c.width), int(c.height)) if r is None else cast(tuple[int, int, int, int], tuple(int(v) for v in r))
        for c, r in zip(cameras, rois, strict=True)
    ]
    grids = [RasterGrid.of(c, scale, b) for c, b in zip(cameras, boxes, strict=True)]
    vertex_offsets = np.cumsum([0] + [m.vertices.shape[0] for m in meshes])
    face_offsets = np.cumsum([0] + [m.n_faces for m in meshes])
    vertices = np.concatenate([np.zeros((0, 3))] + [m.vertices for m in meshes])
    faces = np.concatenate(
        [np.zeros((0, 3), np.int64)]
        + [m.faces + o for m, o in zip(meshes, vertex_offsets[:-1], strict=True)]
    )
    # Per-face lookups with one background entry at the end: index -1 (no face) finds it.
    mesh_of_face = np.repeat(np.arange(len(meshes)), np.diff(face_offsets))
    mesh_lut = np.append(mesh_of_face, -1).astype(np.int16)
    person_lut = np.append([m.person_id for m in meshes], 0)[np.append(mesh_of_face, -1)]
    part_lut = np.concatenate([m.parts_or_zero() for m in meshes] + [[-1]]).astype(np.int16)
    first_face = np.append(face_offsets[:-1][mesh_of_face], 0)
    out = []
    renders = rasterize_front(cameras, grids, vertices, faces, threads=threads)
    for cam, box, (face, depth) in zip(cameras, boxes, renders, strict=True):
        out.append(
            RenderLayers(
                depth=depth.astype(np.float32),
                person=person_lut[face].astype(np.uint8),
                part=part_lut[face],
                face=np.where(face >= 0, face - first_face[face], -1).astype(np.int32),
                mesh=mesh_lut[face],
                camera_name=cam.name,
                scale=float(scale),
                roi=box,
            )
        )
    return out


def load_kernels() -> None:
    """Load the compiled kernels into this process now (numba's on-disk cache; compiling
    them where the cache is missing): rasterise one triangle into a 4 x 4 image with
    ``rasterize_front`` and ``rasterize_labels``. A worker process's first render otherwise
    pays this inside a frame (docs/notes/render.md)."""
    camera = Camera(
        "warm-up", 4, 4, np.array([[4.0, 0, 2], [0, 4.0, 2], [0, 0, 1]]), np.zeros(5),
        np.eye(3), np.zeros(3),
    )  # fmt: skip
    grid = RasterGrid.of(camera, 1.0, (0, 0, 4, 4))
    vertices = np.array([[-0.5, -0.5, 2.0], [0.5, -0.5, 2.0], [0.0, 0.5, 2.0]])
    faces = np.array([[0, 1, 2]])
    rasterize_front([camera], [grid], vertices, faces, threads=1)
    rasterize_labels(
        [camera], [grid], vertices[None], faces, np.ones(1, np.int64), np.zeros(1, np.int16),
        threads=1,
    )  # fmt: skip
