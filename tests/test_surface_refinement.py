"""Surface refinement (paper Sec. 4.2, eq. (10)-(11)): worker/vision/tracking/surface_refinement.py.

Scenes: the parametric human template (6000 vertices) seen by a ring of 8 cameras of 300 x 300
pixels with a 20 degree field of view aimed at the torso, about 5 mm per pixel at the body
(what a 1000 x 1000 camera of the synthetic bundles gives over the whole body), silhouettes
ray-cast from a displaced copy of the mesh.
"""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import trimesh

from worker.vision.body.human_template import human_template
from worker.vision.body.laplacian import cotangent_laplacian
from worker.vision.calibration.ring import synthetic_ring
from worker.vision.cameras import Camera
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.observations import ViewObservation, observe
from worker.vision.tracking.settings import SurfaceRefinementSettings
from worker.vision.tracking.surface_refinement import (
    ImageConstraints,
    LaplacianSystem,
    MeshTopology,
    SurfaceRefinementError,
    contour_generator_vertices,
    image_constraints,
    refine_surface,
    silhouette_vertices,
    subpixel_contour,
    vertex_normals,
)

# --- tolerances -------------------------------------------------------------------------------
ONE_PIXEL_TOL = 1e-6
"""|change of the weighted residual - 1| when a point moves one pixel at its depth, pixels."""
ON_RAY_TOL_PX = 1e-6
"""Weighted residual of a vertex lying on its correspondence's ray, pixels."""
MIN_BUMP_REDUCTION = 0.5
"""The refined surface's mean distance to the displaced surface over the bump is at most
(1 - this) of the skinned surface's (measured 0.92 with the defaults; 0.73 with free
displacements, each solved anew from V^p)."""
MAX_DISPLACEMENT_OF_AMPLITUDE = 1.0
"""No vertex moves more than this multiple of the bump amplitude (measured 0.88; 0.58 free, anew
from V^p)."""
FAR_MEAN_MOVE_M = 1.5e-3
"""Mean displacement of vertices far from the bump (where the silhouettes already match),
metres (measured 0.23 mm; 0.7 mm free, anew from V^p)."""
IDENTITY_MEAN_MOVE_M = 1e-3
"""Mean |V^r - V^p| when the silhouettes are the mesh's own, metres (measured 0.37 mm, 0.80 mm
free and anew from V^p: pixel quantisation of the silhouettes at ~5 mm per pixel)."""
IDENTITY_BLENDED_MAX_MOVE_M = 1e-3
"""Largest |V - V^p| of the blended surface (lambda = 0.1) in that case, metres (measured
0.68 mm; 0.44 mm free, anew from V^p)."""
IDENTITY_RESIDUAL_PX = 0.25
"""Mean contour distance in that case, pixels (measured 0.16: quantisation)."""
NORMAL_FAR_MEAN_MOVE_M = 0.4e-3
"""With displacements along the normals (the default), mean displacement of the vertices far
from the bump, metres (measured 0.23 mm; free displacements 0.91 mm)."""
NORMAL_OF_FREE_VERTEX_ERROR = 0.6
"""Mean distance of the refined vertices to their true (bumped) positions, all vertices: along
the normals at most this fraction of the free displacements' (measured 0.41 / 1.47 mm = 0.28:
free vertices slide sideways, which a distance to the surface does not see)."""
PARALLEL_TOL_M = 1e-9
"""|D x n| of a displacement along the normal n, metres (rounding)."""
SOLVER_AGREEMENT_M = 1e-5
"""Largest difference between the "pcg" and the exact "splu" solution, metres."""
SYSTEM_RESIDUAL_REL = 1e-9
"""Relative residual of the exact solve."""
CONTOUR_ON_BOUNDARY_PX = 1.0
"""Projected silhouette vertices lie this close to the rendered silhouette's boundary, pixels."""
MIN_OUTLINE_VERTICES = 40
"""Silhouette vertices found on each sphere's visible outline (an icosphere of subdivision 4
has ~80 vertices around a great circle)."""
DISC_RADIUS_TOL_PX = 0.05
"""Mean radius of the subpixel contour of a rasterised disc vs. the disc's radius, pixels."""

# --- scene ------------------------------------------------------------------------------------
BUMP_AMPLITUDE_M = 0.03
BUMP_RADIUS_M = 0.10
IMAGE_PX = 300
FOV_DEG = 20.0
LOOK_AT = (0.0, 0.0, 1.05)
FAR_FROM_BUMP_M = 0.4


@pytest.fixture(scope="module")
def body():
    template = human_template()
    return template.vertices, template.faces


@pytest.fixture(scope="module")
def cameras():
    calibration = synthetic_ring(
        8,
        IMAGE_PX,
        IMAGE_PX,
        radius=4.2,
        heights=(1.0, 2.2),
        look_at=LOOK_AT,
        fov_deg=FOV_DEG,
        seed=0,
    )
    return list(calibration.cameras)


def _observations(vertices, faces, cameras):
    renderer = SceneRenderer([RenderMesh(vertices, faces, person_id=1)])
    return [observe(camera, renderer.render(camera).person > 0) for camera in cameras]


def _bump(vertices, faces):
    """The displaced surface: a Gaussian bump on the belly along the vertex normals."""
    front = (np.abs(vertices[:, 0]) < 0.05) & (np.abs(vertices[:, 2] - LOOK_AT[2]) < 0.03)
    centre = vertices[front][np.argmax(vertices[front, 1])]
    distance = np.linalg.norm(vertices - centre, axis=1)
    height = BUMP_AMPLITUDE_M * np.exp(-((distance / BUMP_RADIUS_M) ** 2))
    return vertices + height[:, None] * vertex_normals(vertices, faces), height, distance


def _distance_to(vertices, faces):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32))
    )

    def distance(points):
        return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()

    return distance


@pytest.fixture(scope="module")
def bump_case(body, cameras):
    vertices, faces = body
    displaced, height, distance = _bump(vertices, faces)
    observations = _observations(displaced, faces, cameras)
    result = refine_surface(vertices, faces, observations)
    return displaced, height, distance, observations, result


# --- per-pixel weighting of eq. (11) -----------------------------------------------------------


def _distorted_camera():
    base = synthetic_ring(1, 640, 480, radius=3.0, look_at=(0.0, 0.0, 1.0), seed=3).cameras[0]
    return Camera(
        "distorted", 640, 480, base.K, np.array([-0.2, 0.05, 1e-3, -1e-3, 0.0]), base.R, base.t
    )


@pytest.mark.parametrize("distorted", [False, True])
def test_one_pixel_at_the_vertex_costs_one(distorted):
    rng = np.random.default_rng(0)
    camera = (
        _distorted_camera()
        if distorted
        else synthetic_ring(1, 640, 480, radius=3.0, look_at=(0.0, 0.0, 1.0), seed=3).cameras[0]
    )
    points = rng.uniform([-0.5, -0.5, 0.2], [0.5, 0.5, 1.8], size=(50, 3))
    pixels = camera.project(points) + rng.uniform(-5.0, 5.0, size=(50, 2))
    constraints = image_constraints(camera, np.arange(50), points, pixels)
    assert len(constraints) == 50
    depth = camera.world_to_camera(points)[:, 2]
    before = constraints.weighted_residual(points)
    # Move each point one pixel's worth along the camera x (then y) axis at constant depth.
    for axis in (0, 1):
        offset = np.zeros((50, 3))
        offset[:, axis] = depth / camera.K[axis, axis]
        moved = points + offset @ camera.R  # camera frame -> world
        change = constraints.weighted_residual(moved) - before
        np.testing.assert_allclose(change[:, axis], 1.0, atol=ONE_PIXEL_TOL)
        np.testing.assert_allclose(change[:, 1 - axis], 0.0, atol=ONE_PIXEL_TOL)


def test_residual_is_zero_on_the_ray_with_distortion():
    camera = _distorted_camera()
    rng = np.random.default_rng(1)
    points = rng.uniform([-0.5, -0.5, 0.2], [0.5, 0.5, 1.8], size=(40, 3))
    constraints = image_constraints(camera, np.arange(40), points, camera.project(points))
    np.testing.assert_allclose(constraints.weighted_residual(points), 0.0, atol=ON_RAY_TOL_PX)
    # and anywhere along the ray
    centre = camera.center
    farther = centre + 1.3 * (points - centre)
    residual = constraints.weighted_residual(farther)
    np.testing.assert_allclose(residual, 0.0, atol=ON_RAY_TOL_PX * 1.3)


def test_image_constraints_shape_guard():
    camera = _distorted_camera()
    with pytest.raises(SurfaceRefinementError, match=r"\(3, 3\)"):
        image_constraints(camera, np.arange(3), np.zeros((2, 3)), np.zeros((3, 2)))


# --- image contour ----------------------------------------------------------------------------


def test_subpixel_contour_is_unbiased_on_a_disc():
    radius, centre = 40.3, (100.2, 90.7)
    yy, xx = np.mgrid[0:200, 0:220]
    disc = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius**2
    points = subpixel_contour(disc)
    mean_radius = np.linalg.norm(points - centre, axis=1).mean()
    assert abs(mean_radius - radius) < DISC_RADIUS_TOL_PX
    # boundary pixel centres (ViewObservation.contour) sit about half a pixel inside
    camera = Camera("c", 220, 200, np.eye(3), np.zeros(5), np.eye(3), np.zeros(3))
    inner = np.linalg.norm(observe(camera, disc).contour - centre, axis=1).mean()
    assert radius - inner > 0.3


def test_subpixel_contour_skips_occluded_edges_and_the_image_border():
    mask = np.zeros((30, 40), dtype=bool)
    mask[0:10, 0:8] = True  # touches the top and left borders
    occluded = np.zeros_like(mask)
    occluded[:, 8:] = True  # right neighbour column occluded
    points = subpixel_contour(mask)
    assert len(points) == 10 + 8  # right side and bottom side only
    assert set(np.unique(points[points[:, 1] < 9.5, 0])) == {7.5}
    points = subpixel_contour(mask, occluded)
    assert len(points) == 8
    np.testing.assert_array_equal(points[:, 1], 9.5)
    assert subpixel_contour(np.zeros((5, 5), dtype=bool)).shape == (0, 2)


# --- model contour ----------------------------------------------------------------------------


def test_silhouette_vertices_lie_on_the_rendered_boundary_and_skip_occluded_ones():
    front = trimesh.creation.icosphere(subdivisions=4, radius=0.25)
    back = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    vertices = np.concatenate([front.vertices + [0.0, -0.6, 1.0], back.vertices + [0.1, 0.0, 1.0]])
    faces = np.concatenate([front.faces, back.faces + len(front.vertices)])
    camera = Camera.look_at(
        "c", 400, 400, np.array([[500.0, 0, 199.5], [0, 500.0, 199.5], [0, 0, 1]]),
        eye=(0.0, -3.0, 1.0), target=(0.0, 0.0, 1.0),
    )  # fmt: skip
    renderer = SceneRenderer([RenderMesh(vertices, faces, person_id=1)])
    mask = renderer.render(camera).person > 0
    topology = MeshTopology.of(faces)
    candidates = contour_generator_vertices(vertices, topology, camera)
    found = silhouette_vertices(
        vertices, vertex_normals(vertices, faces), candidates, camera, renderer
    )
    boundary = subpixel_contour(mask)
    gap = np.min(
        np.linalg.norm(camera.project(vertices[found])[:, None] - boundary[None], axis=2), axis=1
    )
    assert np.all(gap < CONTOUR_ON_BOUNDARY_PX)
    # The rear sphere's contour generator is partly hidden behind the front sphere: those
    # candidates are left out, while every visible stretch of the outline has vertices.
    hidden = np.setdiff1d(candidates, found)
    n_front = len(front.vertices)
    assert np.any(hidden >= n_front)
    assert np.count_nonzero(found < n_front) > MIN_OUTLINE_VERTICES
    assert np.count_nonzero(found >= n_front) > MIN_OUTLINE_VERTICES


# --- linear system ----------------------------------------------------------------------------


def test_pcg_matches_the_exact_solve():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    laplacian = cotangent_laplacian(sphere.vertices, sphere.faces)
    n = len(sphere.vertices)
    rng = np.random.default_rng(2)
    blocks = np.zeros((n, 3, 3))
    constrained = rng.choice(n, size=n // 3, replace=False)
    rows = rng.normal(size=(len(constrained), 2, 3)) * 300.0  # ~ alpha (f / depth)^2
    blocks[constrained] = np.einsum("nla,nlb->nab", rows, rows)
    rhs = np.zeros((n, 3))
    rhs[constrained] = rng.normal(size=(len(constrained), 3)) * 1e3
    exact_system = LaplacianSystem(laplacian, solver="splu")
    exact = exact_system.solve(blocks, rhs)
    matrix = exact_system.full_matrix(blocks)
    assert np.linalg.norm(matrix @ exact.ravel() - rhs.ravel()) < SYSTEM_RESIDUAL_REL * (
        np.linalg.norm(rhs)
    )
    pcg = LaplacianSystem(laplacian, solver="pcg")
    np.testing.assert_allclose(pcg.solve(blocks, rhs), exact, atol=SOLVER_AGREEMENT_M)
    assert pcg.pcg_iterations and pcg.pcg_iterations[0] > 0


def test_laplacian_system_guards():
    sphere = trimesh.creation.icosphere(subdivisions=1)
    laplacian = cotangent_laplacian(sphere.vertices, sphere.faces)
    with pytest.raises(SurfaceRefinementError, match="solver"):
        LaplacianSystem(laplacian, solver="qr")
    system = LaplacianSystem(laplacian)
    with pytest.raises(SurfaceRefinementError, match=r"\(42, 3, 3\)"):
        system.solve(np.zeros((41, 3, 3)), np.zeros((42, 3)))


# --- refine_surface ---------------------------------------------------------------------------


def test_refinement_moves_the_surface_onto_a_displaced_silhouette(body, bump_case, artifacts):
    vertices, faces = body
    displaced, height, _, observations, result = bump_case
    distance = _distance_to(displaced, faces)
    region = height > 0.25 * BUMP_AMPLITUDE_M
    before = distance(vertices[region]).mean()
    after = distance(result.vertices_refined[region]).mean()
    assert after < (1.0 - MIN_BUMP_REDUCTION) * before
    assert result.residual_px[-1] < result.residual_px[0]
    assert result.residual_px.shape == (SurfaceRefinementSettings().iterations + 1,)
    assert result.n_constraints.shape == (SurfaceRefinementSettings().iterations,)
    assert np.all(result.n_constraints > 100)
    _draw(observations, vertices, result.vertices_refined, displaced, faces, artifacts)


def test_refinement_stays_smooth(bump_case, body):
    vertices, _ = body
    _, _, distance, _, result = bump_case
    moved = np.linalg.norm(result.vertices_refined - vertices, axis=1)
    assert moved.max() < MAX_DISPLACEMENT_OF_AMPLITUDE * BUMP_AMPLITUDE_M
    assert moved[distance > FAR_FROM_BUMP_M].mean() < FAR_MEAN_MOVE_M


def test_normal_displacements_do_not_slide_and_leave_fitting_parts_alone(body, bump_case):
    vertices, faces = body
    displaced, _, distance, observations, normal = bump_case
    assert SurfaceRefinementSettings().displacement == "normal"
    free = refine_surface(
        vertices, faces, observations, settings=SurfaceRefinementSettings(displacement="free")
    )
    moved = normal.vertices_refined - vertices
    normals = vertex_normals(vertices, faces)
    assert np.linalg.norm(np.cross(moved, normals), axis=1).max() < PARALLEL_TOL_M
    assert np.linalg.norm(moved, axis=1)[distance > FAR_FROM_BUMP_M].mean() < (
        NORMAL_FAR_MEAN_MOVE_M
    )
    error = lambda r: np.linalg.norm(r.vertices_refined - displaced, axis=1).mean()  # noqa: E731
    assert error(normal) < NORMAL_OF_FREE_VERTEX_ERROR * error(free)


def test_normal_displacements_solve_the_restricted_system(body):
    vertices, faces = body
    laplacian = cotangent_laplacian(vertices, faces)
    normals = vertex_normals(vertices, faces)
    n = len(vertices)
    rng = np.random.default_rng(3)
    blocks = np.zeros((n, 3, 3))
    constrained = rng.choice(n, size=n // 4, replace=False)
    rows = rng.normal(size=(len(constrained), 2, 3)) * 300.0
    blocks[constrained] = np.einsum("nla,nlb->nab", rows, rows)
    rhs = np.zeros((n, 3))
    rhs[constrained] = rng.normal(size=(len(constrained), 3)) * 1e3
    free = LaplacianSystem(laplacian, solver="splu")
    basis = sp.csr_matrix(
        (normals.ravel(), (np.arange(3 * n), np.repeat(np.arange(n), 3))), shape=(3 * n, n)
    )
    reduced = (basis.T @ free.full_matrix(blocks) @ basis).tocsc()
    expected = spla.spsolve(reduced, basis.T @ rhs.ravel())
    for solver in ("splu", "pcg"):
        system = LaplacianSystem(laplacian, solver=solver, normals=normals)
        np.testing.assert_allclose(
            system.solve(blocks, rhs), expected[:, None] * normals, atol=SOLVER_AGREEMENT_M
        )


def test_blend_of_refined_and_skinned_surface(bump_case, body):
    vertices, _ = body
    result = bump_case[-1]
    lam = SurfaceRefinementSettings().blend_lambda
    expected = lam * result.vertices_refined + (1.0 - lam) * vertices
    np.testing.assert_allclose(result.vertices, expected, rtol=0, atol=1e-12)


def test_identity_when_the_silhouettes_already_match(body, cameras):
    vertices, faces = body
    observations = _observations(vertices, faces, cameras)
    laplacian = cotangent_laplacian(vertices, faces)
    result = refine_surface(vertices, faces, observations, laplacian=laplacian)
    assert result.residual_px[0] < IDENTITY_RESIDUAL_PX
    assert np.linalg.norm(result.vertices_refined - vertices, axis=1).mean() < (
        IDENTITY_MEAN_MOVE_M
    )
    assert np.linalg.norm(result.vertices - vertices, axis=1).max() < IDENTITY_BLENDED_MAX_MOVE_M


def test_occluded_boundaries_give_no_constraints(body, cameras):
    vertices, faces = body
    observations = []
    for obs in _observations(vertices, faces, cameras[:2]):
        occluded = ~obs.silhouette  # everything around the person is hidden by someone else
        observations.append(observe(obs.camera, obs.silhouette, occluded=occluded))
    result = refine_surface(vertices, faces, observations)
    np.testing.assert_array_equal(result.n_constraints, 0)
    np.testing.assert_allclose(result.vertices_refined, vertices, rtol=0, atol=1e-12)


def test_disabled_refinement_returns_the_skinned_surface(body, cameras):
    vertices, faces = body
    observations = _observations(vertices, faces, cameras[:1])
    for settings in (
        SurfaceRefinementSettings(enabled=False),
        SurfaceRefinementSettings(iterations=0),
    ):
        result = refine_surface(vertices, faces, observations, settings=settings)
        np.testing.assert_array_equal(result.vertices, vertices)
        assert result.residual_px.size == 0


def test_refine_surface_input_guards(body, cameras):
    vertices, faces = body
    observations = _observations(vertices, faces, cameras[:1])
    with pytest.raises(SurfaceRefinementError, match="laplacian"):
        refine_surface(vertices, faces, observations, laplacian=sp.identity(3))
    bad = ViewObservation(
        camera=cameras[0],
        image=None,
        silhouette=np.zeros((10, 10), dtype=bool),
        contour=np.zeros((0, 2)),
        distance=np.zeros((10, 10), dtype=np.float32),
    )
    with pytest.raises(SurfaceRefinementError, match=r"\(10, 10\)"):
        refine_surface(vertices, faces, [bad])
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        refine_surface(vertices[:, :2], faces, observations)


def test_constraints_concatenate_empty():
    empty = ImageConstraints.concatenate([])
    assert len(empty) == 0
    assert empty.weighted_residual(np.zeros((4, 3))).shape == (0, 2)


def _draw(observations, before, after, target, faces, artifacts):
    """Side view: target silhouette grey, contour of the skinned mesh red, refined green."""
    obs = max(observations, key=lambda o: abs(o.camera.center[0]))  # a camera on the x axis
    image = np.where(obs.silhouette[..., None], 90, 20).astype(np.uint8).repeat(3, axis=2)
    for vertices, colour in ((before, (0, 0, 255)), (after, (0, 255, 0))):
        mask = SceneRenderer([RenderMesh(vertices, faces, person_id=1)]).render(obs.camera)
        contours, _ = cv2.findContours(
            (mask.person > 0).astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE
        )
        cv2.drawContours(image, contours, -1, colour, 1)
    big = cv2.resize(image, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(artifacts / "surface_refinement_bump.png"), big)


def _carried_after(carry: str, frames: int, cameras, offset_m: float) -> np.ndarray:
    """The tracker's carried reference surface after ``frames`` frames whose refinement
    each moved every vertex by ``offset_m`` along +x from the skinned surface, at the
    reference pose (so reference offsets equal posed ones)."""
    from worker.vision.tracking.settings import TrackingSettings
    from worker.vision.tracking.tracker import PersonTracker

    template = human_template()
    settings = TrackingSettings(refinement=SurfaceRefinementSettings(carry=carry))
    tracker = PersonTracker(template, cameras, settings)
    theta = template.skeleton.zero_pose()
    lam = settings.refinement.blend_lambda
    for _ in range(frames):
        vertices_p = template.pose(theta, vertices=tracker.surface_ref)
        refined = vertices_p + [offset_m, 0.0, 0.0]
        blend = lam * refined + (1 - lam) * vertices_p
        tracker._carry(theta, vertices_p, refined, blend)
    return tracker.surface_ref - template.vertices


@pytest.mark.parametrize("frames", [1, 5])
def test_template_carry_stays_within_lambda_of_the_template(cameras, frames):
    """carry="template": V = lambda V^r + (1 - lambda) S^p with S^p the template skinned at
    the pose, so a refinement repeated frame after frame does not add up."""
    offset = 0.01
    shift = _carried_after("template", frames, cameras, offset)
    lam = SurfaceRefinementSettings().blend_lambda
    # Each frame's V^r starts from the skinned carried surface, already ahead of the
    # template, and the blend keeps lam of V^r - S^p: lam o (1 + lam + ... + lam^(k-1)).
    expected = lam * offset * sum(lam**k for k in range(frames))
    assert np.allclose(shift[:, 1:], 0.0, atol=1e-12)
    assert np.allclose(shift[:, 0], expected, atol=1e-9)
    assert shift[:, 0].max() < 1.2 * lam * offset


def test_accumulating_carry_adds_lambda_of_every_refinement(cameras):
    """carry="accumulate": S^p is the skinned carried surface; five frames add 5 lambda."""
    offset = 0.01
    shift = _carried_after("accumulate", 5, cameras, offset)
    lam = SurfaceRefinementSettings().blend_lambda
    assert np.allclose(shift[:, 0], 5 * lam * offset, atol=1e-9)
