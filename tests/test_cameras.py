"""Tests of worker.vision.cameras: projection against OpenCV, exact back-projection, Plücker lines,
reduced-resolution ray grids and the pixel-centre convention."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from worker.vision.cameras import Camera, CameraError, undistort_normalized

PROJECT_REL_TOL = 1e-9
"""Relative agreement with cv2.projectPoints (per point, pixel-vector norm)."""
ROUND_TRIP_PX_TOL = 1e-6
"""Back-project then project: max pixel error."""
LINE_TOL_M = 1e-9
"""Plücker residual / distance agreement, metres (points within ~20 m)."""
UNIT_TOL = 1e-12
"""Deviation of a unit vector's norm from 1."""
GRID_TOL = 1e-9
"""Agreement of ray grids computed two ways (dimensionless, unit directions)."""
RESIZE_CENTROID_TOL_PX = 0.02
"""Blob centroid after cv2.resize vs. the scaled camera's prediction, pixels."""

N_CAMERAS = 12
N_POINTS = 2000


def random_camera(rng: np.random.Generator, name: str = "cam") -> Camera:
    """A camera with random pose, intrinsics and distortion of realistic size: fields of view
    up to ~64 degrees across the long side, and a lens model that stays monotonic (invertible)
    out to the image corners."""
    width = int(rng.integers(320, 2000))
    height = int(width * rng.uniform(0.5, 1.8))
    f = rng.uniform(0.8, 1.5) * max(width, height)
    K = np.array(
        [
            [f, 0.0, (width - 1) / 2 + rng.uniform(-20, 20)],
            [0.0, f * rng.uniform(0.98, 1.02), (height - 1) / 2 + rng.uniform(-20, 20)],
            [0.0, 0.0, 1.0],
        ]
    )
    dist = np.array(
        [
            rng.uniform(-0.2, 0.2),
            rng.uniform(-0.05, 0.05),
            rng.uniform(-2e-3, 2e-3),
            rng.uniform(-2e-3, 2e-3),
            rng.uniform(-0.01, 0.01),
        ]
    )
    R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    t = rng.uniform(-3, 3, 3)
    return Camera(name, width, height, K, dist, R, t)


def points_in_view(cam: Camera, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) world points in front of ``cam`` inside (roughly) its field of view."""
    half_w = 0.5 * cam.width / cam.K[0, 0]
    half_h = 0.5 * cam.height / cam.K[1, 1]
    z = rng.uniform(0.5, 15.0, n)
    x = rng.uniform(-half_w, half_w, n) * z
    y = rng.uniform(-half_h, half_h, n) * z
    return cam.camera_to_world(np.stack([x, y, z], axis=1))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20130101)


def test_project_matches_opencv(rng):
    for i in range(N_CAMERAS):
        cam = random_camera(rng, f"c{i}")
        X = points_in_view(cam, rng, N_POINTS)
        ours = cam.project(X)
        ref = cv2.projectPoints(X, cam.rvec, cam.t, cam.K, cam.dist)[0].reshape(-1, 2)
        rel = np.linalg.norm(ours - ref, axis=1) / np.linalg.norm(ref, axis=1)
        assert rel.max() <= PROJECT_REL_TOL, f"camera {i}: max relative error {rel.max():.3g}"


def test_project_with_depth_returns_z_cam(rng):
    cam = random_camera(rng)
    X = points_in_view(cam, rng, 100)
    pixels, depth = cam.project_with_depth(X)
    np.testing.assert_allclose(depth, cam.world_to_camera(X)[:, 2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pixels, cam.project(X), rtol=0, atol=1e-12)
    assert np.all(depth > 0)


def test_world_camera_round_trip_and_center(rng):
    cam = random_camera(rng)
    X = rng.normal(size=(50, 3))
    np.testing.assert_allclose(cam.camera_to_world(cam.world_to_camera(X)), X, atol=1e-12)
    np.testing.assert_allclose(cam.world_to_camera(cam.center[None]), 0.0, atol=1e-12)
    np.testing.assert_allclose(cam.center, -cam.R.T @ cam.t, atol=1e-15)


def test_projection_matrix_matches_undistorted_projection(rng):
    cam = random_camera(rng)
    pinhole = Camera("p", cam.width, cam.height, cam.K, np.zeros(5), cam.R, cam.t)
    X = points_in_view(cam, rng, 200)
    h = np.hstack([X, np.ones((len(X), 1))]) @ cam.projection_matrix.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], pinhole.project(X), rtol=1e-12, atol=1e-9)


def test_backproject_project_round_trip(rng):
    for i in range(N_CAMERAS):
        cam = random_camera(rng, f"c{i}")
        u = rng.uniform(-0.5, cam.width - 0.5, N_POINTS)
        v = rng.uniform(-0.5, cam.height - 0.5, N_POINTS)
        pixels = np.stack([u, v], axis=1)
        origins, dirs = cam.backproject(pixels)
        np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=UNIT_TOL)
        np.testing.assert_allclose(origins, np.broadcast_to(cam.center, origins.shape), atol=1e-12)
        depth_along_ray = rng.uniform(0.5, 20.0, N_POINTS)[:, None]
        reproj, depth = cam.project_with_depth(origins + depth_along_ray * dirs)
        assert np.all(depth > 0)
        err = np.abs(reproj - pixels).max()
        assert err <= ROUND_TRIP_PX_TOL, f"camera {i}: round trip error {err:.3g} px"


def test_backprojected_ray_passes_through_the_point(rng):
    cam = random_camera(rng)
    X = points_in_view(cam, rng, 500)
    origins, dirs = cam.backproject(cam.project(X))
    to_point = X - origins
    along = np.einsum("ij,ij->i", to_point, dirs)
    assert np.all(along > 0)
    off = np.linalg.norm(to_point - along[:, None] * dirs, axis=1)
    assert off.max() <= LINE_TOL_M


def test_plucker_point_on_ray_and_distance(rng):
    cam = random_camera(rng)
    pixels = np.stack(
        [rng.uniform(0, cam.width - 1, 300), rng.uniform(0, cam.height - 1, 300)], axis=1
    )
    D, M = cam.plucker(pixels)
    np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1.0, atol=UNIT_TOL)
    s = rng.uniform(0.5, 10.0, (300, 1))
    on_ray = cam.center + s * D
    assert np.linalg.norm(np.cross(on_ray, D) - M, axis=1).max() <= LINE_TOL_M
    # Off-ray: displace by a known distance perpendicular to D.
    perp = np.cross(D, rng.normal(size=(300, 3)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    dist = rng.uniform(0.0, 2.0, 300)
    off_ray = on_ray + dist[:, None] * perp
    measured = np.linalg.norm(np.cross(off_ray, D) - M, axis=1)
    np.testing.assert_allclose(measured, dist, rtol=0, atol=LINE_TOL_M)


def test_principal_point_back_projects_to_optical_axis(rng):
    cam = random_camera(rng)
    pinhole = Camera("p", cam.width, cam.height, cam.K, np.zeros(5), cam.R, cam.t)
    _, d = pinhole.backproject(pinhole.K[:2, 2][None])
    np.testing.assert_allclose(d[0], pinhole.R[2], atol=1e-12)


def test_pixel_rays_full_grid_matches_backproject(rng):
    cam = random_camera(rng)
    rays = cam.pixel_rays()
    assert rays.shape == (cam.height, cam.width, 3)
    for v, u in [(0, 0), (cam.height - 1, cam.width - 1), (cam.height // 2, 3)]:
        _, d = cam.backproject(np.array([[u, v]], dtype=float))
        np.testing.assert_allclose(rays[v, u], d[0], atol=GRID_TOL)


def test_pixel_grid_reduced_centres():
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]])
    cam = Camera("g", 100, 80, K, np.zeros(5), np.eye(3), np.zeros(3))
    grid = cam.pixel_grid(scale=0.5)
    assert grid.shape == (40, 50, 2)
    # reduced pixel j covers full pixels 2j and 2j+1: centre at 2j + 0.5
    np.testing.assert_allclose(grid[0, :3, 0], [0.5, 2.5, 4.5], atol=1e-12)
    np.testing.assert_allclose(grid[:3, 0, 1], [0.5, 2.5, 4.5], atol=1e-12)
    roi_grid = cam.pixel_grid(scale=0.25, roi=(20, 8, 60, 48))
    assert roi_grid.shape == (10, 10, 2)
    np.testing.assert_allclose(roi_grid[0, 0], [20 + 1.5, 8 + 1.5], atol=1e-12)


def test_pixel_rays_reduced_equals_scaled_camera(rng):
    cam = random_camera(rng)
    cam = Camera("even", 640, 480, cam.K, cam.dist, cam.R, cam.t)
    for scale in (0.5, 0.25):
        np.testing.assert_allclose(
            cam.pixel_rays(scale), cam.scaled(scale).pixel_rays(), rtol=0, atol=GRID_TOL
        )


def test_pixel_rays_roi_is_a_crop_of_the_full_grid(rng):
    cam = random_camera(rng)
    x0, y0 = 17, 11
    x1, y1 = x0 + 40, y0 + 30
    np.testing.assert_allclose(
        cam.pixel_rays(roi=(x0, y0, x1, y1)),
        cam.pixel_rays()[y0:y1, x0:x1],
        rtol=0,
        atol=GRID_TOL,
    )


def test_scaled_camera_formula(rng):
    cam = random_camera(rng)
    X = points_in_view(cam, rng, 100)
    for factor in (0.5, 0.25, 2.0):
        small = cam.scaled(factor)
        sx, sy = small.width / cam.width, small.height / cam.height
        expected = np.stack(
            [
                sx * (cam.project(X)[:, 0] + 0.5) - 0.5,
                sy * (cam.project(X)[:, 1] + 0.5) - 0.5,
            ],
            axis=1,
        )
        np.testing.assert_allclose(small.project(X), expected, rtol=0, atol=1e-9)


def test_scaled_camera_matches_cv2_resize():
    """A blob at a sub-pixel position lands where the scaled camera says after cv2.resize."""
    h, w = 96, 128
    u0, v0 = 40.3, 25.7
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.exp(-((uu - u0) ** 2 + (vv - v0) ** 2) / (2 * 3.0**2))
    small = cv2.resize(img, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    sv, su = np.mgrid[0 : h // 2, 0 : w // 2].astype(np.float64)
    cu, cv = (small * su).sum() / small.sum(), (small * sv).sum() / small.sum()
    K = np.array([[100.0, 0, u0], [0, 100.0, v0], [0, 0, 1]])
    cam = Camera("b", w, h, K, np.zeros(5), np.eye(3), np.zeros(3))
    # the point on the optical axis projects to (u0, v0) at full resolution
    pred = cam.scaled(0.5).project(np.array([[0.0, 0.0, 1.0]]))[0]
    assert abs(pred[0] - cu) <= RESIZE_CENTROID_TOL_PX
    assert abs(pred[1] - cv) <= RESIZE_CENTROID_TOL_PX


def test_look_at_sees_target_at_principal_point():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    cam = Camera.look_at("l", 640, 480, K, eye=[3.0, -2.0, 2.0], target=[0.0, 0.0, 1.0])
    px, depth = cam.project_with_depth(np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(px[0], [319.5, 239.5], atol=1e-9)
    assert depth[0] > 0
    # world up appears upward in the image (v decreases)
    above = cam.project(np.array([[0.0, 0.0, 1.5]]))[0]
    assert above[1] < px[0, 1]
    assert np.linalg.det(cam.R) == pytest.approx(1.0, abs=1e-12)


def test_rejects_bad_shapes_and_values():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    good = dict(name="x", width=640, height=480, K=K, dist=np.zeros(5), R=np.eye(3), t=np.zeros(3))
    cam = Camera(**good)
    with pytest.raises(CameraError, match=r"expected shape \(N, 3\), got \(4, 2\)"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(CameraError, match=r"expected shape \(N, 2\)"):
        cam.backproject(np.zeros((4, 3)))
    with pytest.raises(CameraError, match=r"K expected shape \(3, 3\), got \(2, 3\)"):
        Camera(**{**good, "K": K[:2]})
    with pytest.raises(CameraError, match="not orthonormal"):
        Camera(**{**good, "R": np.eye(3) * 1.1})
    with pytest.raises(CameraError, match="det"):
        Camera(**{**good, "R": np.diag([1.0, 1.0, -1.0])})
    with pytest.raises(CameraError, match="NaN"):
        Camera(**{**good, "t": np.array([0.0, np.nan, 0.0])})
    with pytest.raises(CameraError, match="width"):
        Camera(**{**good, "width": 0})
    with pytest.raises(CameraError, match="roi"):
        cam.pixel_rays(roi=(0, 0, 700, 10))
    with pytest.raises(CameraError, match="scale"):
        cam.pixel_rays(scale=0.0)


def test_arrays_are_read_only(rng):
    cam = random_camera(rng)
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0


def test_undistort_refuses_non_invertible_region():
    # x (1 + k1 x^2) with k1 = -1 peaks at 0.385 near x = 0.577: 0.5 is unreachable
    with pytest.raises(CameraError, match="not invertible"):
        undistort_normalized(np.array([[0.5, 0.0]]), np.array([-1.0, 0, 0, 0, 0]))
