"""Surface refinement (paper Sec. 4.2, eq. (10)-(11)): fit the skinned surface to the silhouettes.

The skinned surface S^p (vertices V^p, from the skeleton pose of Sec. 4.1) only deforms the
way bones do; garment and soft tissue need free vertices. Each frame, ``refine_surface`` solves

    argmin_{V^r}  sum ||L V^r - L V^p||^2  +  alpha sum_i ||P^{c_i} V_i^r - x_i||^2       (10)

with L the cotangent Laplacian (Botsch & Sorkine [55]; ``worker.vision.body.laplacian``) and, per
contour correspondence (vertex V_i on the model silhouette in view c, image contour point x_i),
the two rows of eq. (11), P^c = K [R | t] = [N | T] (3 x 4):

    (N_l - x_{i,l} N_3) V_i = -T_l + x_{i,l} T_3,      l = 1, 2.                           (11)

Each row is divided by w_0 = N_3 V^p_i + T_3, the depth of the skinned vertex, so that its
residual is the pixel error at V^p_i ("the error is 1 for a single pixel difference at the
original vertex position"); x_i is taken as the ideal pinhole pixel K undistort(x_i). L is
dimensionless, so L V is a length, counted in LAPLACIAN_UNIT_M (1 mm, the paper's unit).

The unknown is the displacement D = V^r - V^p, (V, 3), interleaved as x[3 i + k] = D[i, k];
the normal equations of (10) are

    (L^T L (x) I_3 + eps I + alpha C^T W C) D = alpha C^T W (b - C V^p),

(C the constraint rows, b their right-hand sides, W = diag(1/w_0^2), eps = ANCHOR_WEIGHT).
Q = L^T L + eps I is the same for x, y, z and for all iterations of a frame.
``SurfaceRefinementSettings.displacement``: "normal" (default) restricts D_i = h_i n_i along the
normals of V^p (the V x V system of LaplacianSystem), because free vertices slide sideways
along the surface; "free" (paper profile) solves the 3V x 3V system. Solvers: "pcg" (default;
conjugate gradients preconditioned by the frame's factor of (Q + diag(beta)) (x) I_3) or
"splu" (the whole matrix factorised again in every iteration, exact).
``iterate_from``: "previous" (default) deforms the result of the previous deformation, so
that 8 deformations at the low weight alpha = 0.5 add up; "skinned" solves from V^p each time.

Contour vertices: contour-generator candidates (edges between a front- and a back-facing
triangle) whose ray SILHOUETTE_PROBE_PX pixels outside them misses the mesh
(``worker.vision.render.SceneRenderer.intersect``). Image contour points: the midpoints of the
pixel edges between a silhouette pixel and a 4-neighbour outside it (``subpixel_contour``);
edges next to ``occluded`` pixels (another person in front) are dropped.

Derivations, measurements and the solvers tried: docs/notes/surface_refinement.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import trimesh
from scipy.spatial import cKDTree
from threadpoolctl import ThreadpoolController

from worker.vision.body.laplacian import check_mesh, cotangent_laplacian
from worker.vision.cameras import Camera
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.observations import ViewObservation
from worker.vision.tracking.settings import SurfaceRefinementSettings

__all__ = [
    "ANCHOR_WEIGHT",
    "LAPLACIAN_UNIT_M",
    "PCG_MAX_ITERATIONS",
    "PCG_RTOL",
    "SILHOUETTE_PROBE_PX",
    "ContourMatches",
    "ImageConstraints",
    "LaplacianSystem",
    "MeshTopology",
    "RefinementResult",
    "SurfaceRefinementError",
    "constraint_blocks",
    "contour_generator_vertices",
    "face_normals",
    "image_constraints",
    "match_contours",
    "refine_surface",
    "silhouette_vertices",
    "subpixel_contour",
    "vertex_normals",
]

LAPLACIAN_UNIT_M = 1e-3
"""Length unit of the Laplacian residual L V^r - L V^p in eq. (10), metres (1 mm: the paper's
unit; docs/notes/surface_refinement.md, "units")."""

ANCHOR_WEIGHT = 1e-6
"""eps of the system, dimensionless: eps ||V^r - V^p||^2 (in LAPLACIAN_UNIT_M^2) is added to the
Laplacian term so that the system is definite. That is 1 per m^2 per vertex against 1e4-1e5 per
m^2 in a constrained vertex's block (alpha (f / depth)^2 per row), so it holds a constrained
displacement back by ~1e-4 of itself or less, even a rigid shift of the whole surface."""

SILHOUETTE_PROBE_PX = 1.5
"""A contour-generator vertex is on the silhouette when the ray this many pixels outside it
(along its image-plane normal) misses the mesh, pixels."""

PCG_RTOL = 1e-3
"""Relative residual at which the conjugate gradients of the "pcg" solver stop (dimensionless;
its accuracy against the exact solution: docs/notes/surface_refinement.md)."""

PCG_MAX_ITERATIONS = 500
"""Iteration bound of the "pcg" solver."""

DEFAULT_SOLVER: Literal["pcg", "splu"] = "pcg"
"""Linear solver of refine_surface (measurements: docs/notes/surface_refinement.md)."""

CONTOUR_FIT_POINTS = 5
"""Image contour points through which the local contour line of a match is fitted (see
match_contours)."""

CONTOUR_FIT_RADIUS_PX = 2.5
"""Contour points used in that fit lie at most this much farther from the projected vertex than
the nearest one, pixels (on a straight contour the five nearest are within ~2 px more; the
bound keeps points of a neighbouring limb's contour out)."""

MIN_NORMAL_PERP = 1e-6
"""Candidates whose unit normal has less than this component across the view ray are skipped
(no image-plane direction to probe in), dimensionless."""


_THREADPOOLS: ThreadpoolController | None = None


def _single_threaded_blas():
    """Context that runs BLAS on one thread (threadpoolctl).

    The solves call many small BLAS routines (SuperLU's supernodal kernels, conjugate
    gradients' dot products on 3V-vectors). OpenBLAS spreads each over its threads, which on a
    machine that also runs Open3D's thread pool makes them several times slower. The
    controller is built once per process (it scans the loaded libraries).
    """
    global _THREADPOOLS
    if _THREADPOOLS is None:
        _THREADPOOLS = ThreadpoolController()
    return _THREADPOOLS.limit(limits=1, user_api="blas")


class SurfaceRefinementError(ValueError):
    """Bad input to the surface refinement (shapes, sizes, camera mismatch)."""


# ---------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class RefinementResult:
    """What one frame's surface refinement gives.

    vertices: (V, 3) float64, metres, world: V = lambda V^r + (1 - lambda) V^p with V^p the
        surface refined (Sec. 4.2, last paragraph); the tracker carries it to the next frame
        with ``SurfaceRefinementSettings.carry = "accumulate"``, and by default blends V^r
        with the template skinned at the pose instead (worker.vision.tracking.tracker).
    vertices_refined: (V, 3) float64, metres, world: V^r, the solution of eq. (10).
    residual_px: (iterations + 1,) float64, pixels: mean image distance between the model
        contour vertices and their image contour points; entry 0 for V^p, entry k after the
        k-th deformation (correspondences recomputed each time). Empty when disabled.
    n_constraints: (iterations,) int64: contour correspondences (each two rows of eq. (11))
        used by each deformation, all views together.
    """

    vertices: np.ndarray
    vertices_refined: np.ndarray
    residual_px: np.ndarray
    n_constraints: np.ndarray


@dataclass(frozen=True, eq=False)
class ContourMatches:
    """Contour correspondences of one view.

    vertex: (N,) int64 mesh vertex on the model silhouette.
    image_px: (N, 2) float64, distorted pixels (x, y): the closest point of the image contour
        (on its local line, see match_contours).
    distance_px: (N,) float64, pixels: distance from the projected vertex to image_px.
    """

    vertex: np.ndarray
    image_px: np.ndarray
    distance_px: np.ndarray


@dataclass(frozen=True, eq=False)
class ImageConstraints:
    """The rows of eq. (11) for N correspondences, with their per-pixel weights.

    vertex: (N,) int64 constrained vertex index.
    coefficients: (N, 2, 3) float64, pixels: rows N_l - x_l N_3 (l = 1, 2).
    rhs: (N, 2) float64, pixel-metres: -T_l + x_l T_3.
    weight: (N,) float64, 1/metres: 1 / w_0, w_0 the depth of the vertex where it was weighted.
    The weighted residual ``weight * (coefficients @ V - rhs)`` is in pixels (module docstring).
    """

    vertex: np.ndarray
    coefficients: np.ndarray
    rhs: np.ndarray
    weight: np.ndarray

    def __len__(self) -> int:
        return int(self.vertex.shape[0])

    def weighted_residual(self, vertices: np.ndarray) -> np.ndarray:
        """(N, 2) float64, pixels: weighted residual of eq. (11) at ``vertices`` (V, 3) metres."""
        points = np.asarray(vertices, dtype=np.float64)[self.vertex]
        raw = np.einsum("nlk,nk->nl", self.coefficients, points) - self.rhs
        return raw * self.weight[:, None]

    @staticmethod
    def concatenate(parts: Sequence[ImageConstraints]) -> ImageConstraints:
        """All constraints of several views in one."""
        if not parts:
            return ImageConstraints(
                np.zeros(0, np.int64), np.zeros((0, 2, 3)), np.zeros((0, 2)), np.zeros(0)
            )
        return ImageConstraints(
            np.concatenate([p.vertex for p in parts]),
            np.concatenate([p.coefficients for p in parts]),
            np.concatenate([p.rhs for p in parts]),
            np.concatenate([p.weight for p in parts]),
        )


# ---------------------------------------------------------------------------- mesh side


@dataclass(frozen=True, eq=False)
class MeshTopology:
    """Triangle adjacency of a mesh, computed once per template (it does not change).

    faces: (F, 3) int64. edge_faces: (E, 2) int64, the two triangles sharing each interior edge.
    edge_vertices: (E, 2) int64, that edge's vertices. Boundary edges of an open mesh are not
    listed, so they never count as contour generator (templates are closed surfaces).
    """

    faces: np.ndarray
    edge_faces: np.ndarray
    edge_vertices: np.ndarray

    @classmethod
    def of(cls, faces: np.ndarray) -> MeshTopology:
        """Adjacency of ``faces`` (F, 3) int (trimesh.graph.face_adjacency)."""
        faces = np.asarray(faces, dtype=np.int64)
        pairs, edges = trimesh.graph.face_adjacency(faces=faces, return_edges=True)
        return cls(faces, np.asarray(pairs, np.int64), np.asarray(edges, np.int64))


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float64, square metres: (v1 - v0) x (v2 - v0), twice the area along the outward
    normal of each counter-clockwise face."""
    corners = vertices[faces]
    return np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])


def vertex_normals(
    vertices: np.ndarray, faces: np.ndarray, face_n: np.ndarray | None = None
) -> np.ndarray:
    """Area-weighted unit vertex normals: (V, 3) float64 (outward for counter-clockwise faces).

    face_n: (F, 3) ``face_normals`` if already computed. Written with bincount rather than a
    trimesh.Trimesh because it runs every iteration on new vertex positions and a Trimesh
    object would rebuild its caches each time.
    """
    if face_n is None:
        face_n = face_normals(vertices, faces)
    n = len(vertices)
    out = np.empty((n, 3))
    for k in range(3):
        out[:, k] = np.bincount(faces.ravel(), np.repeat(face_n[:, k], 3), minlength=n)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(norm > 0.0, norm, 1.0)


def contour_generator_vertices(
    vertices: np.ndarray,
    topology: MeshTopology,
    camera: Camera,
    face_n: np.ndarray | None = None,
) -> np.ndarray:
    """Vertices of the edges between a front- and a back-facing triangle seen from ``camera``.

    vertices: (V, 3) float64, metres, world. face_n: (F, 3) ``face_normals`` if already
    computed. Returns (N,) int64 sorted unique indices. A face faces the camera when its
    (counter-clockwise) normal points towards the optical centre C: n . (X_0 - C) < 0.
    """
    if face_n is None:
        face_n = face_normals(vertices, topology.faces)
    first = vertices[topology.faces[:, 0]]
    front = np.einsum("fk,fk->f", face_n, first - camera.center) < 0.0
    flips = front[topology.edge_faces[:, 0]] != front[topology.edge_faces[:, 1]]
    return np.unique(topology.edge_vertices[flips])


def silhouette_vertices(
    vertices: np.ndarray,
    normals: np.ndarray,
    candidates: np.ndarray,
    camera: Camera,
    renderer: SceneRenderer,
    *,
    probe_px: float = SILHOUETTE_PROBE_PX,
    occluded: np.ndarray | None = None,
) -> np.ndarray:
    """The candidates that lie on the outer silhouette of the mesh in ``camera``.

    vertices, normals: (V, 3) float64 (metres, world; unit). candidates: (N,) int64 (e.g.
    ``contour_generator_vertices``). renderer: a SceneRenderer holding this mesh (only).
    probe_px: pixels. occluded: (H, W) bool or None; a vertex whose probe pixel is occluded
    (another person there) is dropped: its silhouette is not observed.
    Returns (M,) int64, a subset of candidates: projected inside the image, in front of the
    camera, and with the probe ray (probe_px pixels outside along the image-plane normal)
    missing the mesh.
    """
    centre = camera.center
    points = vertices[candidates]
    pixels, depth = camera.project_with_depth(points)
    inside = (
        (depth > 0.0)
        & (pixels[:, 0] >= -0.5)
        & (pixels[:, 0] <= camera.width - 0.5)
        & (pixels[:, 1] >= -0.5)
        & (pixels[:, 1] <= camera.height - 0.5)
    )
    ray = points - centre
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    n = normals[candidates]
    perp = n - np.einsum("nk,nk->n", n, ray)[:, None] * ray
    perp_norm = np.linalg.norm(perp, axis=1)
    keep = np.flatnonzero(inside & (perp_norm > MIN_NORMAL_PERP))
    if keep.size == 0:
        return np.zeros(0, dtype=np.int64)
    focal = 0.5 * (camera.K[0, 0] + camera.K[1, 1])
    step = probe_px * depth[keep] / focal  # metres at the vertex's depth per probe_px pixels
    probe = points[keep] + (step / perp_norm[keep])[:, None] * perp[keep]
    hits = renderer.intersect(np.broadcast_to(centre, probe.shape), probe - centre)
    on_silhouette = ~np.isfinite(hits["t"])
    if occluded is not None:
        probe_px_xy = np.rint(camera.project(probe[on_silhouette])).astype(np.int64)
        x = np.clip(probe_px_xy[:, 0], 0, camera.width - 1)
        y = np.clip(probe_px_xy[:, 1], 0, camera.height - 1)
        on_silhouette[np.flatnonzero(on_silhouette)[occluded[y, x]]] = False
    return candidates[keep[on_silhouette]]


# ---------------------------------------------------------------------------- image side


def subpixel_contour(silhouette: np.ndarray, occluded: np.ndarray | None = None) -> np.ndarray:
    """Boundary points of a mask: midpoints of the pixel edges between inside and outside.

    silhouette: (H, W) bool. occluded: (H, W) bool or None; edges whose outside pixel is
    occluded are left out. Returns (N, 2) float64 pixel coordinates (x, y), pixel centres at
    integers (so midpoints sit on half-integers along one axis). The image border is not a
    boundary (the silhouette is cut there, not ended).
    """
    mask = np.asarray(silhouette, dtype=bool)
    if mask.ndim != 2:
        raise SurfaceRefinementError(f"silhouette: expected shape (H, W), got {mask.shape}")
    if occluded is not None and np.shape(occluded) != mask.shape:
        raise SurfaceRefinementError(
            f"occluded: expected shape {mask.shape}, got {np.shape(occluded)}"
        )
    if not mask.any():
        return np.zeros((0, 2))
    # Work on the silhouette's bounding box grown by one pixel (a person covers a small part
    # of the image; cv2.boundingRect finds the box in one pass).
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    x0, y0 = max(x - 1, 0), max(y - 1, 0)
    x1, y1 = min(x + w + 1, mask.shape[1]), min(y + h + 1, mask.shape[0])
    mask = mask[y0:y1, x0:x1]
    free = ~mask if occluded is None else ~mask & ~np.asarray(occluded, bool)[y0:y1, x0:x1]
    points = []
    # horizontal neighbours (y, x) - (y, x + 1)
    yy, xx = np.nonzero((mask[:, :-1] & free[:, 1:]) | (free[:, :-1] & mask[:, 1:]))
    points.append(np.stack([xx + (x0 + 0.5), yy + float(y0)], axis=1))
    # vertical neighbours (y, x) - (y + 1, x)
    yy, xx = np.nonzero((mask[:-1, :] & free[1:, :]) | (free[:-1, :] & mask[1:, :]))
    points.append(np.stack([xx + float(x0), yy + (y0 + 0.5)], axis=1))
    return np.concatenate(points)


def match_contours(
    vertices: np.ndarray,
    vertex_ids: np.ndarray,
    camera: Camera,
    contour_tree: cKDTree,
    contour_points: np.ndarray,
    search_px: float,
    *,
    fit_points: int = CONTOUR_FIT_POINTS,
) -> ContourMatches:
    """Closest image contour point of each model contour vertex (paper Sec. 4.1.1, 4.2).

    vertices: (V, 3) float64, metres, world. vertex_ids: (N,) int64 model contour vertices.
    contour_tree: cKDTree of contour_points (M, 2) float64 distorted pixels (subpixel_contour).
    search_px: pixels; vertices with no image contour point this close get no match.
    fit_points: the closest point is taken on the line fitted (principal axis) through this many
        nearest contour points, those within CONTOUR_FIT_RADIUS_PX of the nearest one; 1 takes
        the nearest contour point itself. Contour points are one pixel apart, so the nearest
        one is off the foot of the perpendicular by up to half a pixel along the contour, and
        its pixel-quantised position scatters across it; the local line removes the first and
        averages the second.
    """
    if vertex_ids.size == 0 or contour_points.shape[0] == 0:
        return ContourMatches(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0))
    pixels = camera.project(vertices[vertex_ids])
    k = max(1, min(int(fit_points), contour_points.shape[0]))
    distance, index = contour_tree.query(pixels, k=k, distance_upper_bound=search_px)
    if k == 1:
        distance, index = distance[:, None], index[:, None]
    found = np.isfinite(distance[:, 0])
    pixels, distance, index = pixels[found], distance[found], index[found]
    if k == 1:
        return ContourMatches(vertex_ids[found], contour_points[index[:, 0]], distance[:, 0])
    use = distance <= distance[:, :1] + CONTOUR_FIT_RADIUS_PX  # (N, k), column 0 always
    neighbours = contour_points[np.where(use, index, index[:, :1])]  # (N, k, 2)
    weight = use.astype(np.float64)
    count = weight.sum(axis=1)
    mean = np.einsum("nk,nkd->nd", weight, neighbours) / count[:, None]
    centred = (neighbours - mean[:, None, :]) * weight[:, :, None]
    cov = np.einsum("nka,nkb->nab", centred, centred)
    # principal axis of the 2 x 2 covariance in closed form: angle 1/2 atan2(2 c_xy, c_xx - c_yy)
    angle = 0.5 * np.arctan2(2.0 * cov[:, 0, 1], cov[:, 0, 0] - cov[:, 1, 1])
    tangent = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    along = np.einsum("nd,nd->n", pixels - mean, tangent)
    closest = mean + along[:, None] * tangent
    # Too few points to define a line: keep the nearest point.
    closest = np.where((count >= 3)[:, None], closest, contour_points[index[:, 0]])
    return ContourMatches(vertex_ids[found], closest, np.linalg.norm(closest - pixels, axis=1))


def image_constraints(
    camera: Camera, vertex: np.ndarray, weight_at: np.ndarray, image_px: np.ndarray
) -> ImageConstraints:
    """The two rows of eq. (11) per correspondence, weighted per pixel (module docstring).

    camera: the view. vertex: (N,) int64. weight_at: (N, 3) float64, metres, world: the
    positions whose depth w_0 sets the weight 1/w_0 (the original vertex positions V^p).
    image_px: (N, 2) float64 distorted pixels x_i; undistorted to ideal pinhole pixels here.
    Correspondences whose point has no undistortion (beyond the lens model's turning point) or
    whose vertex is behind the camera are dropped.
    """
    vertex = np.asarray(vertex, dtype=np.int64)
    weight_at = np.asarray(weight_at, dtype=np.float64)
    image_px = np.asarray(image_px, dtype=np.float64)
    n = vertex.shape[0]
    if weight_at.shape != (n, 3) or image_px.shape != (n, 2):
        raise SurfaceRefinementError(
            f"image_constraints: expected weight_at ({n}, 3) and image_px ({n}, 2), got "
            f"{weight_at.shape} and {image_px.shape}"
        )
    if n:
        normalised = camera.pixels_to_normalized(image_px, strict=False)
        (fx, skew, cx), (_, fy, cy) = camera.K[0], camera.K[1]
        ideal = np.stack(
            [fx * normalised[:, 0] + skew * normalised[:, 1] + cx, fy * normalised[:, 1] + cy],
            axis=1,
        )
    else:
        ideal = np.zeros((0, 2))
    P = camera.projection_matrix
    N, T = P[:, :3], P[:, 3]
    depth = weight_at @ N[2] + T[2]
    ok = np.all(np.isfinite(ideal), axis=1) & (depth > 0.0)
    ideal, depth, vertex = ideal[ok], depth[ok], vertex[ok]
    coefficients = N[None, :2, :] - ideal[:, :, None] * N[None, 2:3, :]
    rhs = -T[None, :2] + ideal * T[2]
    return ImageConstraints(vertex, coefficients, rhs, 1.0 / depth)


# ---------------------------------------------------------------------------- linear system


@dataclass(eq=False)
class LaplacianSystem:
    """The normal equations of eq. (10) for one frame: Q = s^2 (L^T L + eps I) is fixed, the
    constraint blocks change per iteration.

    laplacian: (V, V) sparse L, dimensionless. unit_m: LAPLACIAN_UNIT_M (s = 1 / unit_m).
    solver: "pcg" or "splu" (module docstring). Solutions are displacements D (V, 3), metres.
    pcg_iterations: conjugate-gradient iterations of each "pcg" solve so far.
    normals: (V, 3) unit vertex normals of V^p, or None. Given, the displacements are
    restricted to them, D_i = h_i n_i (``SurfaceRefinementSettings.displacement = "normal"``):
    with N the 3V x V matrix of the normals the system becomes N^T (Q (x) I_3 + B) N h =
    N^T rhs, i.e. (sum_k diag(n_k) Q diag(n_k) + diag(n_i^T B_i n_i)) h = (n_i . rhs_i), a
    V x V system of Q's pattern; eq. (10) itself is unchanged, only its unknowns are fewer.

    "pcg" preconditioner: M = (Q + diag(beta)) (x) I_3 with beta_i = trace(B_i) / 3, the
    isotropic part of vertex i's constraint block B_i, so that M has the same V x V matrix for
    x, y and z (one factorisation, three right-hand sides per solve). It is factorised at the
    frame's first solve and kept for the later ones (their correspondences differ little).
    Plain Q as preconditioner needs 170-360 iterations (the constraints dominate the smooth
    modes, where Q is weakest); with beta 3-10 at PCG_RTOL.
    """

    laplacian: sp.spmatrix
    unit_m: float = LAPLACIAN_UNIT_M
    solver: Literal["pcg", "splu"] = DEFAULT_SOLVER
    anchor: float = ANCHOR_WEIGHT
    normals: np.ndarray | None = None
    pcg_iterations: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.solver not in ("pcg", "splu"):
            raise SurfaceRefinementError(f"solver: expected 'pcg' or 'splu', got {self.solver!r}")
        L = sp.csr_matrix(self.laplacian, dtype=np.float64)
        if L.ndim != 2 or L.shape[0] != L.shape[1]:
            raise SurfaceRefinementError(f"laplacian: expected shape (V, V), got {L.shape}")
        n = L.shape[0]
        self.n = n
        self.Q = ((L.T @ L + self.anchor * sp.identity(n)) / self.unit_m**2).tocsc()
        self._preconditioner: spla.SuperLU | None = None
        self._previous = np.zeros((n, 3))
        if self.normals is not None:
            normals = np.asarray(self.normals, dtype=np.float64)
            if normals.shape != (n, 3):
                raise SurfaceRefinementError(
                    f"normals: expected shape ({n}, 3), got {normals.shape}"
                )
            self.normals = normals
            self.Qn = sum(  # type: ignore[union-attr]  # sum starts at 0
                sp.diags(normals[:, k]) @ self.Q @ sp.diags(normals[:, k]) for k in range(3)
            ).tocsc()
            self._previous_h = np.zeros(n)

    def solve(self, blocks: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Solve (Q (x) I_3 + blockdiag(blocks)) D = rhs.

        blocks: (V, 3, 3) float64, 1/m^2 (alpha C^T W C per vertex). rhs: (V, 3) float64, 1/m.
        Returns D: (V, 3) float64, metres.
        """
        n = self.n
        if blocks.shape != (n, 3, 3) or rhs.shape != (n, 3):
            raise SurfaceRefinementError(
                f"LaplacianSystem.solve: expected blocks ({n}, 3, 3) and rhs ({n}, 3), got "
                f"{blocks.shape} and {rhs.shape}"
            )
        with _single_threaded_blas():
            if self.normals is not None:
                solution = self._solve_normal(blocks, rhs)
            elif self.solver == "splu":
                matrix = self.full_matrix(blocks)
                solution = _symmetric_lu(matrix).solve(rhs.ravel()).reshape(n, 3)
            else:
                solution = self._solve_pcg(blocks, rhs)
        self._previous = solution
        return solution

    def full_matrix(self, blocks: np.ndarray) -> sp.csc_matrix:
        """The 3V x 3V matrix (interleaved x, y, z per vertex), CSC."""
        n = self.n
        rows = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, :, None]).repeat(3, axis=2)
        cols = np.swapaxes(rows, 1, 2)
        block_matrix = sp.csc_matrix(
            (blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 3 * n)
        )
        return (sp.kron(self.Q, sp.identity(3), format="csc") + block_matrix).tocsc()

    def _solve_normal(self, blocks: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """D = h n for the V x V system of the class docstring (``normals`` given)."""
        n_ = self.normals
        assert n_ is not None  # only called with normals
        stiffness = np.einsum("va,vab,vb->v", n_, blocks, n_)
        matrix = (self.Qn + sp.diags(stiffness)).tocsc()
        b = np.einsum("va,va->v", n_, rhs)
        if self.solver == "splu":
            h = _symmetric_lu(matrix).solve(b)
        else:
            if self._preconditioner is None:
                self._preconditioner = _symmetric_lu(matrix)
            lu = self._preconditioner
            count = [0]

            def callback(_: np.ndarray) -> None:
                count[0] += 1

            h, info = spla.cg(
                matrix, b, x0=self._previous_h, rtol=PCG_RTOL, atol=0.0,
                maxiter=PCG_MAX_ITERATIONS, callback=callback,
                M=spla.LinearOperator(matrix.shape, matvec=lu.solve, dtype=np.float64),
            )  # fmt: skip
            self.pcg_iterations.append(count[0])
            if info < 0:
                raise SurfaceRefinementError(f"conjugate gradients broke down (info {info})")
        self._previous_h = h
        return h[:, None] * n_

    def _solve_pcg(self, blocks: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        n, Q = self.n, self.Q
        if self._preconditioner is None:
            beta = np.trace(blocks, axis1=1, axis2=2) / 3.0
            self._preconditioner = _symmetric_lu((Q + sp.diags(beta)).tocsc())
        lu = self._preconditioner

        def matvec(x: np.ndarray) -> np.ndarray:
            d = x.reshape(n, 3)
            return (Q @ d + np.einsum("vab,vb->va", blocks, d)).ravel()

        def precondition(x: np.ndarray) -> np.ndarray:
            return lu.solve(x.reshape(n, 3)).ravel()

        shape = (3 * n, 3 * n)
        count = [0]

        def callback(_: np.ndarray) -> None:
            count[0] += 1

        solution, info = spla.cg(
            spla.LinearOperator(shape, matvec=matvec, dtype=np.float64),
            rhs.ravel(),
            x0=self._previous.ravel(),
            rtol=PCG_RTOL,
            atol=0.0,
            maxiter=PCG_MAX_ITERATIONS,
            M=spla.LinearOperator(shape, matvec=precondition, dtype=np.float64),
            callback=callback,
        )
        self.pcg_iterations.append(count[0])
        if info < 0:
            raise SurfaceRefinementError(f"conjugate gradients broke down (info {info})")
        return solution.reshape(n, 3)


def _symmetric_lu(matrix: sp.csc_matrix) -> spla.SuperLU:
    """SuperLU factor of a symmetric positive definite matrix: a symmetric fill-reducing
    ordering (minimum degree on A^T + A) and no pivoting, which keep the factor as sparse as a
    Cholesky factor (partial pivoting would undo the ordering)."""
    return spla.splu(
        matrix,
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


def constraint_blocks(
    constraints: ImageConstraints, vertices_p: np.ndarray, alpha: float
) -> tuple[np.ndarray, np.ndarray]:
    """The constraint part of the normal equations of eq. (10) for D = V^r - V^p.

    Returns (blocks (V, 3, 3) float64, 1/m^2: alpha sum w^2 c c^T per vertex; rhs (V, 3)
    float64, 1/m: alpha sum w^2 c (b - c . V^p)), summed over the rows c of each vertex.
    """
    n = vertices_p.shape[0]
    c = constraints.coefficients * constraints.weight[:, None, None]  # (N, 2, 3) px / m
    b = constraints.rhs * constraints.weight[:, None]  # (N, 2) px
    residual = b - np.einsum("nlk,nk->nl", c, vertices_p[constraints.vertex])
    outer = alpha * np.einsum("nla,nlb->nab", c, c)
    vector = alpha * np.einsum("nla,nl->na", c, residual)
    blocks = np.zeros((n, 9))
    rhs = np.zeros((n, 3))
    for k in range(9):
        blocks[:, k] = np.bincount(constraints.vertex, outer.reshape(-1, 9)[:, k], minlength=n)
    for k in range(3):
        rhs[:, k] = np.bincount(constraints.vertex, vector[:, k], minlength=n)
    return blocks.reshape(n, 3, 3), rhs


# ---------------------------------------------------------------------------- driver


def _check_observations(observations: Sequence[ViewObservation]) -> list[ViewObservation]:
    observations = list(observations)
    for i, obs in enumerate(observations):
        if not isinstance(obs, ViewObservation):
            raise SurfaceRefinementError(
                f"observations[{i}]: expected a ViewObservation, got {type(obs).__name__}"
            )
        shape = (obs.camera.height, obs.camera.width)
        if obs.silhouette.shape != shape:
            raise SurfaceRefinementError(
                f"observations[{i}] ({obs.camera.name!r}): silhouette shape "
                f"{obs.silhouette.shape}, expected {shape}"
            )
    return observations


def _correspondences(
    vertices: np.ndarray,
    topology: MeshTopology,
    renderer: SceneRenderer,
    views: list[tuple[ViewObservation, np.ndarray, cKDTree]],
    search_px: float,
) -> list[ContourMatches]:
    """Contour matches of the mesh ``vertices`` in every view."""
    renderer.update([RenderMesh(vertices, topology.faces, person_id=1)])
    face_n = face_normals(vertices, topology.faces)
    normals = vertex_normals(vertices, topology.faces, face_n)
    out = []
    for obs, points, tree in views:
        candidates = contour_generator_vertices(vertices, topology, obs.camera, face_n)
        on_silhouette = silhouette_vertices(
            vertices, normals, candidates, obs.camera, renderer, occluded=obs.occluded
        )
        out.append(match_contours(vertices, on_silhouette, obs.camera, tree, points, search_px))
    return out


def _mean_distance(matches: list[ContourMatches]) -> float:
    distances = np.concatenate([m.distance_px for m in matches]) if matches else np.zeros(0)
    return float(distances.mean()) if distances.size else 0.0


def refine_surface(
    vertices_p: np.ndarray,
    faces: np.ndarray,
    observations: Sequence[ViewObservation],
    *,
    settings: SurfaceRefinementSettings = SurfaceRefinementSettings(),
    laplacian: sp.spmatrix | None = None,
    topology: MeshTopology | None = None,
    solver: Literal["pcg", "splu"] = DEFAULT_SOLVER,
    laplacian_unit_m: float = LAPLACIAN_UNIT_M,
) -> RefinementResult:
    """Refine the skinned surface to the silhouettes (paper Sec. 4.2, eq. (10)-(11)).

    vertices_p: (V, 3) float64, metres, world: V^p, the skinned surface of this frame.
    faces: (F, 3) int, counter-clockwise seen from outside.
    observations: one ViewObservation per camera (silhouette, optional occlusion mask).
    settings: iterations (8), alpha (0.5), blend_lambda (0.1), contour_search_px (20 px).
    laplacian: (V, V) sparse cotangent Laplacian; default ``cotangent_laplacian(V^p, faces)``,
        the differential coordinates of the surface being refined, as in the paper ("the
        previous mesh" S^p). A caller may pass the template's, computed once per person.
    topology: MeshTopology.of(faces), computed here when not given (pass it to save the time).
    solver: "pcg" (default) or "splu"; laplacian_unit_m: see LAPLACIAN_UNIT_M.

    Each of the ``settings.iterations`` deformations recomputes the correspondences on the
    current V^r. With ``iterate_from = "previous"`` (default) it then deforms the current V^r:
    the Laplacian term and the weights 1/w_0 refer to it, so the deformations add up; with
    "skinned" it solves eq. (10) anew from V^p. ``displacement = "normal"`` (default) moves
    every vertex along its normal of V^p only. See the module docstring. Returns a
    RefinementResult.
    """
    vertices_p, faces = check_mesh(vertices_p, faces)
    observations = _check_observations(observations)
    if not settings.enabled or settings.iterations == 0:
        empty = np.zeros(0)
        return RefinementResult(
            vertices_p.copy(), vertices_p.copy(), empty, np.zeros(0, dtype=np.int64)
        )
    laplacian, topology = _checked_operators(vertices_p, faces, laplacian, topology)
    views = _contour_views(observations)
    normals = None
    if settings.displacement == "normal":
        normals = vertex_normals(vertices_p, faces)
    system = LaplacianSystem(laplacian, unit_m=laplacian_unit_m, solver=solver, normals=normals)
    refined, residuals, counts = _deform(vertices_p, system, views, topology, settings)

    lam = settings.blend_lambda
    blended = lam * refined + (1.0 - lam) * vertices_p
    return RefinementResult(
        blended, refined, np.asarray(residuals), np.asarray(counts, dtype=np.int64)
    )


def _checked_operators(
    vertices_p: np.ndarray,
    faces: np.ndarray,
    laplacian: sp.spmatrix | None,
    topology: MeshTopology | None,
) -> tuple[sp.spmatrix, MeshTopology]:
    """The (V, V) cotangent Laplacian of V^p (unless given) and the mesh topology of faces
    (unless given), checked against the mesh."""
    n = vertices_p.shape[0]
    if laplacian is None:
        laplacian = cotangent_laplacian(vertices_p, faces)
    elif laplacian.shape != (n, n):
        raise SurfaceRefinementError(f"laplacian: expected shape ({n}, {n}), got {laplacian.shape}")
    if topology is None:
        topology = MeshTopology.of(faces)
    elif topology.faces.shape != faces.shape or not np.array_equal(topology.faces, faces):
        raise SurfaceRefinementError("topology: built for other faces")
    return laplacian, topology


def _contour_views(
    observations: list[ViewObservation],
) -> list[tuple[ViewObservation, np.ndarray, cKDTree]]:
    """The views whose silhouette has a contour: (observation, sub-pixel contour points
    (M, 2) pixels, their k-d tree)."""
    views = []
    for obs in observations:
        points = subpixel_contour(obs.silhouette, obs.occluded)
        if points.shape[0]:
            views.append((obs, points, cKDTree(points)))
    return views


def _deform(
    vertices_p: np.ndarray,
    system: LaplacianSystem,
    views: list[tuple[ViewObservation, np.ndarray, cKDTree]],
    topology: MeshTopology,
    settings: SurfaceRefinementSettings,
) -> tuple[np.ndarray, list[float], list[int]]:
    """The ``settings.iterations`` deformations of eq. (10): contour correspondences on the
    current surface, their image constraints (eq. (11)) and one Laplacian solve each.

    vertices_p: (V, 3) metres. Returns (V^r (V, 3) metres, the mean contour distance in
    pixels before every deformation and after the last, the constraints of every solve).
    """
    renderer = SceneRenderer([])
    refined = vertices_p.copy()
    residuals = []
    counts = []
    matches = _correspondences(refined, topology, renderer, views, settings.contour_search_px)
    for _ in range(settings.iterations):
        residuals.append(_mean_distance(matches))
        base = refined if settings.iterate_from == "previous" else vertices_p
        constraints = ImageConstraints.concatenate(
            [
                image_constraints(obs.camera, m.vertex, base[m.vertex], m.image_px)
                for (obs, _, _), m in zip(views, matches, strict=True)
            ]
        )
        counts.append(len(constraints))
        blocks, rhs = constraint_blocks(constraints, base, settings.alpha)
        refined = base + system.solve(blocks, rhs)
        matches = _correspondences(refined, topology, renderer, views, settings.contour_search_px)
    residuals.append(_mean_distance(matches))
    return refined, residuals, counts
