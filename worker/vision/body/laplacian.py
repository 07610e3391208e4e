"""Cotangent Laplacian and vertex areas of a triangle mesh (Botsch & Sorkine [55]; Meyer et al.,
"Discrete differential-geometry operators for triangulated 2-manifolds", 2003).

Used by automatic skinning weights (bone heat, Baran & Popovic [51]) and by the surface
refinement of paper Sec. 4.2, eq. (10).

Sign convention, written once here: ``L`` is the positive semi-definite cotangent matrix
(``L = -Delta``, the stiffness matrix of linear finite elements):

    L_ij = -1/2 (cot a_ij + cot b_ij)   for an edge ij, a_ij and b_ij the angles opposite it,
    L_ii = -sum_{j != i} L_ij,

so rows sum to zero, ``f^T L f = 1/2 sum_edges (cot a + cot b)(f_i - f_j)^2 >= 0`` and, with the
lumped mass matrix M of vertex areas, ``M^-1 L x ~ 2 H n`` (mean-curvature normal, H = 1/r on a
sphere of radius r, n the outward normal).

scipy.sparse assembles the matrix; the per-triangle cotangents are a few numpy lines (no
library in the project computes them for arbitrary (V, F) arrays without building a mesh
object, and we need our own handling of degenerate triangles).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp

#: A triangle whose doubled area is below this fraction of its longest squared edge is treated
#: as degenerate (zero area): it adds nothing to L and nothing to vertex areas (dimensionless).
DEGENERATE_AREA_REL = 1e-12

#: Largest |cot| kept per triangle (dimensionless; cot(0.0006 deg) ~ 1e5). A sliver's three
#: cotangents are scaled down together so that the largest is this, which keeps the triangle's
#: 3x3 contribution positive semi-definite (a per-entry clip would not).
COT_MAX = 1e5

AreaKind = Literal["voronoi", "barycentric"]

#: Vertex-area discretisation used by default: mixed Voronoi of Meyer et al. 2003.
DEFAULT_AREA_KIND: AreaKind = "voronoi"


class MeshShapeError(ValueError):
    """Vertices or faces have the wrong shape, type, or index range."""


def check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh and return it as (float64, int64) arrays.

    vertices: (V, 3) finite, metres. faces: (F, 3) integer indices into vertices.
    Raises MeshShapeError naming the actual and expected shape or the bad index.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshShapeError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise MeshShapeError("vertices: contains non-finite coordinates")
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshShapeError(f"faces: expected shape (F, 3), got {faces.shape}")
    if faces.size and not np.issubdtype(faces.dtype, np.integer):
        raise MeshShapeError(f"faces: expected an integer dtype, got {faces.dtype}")
    faces = faces.astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= vertices.shape[0]):
        raise MeshShapeError(
            f"faces: indices must lie in [0, {vertices.shape[0]}), "
            f"got [{faces.min()}, {faces.max()}]"
        )
    return vertices, faces


def _triangle_geometry(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per face: cot of each corner angle (F, 3), doubled area (F,), squared lengths of the
    edges opposite each corner (F, 3), and a degenerate mask (F,)."""
    corners = vertices[faces]  # (F, 3 corners, 3 xyz)
    # Edge vectors leaving corner k towards the next two corners.
    to_next = np.roll(corners, -1, axis=1) - corners
    to_prev = np.roll(corners, 1, axis=1) - corners
    dots = np.einsum("fkd,fkd->fk", to_next, to_prev)
    double_area = np.linalg.norm(np.cross(to_next[:, 0], to_prev[:, 0]), axis=1)
    opposite_sq = np.einsum("fkd,fkd->fk", to_next, to_next)[:, [1, 2, 0]]
    degenerate = double_area <= DEGENERATE_AREA_REL * opposite_sq.max(axis=1)
    safe = np.where(degenerate, 1.0, double_area)
    cot = np.where(degenerate[:, None], 0.0, dots / safe[:, None])
    return cot, double_area, opposite_sq, degenerate


def face_cotangents(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Cotangent of the angle at each corner of each face, as used in L.

    vertices: (V, 3) metres; faces: (F, 3). Returns (F, 3) float64, dimensionless; column k is
    the corner faces[:, k]. Degenerate faces give zeros; slivers are scaled to |cot| <= COT_MAX.
    """
    vertices, faces = check_mesh(vertices, faces)
    cot, _, _, _ = _triangle_geometry(vertices, faces)
    largest = np.abs(cot).max(axis=1, initial=0.0)
    scale = np.minimum(1.0, COT_MAX / np.maximum(largest, 1.0))
    return cot * scale[:, None]


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Positive semi-definite cotangent Laplacian (Botsch & Sorkine [55]; see module doc).

    vertices: (V, 3) float64, metres; faces: (F, 3) int. Returns a (V, V) float64 CSR matrix,
    symmetric, rows summing to zero, dimensionless (scale-invariant). Vertices in no face give
    empty rows.
    """
    vertices, faces = check_mesh(vertices, faces)
    cot = face_cotangents(vertices, faces)
    # Corner k's angle is opposite the edge (k+1, k+2).
    a = faces[:, [1, 2, 0]].ravel()
    b = faces[:, [2, 0, 1]].ravel()
    w = 0.5 * cot.ravel()
    n = vertices.shape[0]
    rows = np.concatenate([a, b, a, b])
    cols = np.concatenate([b, a, a, b])
    vals = np.concatenate([-w, -w, w, w])
    lap = sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
    lap.sum_duplicates()
    return lap


def vertex_areas(
    vertices: np.ndarray, faces: np.ndarray, kind: AreaKind = DEFAULT_AREA_KIND
) -> np.ndarray:
    """Area associated with each vertex; the areas sum to the surface area.

    kind "barycentric": a third of each incident triangle. kind "voronoi": the mixed Voronoi
    area of Meyer et al. 2003 (Voronoi cell for non-obtuse triangles, A/2 at an obtuse corner
    and A/4 at the other two). vertices: (V, 3) metres; faces: (F, 3).
    Returns (V,) float64, square metres; zero for vertices in no (non-degenerate) face.
    """
    vertices, faces = check_mesh(vertices, faces)
    cot, double_area, opposite_sq, degenerate = _triangle_geometry(vertices, faces)
    area = np.where(degenerate, 0.0, 0.5 * double_area)
    if kind == "barycentric":
        per_corner = np.repeat(area[:, None] / 3.0, 3, axis=1)
    elif kind == "voronoi":
        # Corner k's Voronoi part: (|e_k,k+1|^2 cot_{k+2} + |e_k,k+2|^2 cot_{k+1}) / 8, where the
        # edge (k, k+1) is opposite corner k+2.
        voronoi = (
            opposite_sq[:, [2, 0, 1]] * cot[:, [2, 0, 1]]
            + opposite_sq[:, [1, 2, 0]] * cot[:, [1, 2, 0]]
        ) / 8.0
        obtuse = cot < 0.0
        any_obtuse = obtuse.any(axis=1, keepdims=True)
        per_corner = np.where(any_obtuse, np.where(obtuse, 0.5, 0.25) * area[:, None], voronoi)
    else:
        raise ValueError(f"kind: expected 'voronoi' or 'barycentric', got {kind!r}")
    return np.bincount(faces.ravel(), weights=per_corner.ravel(), minlength=vertices.shape[0])


def mass_matrix(
    vertices: np.ndarray, faces: np.ndarray, kind: AreaKind = DEFAULT_AREA_KIND
) -> sp.csr_matrix:
    """Lumped (diagonal) mass matrix of vertex areas; see vertex_areas.

    Returns a (V, V) float64 CSR diagonal matrix, square metres.
    """
    return sp.diags(vertex_areas(vertices, faces, kind), format="csr")
