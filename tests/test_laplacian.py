"""Cotangent Laplacian and vertex areas (Botsch & Sorkine [55]; Meyer et al. 2003)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.spatial import Delaunay

from worker.vision.body.laplacian import (
    COT_MAX,
    MeshShapeError,
    cotangent_laplacian,
    face_cotangents,
    mass_matrix,
    vertex_areas,
)

# Tolerances, all in one place.
EXACT_TOL = 1e-12  # symmetry, row sums, closed-form cotangents (dimensionless)
PSD_TOL = 1e-10  # smallest eigenvalue may be this far below zero (round-off)
LINEAR_PRECISION_TOL = 1e-11  # |L f| at interior vertices for linear f on a flat mesh
AREA_REL_TOL = 1e-12  # vertex areas sum to the surface area
SPHERE_CURVATURE_REL_TOL = 0.02  # |M^-1 L x - 2 H n| / (2 H) on an icosphere, Voronoi areas
SPHERE_RADIUS_M = 2.0


def icosphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_RADIUS_M)


def flat_mesh(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Delaunay triangulation of a jittered grid in the plane z = 0.3 m, tilted.

    Returns vertices (V, 3) metres, faces (F, 3), interior (V,) bool.
    """
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, 12)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    border = (xy == 0.0).any(axis=1) | (xy == 1.0).any(axis=1)
    xy[~border] += rng.uniform(-0.03, 0.03, size=(int((~border).sum()), 2))
    faces = Delaunay(xy).simplices
    vertices = np.column_stack([xy, 0.3 + 0.5 * xy[:, 0] - 0.2 * xy[:, 1]])  # a tilted plane
    return vertices, faces, ~border


def assert_laplacian_invariants(lap: sp.csr_matrix) -> np.ndarray:
    """Symmetric, zero row sums, positive semi-definite. Returns the eigenvalues, ascending."""
    dense = lap.toarray()
    scale = np.abs(dense).max()
    assert np.all(np.isfinite(dense))
    np.testing.assert_allclose(dense, dense.T, rtol=0.0, atol=EXACT_TOL * scale)
    np.testing.assert_allclose(dense.sum(axis=1), 0.0, rtol=0.0, atol=EXACT_TOL * scale)
    eigenvalues = np.linalg.eigvalsh(dense)
    assert eigenvalues[0] > -PSD_TOL * scale
    return eigenvalues


def test_closed_mesh_is_symmetric_zero_row_sum_psd() -> None:
    mesh = icosphere()
    lap = cotangent_laplacian(mesh.vertices, mesh.faces)
    assert isinstance(lap, sp.csr_matrix) and lap.shape == (len(mesh.vertices),) * 2
    eigenvalues = assert_laplacian_invariants(lap)
    # Off-diagonal entries only on edges; the null space of a connected mesh is the constants.
    assert lap.nnz == len(mesh.vertices) + 2 * len(mesh.edges_unique)
    assert eigenvalues[1] > 1e-3  # one zero eigenvalue only


def test_irregular_mesh_with_obtuse_triangles_is_psd() -> None:
    rng = np.random.default_rng(1)
    mesh = icosphere()
    vertices = mesh.vertices + rng.normal(scale=0.05, size=mesh.vertices.shape)
    cot = face_cotangents(vertices, mesh.faces)
    assert (cot < 0).any()  # obtuse angles present
    assert_laplacian_invariants(cotangent_laplacian(vertices, mesh.faces))


def test_cotangents_of_a_known_triangle() -> None:
    """3-4-5 right triangle: 90 deg at the origin, cot = 3/4 at (3, 0), 4/3 at (0, 4)."""
    vertices = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    faces = np.array([[0, 1, 2]])
    np.testing.assert_allclose(
        face_cotangents(vertices, faces), [[0.0, 3 / 4, 4 / 3]], atol=EXACT_TOL
    )
    lap = cotangent_laplacian(vertices, faces).toarray()
    # Edge (1, 2) is opposite the right angle: cot 90 = 0.
    np.testing.assert_allclose(lap[1, 2], 0.0, atol=EXACT_TOL)
    np.testing.assert_allclose(lap[0, 2], -0.5 * 3 / 4, atol=EXACT_TOL)  # opposite corner 1
    np.testing.assert_allclose(lap[0, 1], -0.5 * 4 / 3, atol=EXACT_TOL)  # opposite corner 2


def test_linear_functions_are_in_the_kernel_at_interior_vertices() -> None:
    vertices, faces, interior = flat_mesh()
    lap = cotangent_laplacian(vertices, faces)
    assert_laplacian_invariants(lap)
    rng = np.random.default_rng(2)
    for _ in range(3):
        a, b, c = rng.normal(size=3)
        f = a * vertices[:, 0] + b * vertices[:, 1] + c
        residual = lap @ f
        assert np.abs(residual[interior]).max() < LINEAR_PRECISION_TOL
        assert np.abs(residual[~interior]).max() > 1e-3  # boundary rows are not zero
    # Coordinates are linear on the plane too, so L x = 0 at interior vertices.
    assert np.abs((lap @ vertices)[interior]).max() < LINEAR_PRECISION_TOL


def test_sphere_mean_curvature_normal() -> None:
    """On a sphere of radius r: M^-1 L x ~ 2 H n with H = 1 / r, n outward."""
    mesh = icosphere()
    lap = cotangent_laplacian(mesh.vertices, mesh.faces)
    area = vertex_areas(mesh.vertices, mesh.faces, "voronoi")
    curvature_normal = (lap @ mesh.vertices) / area[:, None]
    expected = 2.0 / SPHERE_RADIUS_M * mesh.vertices / SPHERE_RADIUS_M
    error = np.linalg.norm(curvature_normal - expected, axis=1).max() / (2.0 / SPHERE_RADIUS_M)
    print(
        f"\nsphere r = {SPHERE_RADIUS_M} m, {len(mesh.vertices)} vertices: "
        f"max relative error of the mean-curvature normal {error:.2e}"
    )
    assert error < SPHERE_CURVATURE_REL_TOL


def test_scale_invariance() -> None:
    mesh = icosphere()
    lap = cotangent_laplacian(mesh.vertices, mesh.faces).toarray()
    scaled = cotangent_laplacian(mesh.vertices * 1e-3 + 5.0, mesh.faces).toarray()
    np.testing.assert_allclose(scaled, lap, rtol=0.0, atol=1e-9 * np.abs(lap).max())


@pytest.mark.parametrize("kind", ["voronoi", "barycentric"])
def test_vertex_areas_sum_to_surface_area(kind: str) -> None:
    rng = np.random.default_rng(3)
    mesh = icosphere()
    vertices = mesh.vertices + rng.normal(scale=0.05, size=mesh.vertices.shape)
    area = vertex_areas(vertices, mesh.faces, kind)
    assert np.all(area > 0)
    surface = trimesh.Trimesh(vertices, mesh.faces, process=False).area
    np.testing.assert_allclose(area.sum(), surface, rtol=AREA_REL_TOL)
    mass = mass_matrix(vertices, mesh.faces, kind)
    np.testing.assert_allclose(mass.diagonal(), area, rtol=0.0, atol=0.0)
    assert mass.nnz == len(vertices)


def test_degenerate_triangles_stay_finite_and_psd() -> None:
    """A zero-area triangle (collinear corners), a sliver, a repeated vertex, a lone vertex."""
    mesh = icosphere()
    vertices = mesh.vertices.copy()
    faces = mesh.faces.copy()
    a, b = faces[0, 0], faces[0, 1]
    mid = len(vertices)
    sliver = mid + 1
    lone = mid + 2
    vertices = np.vstack(
        [
            vertices,
            0.5 * (vertices[a] + vertices[b]),  # on the edge a-b: face (a, mid, b) has no area
            0.5 * (vertices[a] + vertices[b]) + 1e-9 * np.array([0.3, 0.1, 0.2]),
            [9.0, 9.0, 9.0],
        ]
    )
    faces = np.vstack([faces, [a, mid, b], [a, b, sliver], [a, a, b]])
    lap = cotangent_laplacian(vertices, faces)
    assert_laplacian_invariants(lap)
    assert np.abs(face_cotangents(vertices, faces)).max() <= COT_MAX
    dense = lap.toarray()
    assert not dense[mid].any() and not dense[lone].any()
    area = vertex_areas(vertices, faces)
    assert np.all(np.isfinite(area)) and area[mid] == 0.0 and area[lone] == 0.0


def test_refuses_bad_meshes() -> None:
    vertices = np.zeros((4, 3))
    with pytest.raises(MeshShapeError, match=r"\(V, 3\).*\(4, 2\)"):
        cotangent_laplacian(np.zeros((4, 2)), [[0, 1, 2]])
    with pytest.raises(MeshShapeError, match=r"\(F, 3\).*\(1, 4\)"):
        cotangent_laplacian(vertices, [[0, 1, 2, 3]])
    with pytest.raises(MeshShapeError, match=r"\[0, 4\)"):
        cotangent_laplacian(vertices, [[0, 1, 4]])
    with pytest.raises(MeshShapeError, match="integer"):
        cotangent_laplacian(vertices, np.array([[0.0, 1.0, 2.0]]))
    with pytest.raises(MeshShapeError, match="non-finite"):
        cotangent_laplacian(np.full((4, 3), np.nan), [[0, 1, 2]])
    with pytest.raises(ValueError, match="voronoi"):
        vertex_areas(vertices, [[0, 1, 2]], "circumcentric")  # type: ignore[arg-type]
