"""Ray-cast renderer (worker.vision.render): analytic depths, grids, back faces, golden images.

Golden images: ``tests/golden/render_<camera>_<layer>.png``. Person and part maps are palette
PNGs (index = person id, index = part id + 1; 0 = background) so that they are exact labels and
viewable at once; depth maps are 16-bit PNGs in units of GOLDEN_DEPTH_QUANTUM_M (0 = no hit).
Set ``TROUPE_WRITE_GOLDEN=1`` to write the actual renders as the new goldens; on a mismatch the
actual images and a colour contact sheet go to ``tests/artifacts/render/``.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from PIL import Image

from worker.vision.cameras import Camera
from worker.vision.render import (
    RayCache,
    RenderError,
    RenderMesh,
    RenderShapeError,
    SceneRenderer,
    colorize_depth,
    colorize_parts,
    colorize_persons,
    region_of_interest,
    render_layers,
)
from worker.vision.render.colorize import part_palette, person_palette

# ---------------------------------------------------------------- tolerances (one place)
ANALYTIC_DEPTH_TOL_M = 1e-6
"""Depth of a plane, of a sphere's pole and of the float64 reference ray-triangle hit."""

REPROJECTION_TOL_PX = 1e-3
"""Hit points rebuilt from depth project back onto their pixel centre (float32 rays)."""

FACE_PLANE_TOL_M = 1e-5
"""Hit points lie on the plane of the triangle the face map names."""

SAME_RAYS_DEPTH_TOL_M = 1e-6
"""Renders of the same rays (full image vs ROI / reduced grid) agree in depth."""

EDGE_MISMATCH_FRACTION = 0.005
"""Label maps of two renders may differ on at most this fraction of pixels, all at silhouette
or part edges (rays grazing an edge between two triangles)."""

GOLDEN_DEPTH_TOL_M = 1e-4
"""Golden depth tolerance where golden and actual both hit (includes the 5e-5 m quantisation
of the 16-bit PNG)."""

GOLDEN_DEPTH_QUANTUM_M = 1e-4
"""Depth unit of the 16-bit golden depth PNGs, metres (range 0..6.55 m)."""

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
WRITE_GOLDEN = os.environ.get("TROUPE_WRITE_GOLDEN") == "1"
GOLDEN_SIZE = 128


# ---------------------------------------------------------------- helpers
def pinhole(
    name: str,
    size: int,
    focal: float,
    eye,
    target,
    up=(0.0, 0.0, 1.0),
    dist=None,
) -> Camera:
    """Square camera of ``size`` px, principal point at the image centre, looking at target."""
    c = (size - 1) / 2.0
    K = np.array([[focal, 0.0, c], [0.0, focal, c], [0.0, 0.0, 1.0]])
    return Camera.look_at(name, size, size, K, eye=eye, target=target, up=up, dist=dist)


def sphere_mesh(center, radius, person, subdivisions=3, parts=True) -> RenderMesh:
    """Icosphere; part id = octant of the face centroid about the centre (0..7)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    rel = m.triangles_center
    face_parts = (rel[:, 0] > 0) + 2 * (rel[:, 1] > 0) + 4 * (rel[:, 2] > 0) if parts else None
    return RenderMesh(m.vertices + np.asarray(center), m.faces, person, face_parts)


def pole_sphere_mesh(center, radius, person, axis) -> RenderMesh:
    """UV sphere whose poles (exact vertices) lie on ``axis`` through the centre."""
    m = trimesh.creation.uv_sphere(radius=radius, count=[32, 32])
    z = np.array([0.0, 0.0, 1.0])
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    v = np.cross(z, a)
    if np.linalg.norm(v) < 1e-12:
        R = np.eye(3) if a[2] > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        R = cv2.Rodrigues(v / np.linalg.norm(v) * np.arccos(np.clip(z @ a, -1, 1)))[0]
    return RenderMesh(m.vertices @ R.T + np.asarray(center), m.faces, person)


def box_mesh(center, extents, yaw_rad, person, part_offset=8) -> RenderMesh:
    """Box rotated by yaw about z; part id = part_offset + 2 * axis + (normal > 0)."""
    T = trimesh.transformations.rotation_matrix(yaw_rad, [0, 0, 1])
    T[:3, 3] = center
    m = trimesh.creation.box(extents=extents, transform=T)
    local = m.face_normals @ T[:3, :3]
    axis = np.argmax(np.abs(local), axis=1)
    sign = local[np.arange(len(local)), axis] > 0
    return RenderMesh(m.vertices, m.faces, person, part_offset + 2 * axis + sign)


def ray_triangle_reference(origin, dirs, mesh: RenderMesh) -> np.ndarray:
    """Nearest hit distance (float64 Moller-Trumbore, both facings), inf where none.

    origin (3,), dirs (N, 3) unit. Written here as an independent float64 reference.
    """
    tri = mesh.vertices[mesh.faces]  # (F, 3, 3)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    s = origin - tri[:, 0]  # (F, 3)
    p = np.cross(dirs[:, None, :], e2[None])  # (N, F, 3)
    det = np.einsum("nfk,fk->nf", p, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        u = np.einsum("nfk,fk->nf", p, s) * inv
        q = np.cross(s, e1)  # (F, 3)
        v = np.einsum("nk,fk->nf", dirs, q) * inv
        t = np.einsum("fk,fk->f", e2, q)[None] * inv
    ok = (np.abs(det) > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(ok, t, np.inf).min(axis=1)


def edge_pixels(labels: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels within one pixel of a change of ``labels`` (8-neighbourhood)."""
    lab = labels.astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(lab, kernel)
    lo = cv2.erode(lab, kernel)
    return cv2.dilate((hi != lo).astype(np.uint8), kernel) > 0


def label_key(person: np.ndarray, part: np.ndarray) -> np.ndarray:
    return person.astype(np.int32) * 65536 + part.astype(np.int32)


# ---------------------------------------------------------------- analytic depth
def test_plane_depth_equals_distance_along_optical_axis():
    """A plane perpendicular to the optical axis at 2 m has depth 2 m at every pixel, also
    at the image corners where the ray is longer (depth is z_cam, not ray length)."""
    cam = pinhole("c", 65, 40.0, eye=[0.3, -0.2, 0.1], target=[0.3, 2.0, 0.1])
    axis = cam.R[2]
    centre = cam.center + 2.0 * axis
    u = cam.R[0] * 10.0
    v = cam.R[1] * 10.0
    verts = np.array([centre - u - v, centre + u - v, centre + u + v, centre - u + v])
    plane = RenderMesh(verts, np.array([[0, 1, 2], [0, 2, 3]]), 1)
    layers = render_layers(cam, [plane])
    assert np.all(layers.person == 1)
    np.testing.assert_allclose(layers.depth, 2.0, rtol=0, atol=ANALYTIC_DEPTH_TOL_M)


def test_tilted_plane_depth_and_reprojection_with_distortion():
    """An oblique plane seen by a distorted camera: depth matches the float64 ray-plane
    intersection and the rebuilt hit points project back onto their pixels."""
    cam = pinhole(
        "c", 48, 50.0, eye=[0.0, -2.5, 1.0], target=[0.2, 0.0, 0.4], dist=[-0.1, 0.02, 0, 0, 0]
    )
    normal = np.array([0.0, -0.6, 0.8])
    normal /= np.linalg.norm(normal)
    point = np.array([0.0, 0.0, 0.3])
    a = np.cross(normal, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    verts = point + 20.0 * np.array([-a - b, a - b, a + b, -a + b])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if np.cross(verts[1] - verts[0], verts[2] - verts[0]) @ normal < 0:
        faces = faces[:, ::-1]
    layers = render_layers(cam, [RenderMesh(verts, faces, 1)])
    dirs = cam.pixel_rays().reshape(-1, 3)
    t = ((point - cam.center) @ normal) / (dirs @ normal)
    expected = t * (dirs @ cam.R[2])
    hit = layers.hit.reshape(-1)
    assert np.array_equal(hit, t > 0)
    depth = layers.depth.reshape(-1).astype(np.float64)
    np.testing.assert_allclose(depth[hit], expected[hit], rtol=0, atol=ANALYTIC_DEPTH_TOL_M)
    points = cam.center + (depth[hit] / (dirs[hit] @ cam.R[2]))[:, None] * dirs[hit]
    grid = cam.pixel_grid().reshape(-1, 2)[hit]
    np.testing.assert_allclose(cam.project(points), grid, rtol=0, atol=REPROJECTION_TOL_PX)


def test_sphere_pole_depth_front_and_back():
    """UV sphere of radius 0.5 m, centre 3 m ahead, poles on the optical axis: the central
    pixel sees the near pole at 2.5 m and, with front faces culled, the far pole at 3.5 m."""
    cam = pinhole("c", 33, 30.0, eye=[0.0, 0.0, 0.0], target=[3.0, 0.0, 0.0])
    sphere = pole_sphere_mesh([3.0, 0.0, 0.0], 0.5, 1, axis=[1.0, 0.0, 0.0])
    layers = render_layers(cam, [sphere], back_faces=True)
    assert layers.depth[16, 16] == pytest.approx(2.5, abs=ANALYTIC_DEPTH_TOL_M)
    assert layers.back_depth[16, 16] == pytest.approx(3.5, abs=ANALYTIC_DEPTH_TOL_M)
    assert layers.back_unresolved == 0


def test_sphere_depth_matches_float64_reference_and_true_sphere():
    """Every pixel of an icosphere render agrees with a float64 ray-triangle reference on the
    same mesh, and lies between the true sphere and its inscribed tessellation."""
    cam = pinhole("c", 32, 40.0, eye=[0.1, -2.0, 0.05], target=[0.0, 0.0, 0.0])
    radius = 0.4
    mesh = sphere_mesh([0.0, 0.0, 0.0], radius, 1, subdivisions=2)
    layers = render_layers(cam, [mesh])
    dirs = cam.pixel_rays().reshape(-1, 3)
    t_ref = ray_triangle_reference(cam.center, dirs, mesh)
    depth_ref = t_ref * (dirs @ cam.R[2])
    depth = layers.depth.reshape(-1).astype(np.float64)
    both = np.isfinite(depth) & np.isfinite(depth_ref)
    assert both.sum() > 200
    # Hit/miss may differ only on rays grazing the silhouette.
    assert np.count_nonzero(np.isfinite(depth) != np.isfinite(depth_ref)) <= 2
    np.testing.assert_allclose(depth[both], depth_ref[both], rtol=0, atol=ANALYTIC_DEPTH_TOL_M)
    # The inscribed tessellation lies inside the true sphere, by at most the sagitta of its
    # largest face (circumradius edge / sqrt(3) of an equilateral face).
    points = cam.center + (depth[both] / (dirs[both] @ cam.R[2]))[:, None] * dirs[both]
    edge = np.max(np.linalg.norm(np.diff(mesh.vertices[mesh.faces], axis=1), axis=2))
    sagitta = radius - np.sqrt(radius**2 - (edge / np.sqrt(3)) ** 2)
    depth_below_sphere = radius - np.linalg.norm(points, axis=1)
    assert np.all(depth_below_sphere >= -ANALYTIC_DEPTH_TOL_M)
    assert np.all(depth_below_sphere <= sagitta + ANALYTIC_DEPTH_TOL_M)


def test_mesh_behind_camera_is_not_rendered():
    cam = pinhole("c", 32, 30.0, eye=[0.0, 0.0, 0.0], target=[0.0, 1.0, 0.0])
    behind = sphere_mesh([0.0, -2.0, 0.0], 0.5, 1)
    front = sphere_mesh([0.0, 3.0, 0.0], 0.5, 2)
    layers = render_layers(cam, [behind], back_faces=True)
    assert not layers.hit.any()
    assert np.all(layers.person == 0) and np.all(layers.part == -1)
    assert np.all(np.isinf(layers.depth)) and np.all(np.isinf(layers.back_depth))
    assert region_of_interest(cam, [behind]) is None
    both = render_layers(cam, [behind, front])
    assert set(np.unique(both.person)) == {0, 2}
    assert np.all(both.depth[both.hit] > 2.0)


# ---------------------------------------------------------------- labels, faces, grids
def two_person_scene() -> list[RenderMesh]:
    """Sphere (person 1, parts 0..7) interpenetrating a yawed box (person 2, parts 8..13)."""
    return [
        sphere_mesh([-0.2, 0.0, 1.0], 0.45, 1),
        box_mesh([0.25, 0.05, 0.8], [0.5, 0.45, 1.6], np.deg2rad(30.0), 2),
    ]


def golden_cameras() -> list[Camera]:
    return [
        pinhole("cam0", GOLDEN_SIZE, 190.0, eye=[0.0, -3.5, 1.2], target=[0.0, 0.0, 0.9]),
        pinhole(
            "cam1",
            GOLDEN_SIZE,
            170.0,
            eye=[3.0, 2.0, 2.0],
            target=[0.0, 0.0, 0.9],
            dist=[-0.08, 0.01, 0.001, -0.001, 0.0],
        ),
    ]


def test_face_part_and_person_maps_name_the_hit_triangle():
    meshes = two_person_scene()
    cam = golden_cameras()[1]
    layers = SceneRenderer(meshes).render(cam, back_faces=True)
    dirs = cam.pixel_rays().reshape(-1, 3)
    factor = dirs @ cam.R[2]
    for prefix in ("", "back_"):
        depth = getattr(layers, prefix + "depth").reshape(-1)
        mesh_map = getattr(layers, prefix + "mesh").reshape(-1)
        face_map = getattr(layers, prefix + "face").reshape(-1)
        person = getattr(layers, prefix + "person").reshape(-1)
        part = getattr(layers, prefix + "part").reshape(-1)
        hit = face_map >= 0
        assert hit.sum() > 1000
        assert np.array_equal(hit, mesh_map >= 0) and np.array_equal(hit, np.isfinite(depth))
        for index, mesh in enumerate(meshes):
            sel = mesh_map == index
            assert np.all(person[sel] == mesh.person_id)
            assert np.array_equal(part[sel], mesh.face_parts[face_map[sel]])
            points = cam.center + (depth[sel] / factor[sel])[:, None] * dirs[sel]
            tri = mesh.vertices[mesh.faces[face_map[sel]]]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            off = np.einsum("ij,ij->i", points - tri[:, 0], n)
            assert np.max(np.abs(off)) < FACE_PLANE_TOL_M
            facing = np.einsum("ij,ij->i", n, dirs[sel])
            assert np.all(facing > 0) if prefix else np.all(facing < 0)
        assert np.all(person[~hit] == 0) and np.all(part[~hit] == -1)


def test_roi_render_equals_crop_of_full_render():
    meshes = two_person_scene()
    cam = golden_cameras()[0]
    renderer = SceneRenderer(meshes)
    full = renderer.render(cam, back_faces=True)
    roi = (20, 30, 101, 90)
    crop = renderer.render(cam, roi=roi, back_faces=True)
    assert crop.shape == (60, 81) and crop.roi == roi
    sl = (slice(30, 90), slice(20, 101))
    for name in ("person", "part", "face", "back_person", "back_part", "back_face"):
        assert np.array_equal(getattr(crop, name), getattr(full, name)[sl]), name
    for name in ("depth", "back_depth"):
        np.testing.assert_allclose(
            getattr(crop, name), getattr(full, name)[sl], rtol=0, atol=SAME_RAYS_DEPTH_TOL_M
        )


def test_reduced_resolution_samples_full_resolution_pixels():
    """At scale 1/3 of a 129 px image, reduced pixel j is centred on full pixel 3j + 1, so the
    reduced render is the full render sampled there; it also matches Camera.scaled."""
    cam = pinhole("c", 129, 110.0, eye=[0.5, -3.5, 1.2], target=[0.0, 0.0, 0.9])
    renderer = SceneRenderer(two_person_scene())
    full = renderer.render(cam, back_faces=True)
    small = renderer.render(cam, scale=1.0 / 3.0, back_faces=True)
    assert small.shape == (43, 43)
    sl = (slice(1, None, 3), slice(1, None, 3))
    for name in ("person", "part", "back_person", "back_part"):
        assert np.array_equal(getattr(small, name), getattr(full, name)[sl]), name
    np.testing.assert_allclose(small.depth, full.depth[sl], rtol=0, atol=SAME_RAYS_DEPTH_TOL_M)
    # A camera for the resized image casts (numerically) the same rays.
    scaled = renderer.render(cam.scaled(1.0 / 3.0), back_faces=True)
    differ = label_key(scaled.person, scaled.part) != label_key(small.person, small.part)
    assert np.count_nonzero(differ) <= EDGE_MISMATCH_FRACTION * differ.size
    assert not np.any(differ & ~edge_pixels(label_key(small.person, small.part)))
    # ROI and reduced resolution together.
    roi = (30, 15, 99, 120)
    both = renderer.render(cam, scale=1.0 / 3.0, roi=roi)
    assert both.shape == (35, 23)
    assert np.array_equal(both.person, full.person[16:120:3, 31:99:3])


def test_render_many_matches_render_and_update_moves_a_person():
    meshes = two_person_scene()
    cams = golden_cameras()
    renderer = SceneRenderer(meshes)
    single = [renderer.render(c, scale=0.5, back_faces=True) for c in cams]
    for batch in (True, False, None):
        many = renderer.render_many(cams, scale=0.5, back_faces=True, batch=batch)
        for a, b in zip(single, many, strict=True):
            assert a.camera_name == b.camera_name
            for name in ("person", "part", "face", "mesh", "back_person", "back_part"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
            np.testing.assert_array_equal(a.depth, b.depth)
            np.testing.assert_array_equal(a.back_depth, b.back_depth)
    rois = [region_of_interest(c, meshes) for c in cams]
    with_rois = renderer.render_many(cams, rois=rois)
    assert [layers.roi for layers in with_rois] == rois
    with pytest.raises(RenderError, match="rois"):
        renderer.render_many(cams, rois=rois[:1])
    # Moving the sphere 0.3 m towards camera 0 brings its depth 0.3 m closer there.
    moved = meshes[0].with_vertices(meshes[0].vertices + [0.0, -0.3, 0.0])
    before = renderer.render(cams[0])
    renderer.update([moved, meshes[1]])
    after = renderer.render(cams[0])
    centre = cams[0].project(np.array([[-0.2, -0.45, 1.0]]))[0]
    i, j = int(round(centre[1])), int(round(centre[0]))
    assert before.person[i, j] == after.person[i, j] == 1
    assert before.depth[i, j] - after.depth[i, j] == pytest.approx(0.3, abs=2e-3)
    assert len(renderer.meshes) == 2


def test_trace_labels_match_render_and_back_rays_limit_the_search():
    meshes = two_person_scene()
    cams = golden_cameras()
    renderer = SceneRenderer(meshes)
    grids = [renderer.ray_cache.get(c, 0.5) for c in cams]
    rays = np.concatenate([g.rays for g in grids])
    hits = renderer.trace_labels(rays, back_faces=True)
    start = 0
    for cam, grid in zip(cams, grids, strict=True):
        layers = renderer.render(cam, scale=0.5, back_faces=True)
        stop = start + grid.rays.shape[0]
        for name in ("person", "part", "back_person", "back_part"):
            got = getattr(hits, name)[start:stop].reshape(grid.shape)
            assert np.array_equal(got, getattr(layers, name)), name
        start = stop
    # Rays left out of the back-face search keep background back layers (their first hit
    # faces the camera), the searched ones are as before.
    searched = np.zeros(rays.shape[0], dtype=bool)
    searched[::2] = True
    part_search = renderer.trace_labels(rays, back_faces=True, back_rays=searched)
    assert np.array_equal(part_search.person, hits.person)
    assert np.array_equal(part_search.back_person[searched], hits.back_person[searched])
    assert np.all(part_search.back_person[~searched] == 0)
    assert renderer.trace_labels(rays).back_person is None
    with pytest.raises(RenderShapeError, match="trace_labels rays"):
        renderer.trace_labels(rays[:, :3])


def test_update_vertices_equals_update_with_moved_meshes():
    meshes = two_person_scene()
    cam = golden_cameras()[0]
    shifted = [m.vertices + [0.05, -0.2, 0.02] for m in meshes]
    by_update = SceneRenderer([m.with_vertices(v) for m, v in zip(meshes, shifted, strict=True)])
    by_vertices = SceneRenderer(meshes)
    by_vertices.update_vertices(shifted)
    a = by_update.render(cam, scale=0.5, back_faces=True)
    b = by_vertices.render(cam, scale=0.5, back_faces=True)
    for name in ("person", "part", "face", "mesh", "back_person", "depth", "back_depth"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(by_vertices.meshes[0].vertices, shifted[0])
    with pytest.raises(RenderShapeError, match="update_vertices"):
        by_vertices.update_vertices([v[:-1] for v in shifted])
    with pytest.raises(RenderError, match="update_vertices"):
        by_vertices.update_vertices(shifted[:1])


def test_back_faces_show_a_hand_inside_another_persons_chest():
    """Paper Sec. 5.2.2 / Fig. 7: person 1's hand (small sphere) is inside person 2's chest
    (big sphere). The normal render sees only person 2; the front-face-culled render sees the
    back of the hand where the hand is, and the inside back of the chest elsewhere."""
    cam = pinhole("c", 65, 300.0, eye=[0.0, 0.0, 0.0], target=[0.0, 1.0, 0.0])
    hand = pole_sphere_mesh([0.0, 3.0, 0.0], 0.1, 1, axis=[0.0, 1.0, 0.0])
    chest = pole_sphere_mesh([0.0, 3.3, 0.0], 0.5, 2, axis=[0.0, 1.0, 0.0])
    layers = render_layers(cam, [chest, hand], back_faces=True)
    assert np.all(layers.person == 2)  # the chest fills the view
    c = 32
    assert layers.depth[c, c] == pytest.approx(2.8, abs=ANALYTIC_DEPTH_TOL_M)
    assert layers.back_person[c, c] == 1
    assert layers.back_depth[c, c] == pytest.approx(3.1, abs=ANALYTIC_DEPTH_TOL_M)
    assert layers.back_unresolved == 0
    # Where the back render shows the hand is the hand's own silhouette.
    alone = render_layers(cam, [hand])
    shows_hand = layers.back_person == 1
    assert shows_hand.sum() > 250
    differ = shows_hand != alone.hit
    assert np.count_nonzero(differ) <= EDGE_MISMATCH_FRACTION * differ.size
    assert not np.any(differ & ~edge_pixels(alone.hit))
    # Elsewhere on the chest: its far side, between 3.3 m and 3.8 m deep.
    rest = layers.hit & ~edge_pixels(alone.hit) & ~alone.hit
    assert np.all(layers.back_person[rest] == 2)
    assert np.all((layers.back_depth[rest] > 3.3) & (layers.back_depth[rest] <= 3.8 + 1e-6))


def test_back_faces_of_partly_interpenetrating_spheres():
    """Sphere 1 (2.5..3.5 m on the axis) overlaps sphere 2 (3.1..4.1 m): along the axis the
    ray enters 1, enters 2, leaves 1 at 3.5 m: the first back face is person 1's far side."""
    cam = pinhole("c", 33, 60.0, eye=[0.0, 0.0, 0.0], target=[0.0, 0.0, 1.0], up=[0, 1, 0])
    s1 = pole_sphere_mesh([0.0, 0.0, 3.0], 0.5, 1, axis=[0.0, 0.0, 1.0])
    s2 = pole_sphere_mesh([0.0, 0.0, 3.6], 0.5, 2, axis=[0.0, 0.0, 1.0])
    layers = render_layers(cam, [s2, s1], back_faces=True)
    assert layers.person[16, 16] == 1 and layers.back_person[16, 16] == 1
    assert layers.back_depth[16, 16] == pytest.approx(3.5, abs=ANALYTIC_DEPTH_TOL_M)
    assert layers.depth[16, 16] == pytest.approx(2.5, abs=ANALYTIC_DEPTH_TOL_M)


def test_cast_bound_leaves_unresolved_rays_as_background(monkeypatch):
    import worker.vision.render.scene as scene_module

    cam = pinhole("c", 33, 150.0, eye=[0.0, 0.0, 0.0], target=[0.0, 1.0, 0.0])
    hand = pole_sphere_mesh([0.0, 3.0, 0.0], 0.1, 1, axis=[0.0, 1.0, 0.0])
    chest = pole_sphere_mesh([0.0, 3.3, 0.0], 0.5, 2, axis=[0.0, 1.0, 0.0])
    monkeypatch.setattr(scene_module, "MAX_BACK_FACE_CASTS", 2)
    layers = render_layers(cam, [chest, hand], back_faces=True)
    assert layers.back_unresolved > 0
    assert layers.back_person[16, 16] == 0 and np.isinf(layers.back_depth[16, 16])


# ---------------------------------------------------------------- region of interest
def test_region_of_interest_bounds_the_render_and_is_clipped():
    meshes = two_person_scene()
    for cam in golden_cameras():
        full = render_layers(cam, meshes)
        x0, y0, x1, y1 = region_of_interest(cam, meshes, margin_px=2)
        ys, xs = np.nonzero(full.hit)
        assert x0 <= xs.min() and xs.max() < x1 and y0 <= ys.min() and ys.max() < y1
        assert 0 <= x0 < x1 <= cam.width and 0 <= y0 < y1 <= cam.height
        tight = region_of_interest(cam, meshes, margin_px=0)
        assert tight[0] >= xs.min() - 1 and tight[2] <= xs.max() + 2
    inside = pinhole("c", 64, 20.0, eye=[0.0, -0.1, 1.0], target=[0.0, 1.0, 1.0])
    assert region_of_interest(inside, meshes) == (0, 0, 64, 64)  # crosses the camera plane
    far_off = pinhole("c", 64, 200.0, eye=[0.0, -3.5, 1.0], target=[3.0, 0.0, 1.0])
    assert region_of_interest(far_off, meshes) is None
    with pytest.raises(RenderError, match="margin"):
        region_of_interest(golden_cameras()[0], meshes, margin_px=-1)


# ---------------------------------------------------------------- validation
def test_bad_meshes_are_refused_with_the_field_named():
    v = np.zeros((4, 3))
    f = np.array([[0, 1, 2]])
    with pytest.raises(RenderShapeError, match=r"vertices: expected shape \(V, 3\), got \(4, 2\)"):
        RenderMesh(np.zeros((4, 2)), f, 1)
    with pytest.raises(RenderShapeError, match=r"faces: expected shape \(F, 3\)"):
        RenderMesh(v, np.array([0, 1, 2]), 1)
    with pytest.raises(RenderError, match="out of range"):
        RenderMesh(v, np.array([[0, 1, 4]]), 1)
    with pytest.raises(RenderError, match="person_id"):
        RenderMesh(v, f, 0)
    with pytest.raises(RenderShapeError, match=r"face_parts: expected shape \(1,\), got \(2,\)"):
        RenderMesh(v, f, 1, np.array([0, 1]))
    with pytest.raises(RenderError, match="NaN"):
        RenderMesh(np.full((4, 3), np.nan), f, 1)
    with pytest.raises(RenderError, match="RenderMesh"):
        SceneRenderer([v])
    with pytest.raises(RenderShapeError, match="intersect origins"):
        SceneRenderer([]).intersect(np.zeros((2, 2)), np.zeros((2, 2)))


def test_empty_scene_and_mesh_without_parts():
    cam = pinhole("c", 16, 20.0, eye=[0.0, 0.0, 0.0], target=[0.0, 1.0, 0.0])
    empty = SceneRenderer([]).render(cam, back_faces=True)
    assert not empty.hit.any() and not np.any(empty.back_person)
    plain = sphere_mesh([0.0, 3.0, 0.0], 1.0, 7, parts=False)
    layers = render_layers(cam, [plain])
    assert set(np.unique(layers.part)) <= {-1, 0} and set(np.unique(layers.person)) == {0, 7}


def test_ray_cache_reuses_and_bounds_memory():
    cams = golden_cameras()
    cache = RayCache(max_bytes=GOLDEN_SIZE * GOLDEN_SIZE * 32 + 1)
    first = cache.get(cams[0])
    assert cache.get(cams[0]) is first
    # An equal camera built separately hits the same entry.
    again = pinhole("cam0", GOLDEN_SIZE, 190.0, eye=[0.0, -3.5, 1.2], target=[0.0, 0.0, 0.9])
    assert cache.get(again) is first
    cache.get(cams[1])
    assert len(cache) == 1 and cache.get(cams[1]) is not first


def test_intersect_reports_distance_and_facing():
    renderer = SceneRenderer([pole_sphere_mesh([0.0, 0.0, 0.0], 0.5, 1, axis=[1, 0, 0])])
    hits = renderer.intersect(np.array([[-3.0, 0, 0], [0.0, 0, 0]]), np.array([[2.0, 0, 0]] * 2))
    assert hits["t"] == pytest.approx([2.5, 0.5], abs=ANALYTIC_DEPTH_TOL_M)
    assert hits["back"].tolist() == [False, True] and hits["mesh"].tolist() == [0, 0]


def test_colorize_gives_rgb_images():
    layers = render_layers(golden_cameras()[0], two_person_scene())
    for image in (
        colorize_persons(layers.person),
        colorize_parts(layers.part, layers.person),
        colorize_depth(layers.depth),
    ):
        assert image.shape == (GOLDEN_SIZE, GOLDEN_SIZE, 3) and image.dtype == np.uint8
        assert np.all(image[~layers.hit] == 0) and np.any(image[layers.hit] > 0)
    with pytest.raises(RenderShapeError):
        colorize_persons(np.zeros(4, np.uint8))


# ---------------------------------------------------------------- golden images
def write_palette_png(path: Path, index: np.ndarray, palette: np.ndarray) -> None:
    image = Image.fromarray(index.astype(np.uint8))
    image.putpalette(palette.reshape(-1).tolist())
    image.save(path, optimize=True)


def read_palette_png(path: Path) -> np.ndarray:
    with Image.open(path) as image:
        assert image.mode == "P", f"{path}: expected a palette PNG, got mode {image.mode}"
        return np.array(image)


def depth_to_png(depth: np.ndarray) -> np.ndarray:
    code = np.zeros(depth.shape, dtype=np.uint16)
    finite = np.isfinite(depth)
    code[finite] = np.round(depth[finite] / GOLDEN_DEPTH_QUANTUM_M).astype(np.uint16)
    return code


def png_to_depth(code: np.ndarray) -> np.ndarray:
    depth = code.astype(np.float64) * GOLDEN_DEPTH_QUANTUM_M
    depth[code == 0] = np.inf
    return depth


def golden_layers(layers) -> dict[str, tuple[np.ndarray, str]]:
    """layer name -> (array as stored, kind) for one camera."""
    out = {}
    for prefix in ("", "back_"):
        out[prefix + "person"] = (getattr(layers, prefix + "person"), "person")
        out[prefix + "part"] = (getattr(layers, prefix + "part").astype(np.int32) + 1, "part")
        out[prefix + "depth"] = (depth_to_png(getattr(layers, prefix + "depth")), "depth")
    return out


def save_layer(path: Path, array: np.ndarray, kind: str) -> None:
    if kind == "person":
        write_palette_png(path, array, person_palette())
    elif kind == "part":
        write_palette_png(path, array, part_palette())
    else:
        assert cv2.imwrite(str(path), array)


def load_layer(path: Path, kind: str) -> np.ndarray:
    if kind == "depth":
        code = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert code is not None and code.dtype == np.uint16, f"{path}: not a 16-bit PNG"
        return code
    return read_palette_png(path)


def contact_sheet(layers) -> np.ndarray:
    """Normal render (persons, parts, depth) over the back-face render, for people to see."""
    top = [
        colorize_persons(layers.person),
        colorize_parts(layers.part, layers.person),
        colorize_depth(layers.depth),
    ]
    bottom = [
        colorize_persons(layers.back_person),
        colorize_parts(layers.back_part, layers.back_person),
        colorize_depth(layers.back_depth),
    ]
    return np.vstack([np.hstack(top), np.hstack(bottom)])


@pytest.mark.parametrize("camera_index", [0, 1])
def test_golden_images(camera_index, artifacts):
    """Two persons (sphere interpenetrating a box), 2 cameras (one distorted), 128 x 128:
    person and part maps equal the goldens except on < EDGE_MISMATCH_FRACTION of the pixels,
    all at label edges; depth within GOLDEN_DEPTH_TOL_M wherever both hit (same budget)."""
    cam = golden_cameras()[camera_index]
    layers = SceneRenderer(two_person_scene()).render(cam, back_faces=True)
    actual = golden_layers(layers)
    out_dir = artifacts / "render"
    out_dir.mkdir(parents=True, exist_ok=True)
    Image.fromarray(contact_sheet(layers)).save(out_dir / f"render_{cam.name}_sheet.png")
    if WRITE_GOLDEN:
        GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
        for name, (array, kind) in actual.items():
            save_layer(GOLDEN_DIR / f"render_{cam.name}_{name}.png", array, kind)

    failures = []
    for prefix in ("", "back_"):
        paths = {n: GOLDEN_DIR / f"render_{cam.name}_{prefix}{n}.png" for n in actual_kinds()}
        missing = [str(p) for p in paths.values() if not p.exists()]
        if missing:
            failures.append(f"missing goldens {missing} (run with TROUPE_WRITE_GOLDEN=1)")
            continue
        g_person = load_layer(paths["person"], "person")
        g_part = load_layer(paths["part"], "part").astype(np.int32) - 1
        g_depth = png_to_depth(load_layer(paths["depth"], "depth"))
        a_person = getattr(layers, prefix + "person")
        a_part = getattr(layers, prefix + "part")
        a_depth = getattr(layers, prefix + "depth").astype(np.float64)
        both = np.isfinite(g_depth) & np.isfinite(a_depth)
        bad = (g_person != a_person) | (g_part != a_part)
        depth_error = np.zeros(bad.shape)
        depth_error[both] = np.abs(g_depth[both] - a_depth[both])
        bad |= depth_error > GOLDEN_DEPTH_TOL_M
        fraction = np.count_nonzero(bad) / bad.size
        off_edge = np.count_nonzero(bad & ~edge_pixels(label_key(g_person, g_part)))
        if fraction >= EDGE_MISMATCH_FRACTION or off_edge:
            failures.append(
                f"{prefix or 'front '}layers: {np.count_nonzero(bad)} pixels differ "
                f"({fraction:.2%}, limit {EDGE_MISMATCH_FRACTION:.2%}), {off_edge} off edges"
            )
    if failures:
        for name, (array, kind) in actual.items():
            save_layer(out_dir / f"render_{cam.name}_{name}.actual.png", array, kind)
        pytest.fail(f"camera {cam.name}: " + "; ".join(failures) + f"; actual images in {out_dir}")


def actual_kinds() -> tuple[str, ...]:
    return ("person", "part", "depth")
