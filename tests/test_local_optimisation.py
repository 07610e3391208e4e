"""Local pose optimisation (paper Sec. 4.1.1, eq. (3)-(4)), its correspondences and the AR
prediction of its regulariser, on rendered frames of the parametric human."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from worker.vision.body.human_skeleton import BODY_PARTS
from worker.vision.body.human_template import human_template
from worker.vision.body.twists import exp_twist, log_twist
from worker.vision.calibration.ring import synthetic_ring
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.synth.scene import Studio, cloth_texture, clothing_palettes, face_shading
from worker.vision.tracking.correspondences import (
    CONTOUR,
    TEXTURE,
    ContourGenerator,
    Correspondences,
    Features,
    contour_correspondences,
    detect_features,
    match_features,
    texture_correspondences,
)
from worker.vision.tracking.local_optimisation import (
    LocalOptimisationError,
    compose_update,
    gauss_newton_step,
    local_optimisation,
    point_jacobian,
    point_to_ray_residuals,
)
from worker.vision.tracking.observations import observe
from worker.vision.tracking.prediction import PredictionError, fit_autoregression, predict_pose
from worker.vision.tracking.profiles import profile
from worker.vision.tracking.settings import TrackingSettings

# Tolerances and scene sizes, all in one place.
JOINT_ERROR_MM = 10.0  # mean joint position error after the local optimisation (brief)
JOINT_ERROR_MAX_MM = 20.0  # worst joint after it
INITIAL_ERROR_MIN_MM = 40.0  # the perturbation must be a real one
ENERGY_DROP = 0.2  # final contour energy below this share of the initial one
JACOBIAN_TOL = 1e-5  # finite differences vs analytic dX/dTheta, metres per radian
EXACT_RAYS_M = 1e-7  # Gauss-Newton on exact (noise-free) point-to-ray data, metres
SIFT_WITHIN_PX = 2.0  # a texture correspondence is right within this of the true vertex
SIFT_CORRECT_SHARE = 0.8  # share of texture correspondences that must be right (brief)
SIFT_MIN_MATCHES = 30
TEXTURE_SPEEDUP = 0.5  # contour energy after 3 iterations, with / without texture  # matches over all views of the textured pair
CONTOUR_MATCH_PX = 1.5  # at the true pose, matched contour points lie this close
PREDICTION_EXACT = 1e-9  # AR prediction of exactly quadratic / screw motions
AR_FIT_TOL = 1e-6  # least-squares AR fit of noise-free AR(3) data

N_CAMERAS = 8
SIZE_PX = 200  # the views of the pose-recovery tests (brief: 8 views, 200 x 200)
SIFT_CAMERAS = 4
SIFT_SIZE_PX = 400  # SIFT needs the cloth print resolved (6 cm wavelength ~ 6 px here)
DEG = np.pi / 180.0

#: The known pose change: root 3 cm, several joints 5-10 degrees (joint name, axis, degrees).
POSE_CHANGE = (
    ("spine", 0, 5.0),
    ("neck", 0, 8.0),
    ("shoulder_l", 1, 8.0),
    ("elbow_l", 0, 10.0),
    ("shoulder_r", 0, -8.0),
    ("elbow_r", 0, 6.0),
    ("hip_l", 1, 6.0),
    ("hip_r", 0, 8.0),
)
ROOT_SHIFT_M = (0.03, -0.02, 0.01)


def _ring(n: int, size: int):
    return list(
        synthetic_ring(
            n, size, size, radius=4.2, heights=(1.0, 2.2), look_at=(0, 0, 0.95), fov_deg=52, seed=0
        ).cameras
    )


def _dof(skeleton, joint: str, axis: int) -> int:
    return skeleton.dof_slices[skeleton.index[joint]].start + axis


def _changed_pose(skeleton) -> np.ndarray:
    theta = skeleton.zero_pose()
    theta[:3] = ROOT_SHIFT_M
    for joint, axis, degrees in POSE_CHANGE:
        theta[_dof(skeleton, joint, axis)] = degrees * DEG
    return theta


def _joint_error_mm(skeleton, theta_a, theta_b) -> np.ndarray:
    diff = skeleton.joint_positions(theta_a) - skeleton.joint_positions(theta_b)
    return np.linalg.norm(diff, axis=1) * 1000.0


@pytest.fixture(scope="module")
def template():
    return human_template()


@pytest.fixture(scope="module")
def scene(template):
    """8 silhouettes of the changed pose and the local optimisation from the reference pose."""
    skeleton = template.skeleton
    theta_true = _changed_pose(skeleton)
    cameras = _ring(N_CAMERAS, SIZE_PX)
    renderer = SceneRenderer([RenderMesh(template.pose(theta_true), template.faces, 1)])
    observations = [observe(c, renderer.render(c).person > 0) for c in cameras]
    theta0 = skeleton.zero_pose()
    result = local_optimisation(
        template,
        theta0,
        observations,
        theta_prediction=theta0,
        texture=None,
        settings=TrackingSettings(),
    )
    return {
        "theta_true": theta_true,
        "theta0": theta0,
        "observations": observations,
        "result": result,
    }


# ----------------------------------------------------------------------------- pose recovery
def test_recovers_a_known_small_pose_change(template, scene):
    skeleton = template.skeleton
    before = _joint_error_mm(skeleton, scene["theta0"], scene["theta_true"])
    after = _joint_error_mm(skeleton, scene["result"].theta, scene["theta_true"])
    assert before.mean() > INITIAL_ERROR_MIN_MM
    assert after.mean() < JOINT_ERROR_MM, f"mean joint error {after.mean():.2f} mm"
    assert after.max() < JOINT_ERROR_MAX_MM, f"worst joint error {after.max():.2f} mm"


def test_energy_decreases_monotonically(scene):
    result = scene["result"]
    energies = np.asarray(result.energies)
    assert result.iterations >= 2
    assert len(energies) == result.iterations + 1
    assert np.all(np.diff(energies) <= 0.0), energies
    assert energies[-1] < ENERGY_DROP * energies[0], energies


def test_result_stays_inside_joint_limits(template, scene):
    skeleton = template.skeleton
    theta = scene["result"].theta
    assert np.all(theta >= skeleton.lower_limits) and np.all(theta <= skeleton.upper_limits)


def test_returned_correspondences_are_at_the_final_pose(template, scene):
    result = scene["result"]
    assert np.allclose(result.vertices, template.pose(result.theta))
    contour = result.correspondences.contour
    assert len(contour) > 0 and np.all(contour.kind == CONTOUR)
    assert set(np.unique(contour.camera)) == set(range(N_CAMERAS))


def test_contour_correspondences_at_the_true_pose_are_close(template, scene):
    vertices = template.pose(scene["theta_true"])
    corr = contour_correspondences(
        vertices,
        ContourGenerator(template.faces),
        scene["observations"],
        search_px=TrackingSettings().local.contour_search_px,
    )
    assert len(corr) > 100 * N_CAMERAS
    gaps = []
    for c, obs in enumerate(scene["observations"]):
        rows = corr.camera == c
        gaps.append(
            np.linalg.norm(
                obs.camera.project(vertices[corr.vertex[rows]]) - corr.pixel[rows], axis=1
            )
        )
    gaps = np.concatenate(gaps)
    assert np.median(gaps) < CONTOUR_MATCH_PX / 2 and np.percentile(gaps, 95) < CONTOUR_MATCH_PX
    # matched image normals are unit vectors
    assert np.allclose(np.linalg.norm(corr.normal, axis=1), 1.0)


# ----------------------------------------------------------------------------- linearisation
def test_point_jacobian_matches_finite_differences(template):
    skeleton = template.skeleton
    rng = np.random.default_rng(3)
    low = np.where(np.isfinite(skeleton.lower_limits), skeleton.lower_limits, -1.0)
    high = np.where(np.isfinite(skeleton.upper_limits), skeleton.upper_limits, 1.0)
    theta = rng.uniform(low + 0.05, high - 0.05) * 0.3
    theta[:6] = rng.normal(size=6) * 0.2
    rows = rng.choice(template.n_vertices, 300, replace=False)
    bones = template.dominant_bone[rows]

    def rigid(th):
        T = skeleton.forward_kinematics(th)[bones]
        return np.einsum("nab,nb->na", T[:, :3, :3], template.vertices[rows]) + T[:, :3, 3]

    X = rigid(theta)
    J = point_jacobian(skeleton, theta, X, bones)
    eps = 1e-6
    numeric = np.empty_like(J)
    for k in range(skeleton.n_dof):
        step = np.zeros(skeleton.n_dof)
        step[k] = eps
        numeric[:, :, k] = (rigid(compose_update(theta, step, skeleton)) - X) / eps
    assert np.max(np.abs(J - numeric)) < JACOBIAN_TOL


def test_gauss_newton_converges_on_exact_rays(template):
    """Noise-free fixed correspondences of a rigid pose: Gauss-Newton on eq. (4) is exact."""
    skeleton = template.skeleton
    cameras = _ring(N_CAMERAS, SIZE_PX)
    theta_true = _changed_pose(skeleton)
    bones = template.dominant_bone
    reference = template.vertices[::5]
    bones = bones[::5]

    def rigid(th):
        T = skeleton.forward_kinematics(th)[bones]
        return np.einsum("nab,nb->na", T[:, :3, :3], reference) + T[:, :3, 3]

    target = rigid(theta_true)
    D, M = [], []
    for camera in cameras:
        d, m = camera.plucker(camera.project(target))
        D.append(d)
        M.append(m)
    D, M = np.concatenate(D), np.concatenate(M)
    n_cam = len(cameras)
    theta = skeleton.zero_pose()
    for _ in range(10):
        X = np.tile(rigid(theta), (n_cam, 1))
        delta = gauss_newton_step(
            skeleton,
            theta,
            X,
            np.tile(bones, n_cam),
            D,
            M,
            np.ones(len(X)),
            theta_true,
            beta=1e-6,
        )
        theta = compose_update(theta, delta, skeleton)
    residual = point_to_ray_residuals(np.tile(rigid(theta), (n_cam, 1)), D, M)
    assert np.max(np.linalg.norm(residual, axis=1)) < EXACT_RAYS_M
    assert np.max(_joint_error_mm(skeleton, theta, theta_true)) < EXACT_RAYS_M * 1000.0


def test_root_update_composes_on_the_left(template):
    skeleton = template.skeleton
    theta = skeleton.zero_pose()
    theta[:6] = [0.1, -0.2, 0.05, 0.3, -0.1, 0.2]
    delta = np.zeros(skeleton.n_dof)
    delta[:6] = [0.01, 0.02, -0.03, 0.05, 0.02, -0.04]
    out = compose_update(theta, delta, skeleton)
    assert np.allclose(exp_twist(out[:6]), exp_twist(delta[:6]) @ exp_twist(theta[:6]))


def test_rejects_bad_shapes(template, scene):
    with pytest.raises(LocalOptimisationError, match=r"theta_init: expected shape \(39,\)"):
        local_optimisation(
            template,
            np.zeros(5),
            scene["observations"],
            theta_prediction=template.skeleton.zero_pose(),
            texture=None,
        )
    with pytest.raises(LocalOptimisationError, match="at least one view"):
        local_optimisation(
            template,
            template.skeleton.zero_pose(),
            [],
            theta_prediction=template.skeleton.zero_pose(),
            texture=None,
        )


# ----------------------------------------------------------------------------- SIFT texture
def _textured_frame(template, theta, camera, renderer, plate):
    """RGB uint8 frame of the posed template over ``plate`` (H, W, 3) float: per-pixel cloth
    print evaluated at the reference-pose surface point (barycentric), Lambert shading per face.
    Also returns the person mask."""
    posed = template.pose(theta)
    renderer.update([RenderMesh(posed, template.faces, 1)])
    layers = renderer.render(camera)
    image = plate.copy()
    hit = layers.face >= 0
    ys, xs = np.nonzero(hit)
    face = layers.face[hit]
    origin, direction = camera.backproject(np.stack([xs, ys], axis=1).astype(np.float64))
    point = origin + direction * (layers.depth[hit] / (direction @ camera.R[2]))[:, None]
    tri = posed[template.faces[face]]
    e1, e2, ep = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], point - tri[:, 0]
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    p1, p2 = (ep * e1).sum(1), (ep * e2).sum(1)
    den = d11 * d22 - d12 * d12
    b1, b2 = (d22 * p1 - d12 * p2) / den, (d11 * p2 - d12 * p1) / den
    ref = template.vertices[template.faces[face]]
    surface = (1 - b1 - b2)[:, None] * ref[:, 0] + b1[:, None] * ref[:, 1] + b2[:, None] * ref[:, 2]
    print_ = cloth_texture(surface, np.array([0.3, 1.1, 2.0]))
    albedo = template.colors[template.faces[face]].mean(axis=1)
    shade = face_shading(posed, template.faces)[face]
    image[hit] = albedo * (print_ * shade)[:, None]
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8), hit


@pytest.fixture(scope="module")
def textured_pair():
    palette = clothing_palettes(1, np.random.default_rng(0), similar_tones=False, identical=False)
    template = human_template(colors=palette[0])
    skeleton = template.skeleton
    theta_a = skeleton.zero_pose()
    theta_a[_dof(skeleton, "shoulder_l", 1)] = 0.2
    theta_b = theta_a.copy()
    theta_b[:3] += [0.02, 0.01, 0.0]
    theta_b[5] += 0.05
    theta_b[_dof(skeleton, "elbow_l", 0)] += 0.15
    theta_b[_dof(skeleton, "hip_r", 0)] += 0.1
    cameras = _ring(SIFT_CAMERAS, SIFT_SIZE_PX)
    studio = Studio(np.random.default_rng(1))
    renderer = SceneRenderer([RenderMesh(template.vertices, template.faces, 1)])
    features_a, features_b, frames = [], [], []
    for camera in cameras:
        plate = studio.background(camera)
        image_a, mask_a = _textured_frame(template, theta_a, camera, renderer, plate)
        image_b, mask_b = _textured_frame(template, theta_b, camera, renderer, plate)
        features_a.append(detect_features(image_a, mask_a))
        features_b.append(detect_features(image_b, mask_b))
        frames.append((image_a, image_b))
    matches = texture_correspondences(
        template.pose(theta_a),
        template.faces,
        cameras,
        features_a,
        features_b,
        ratio=TrackingSettings().local.sift_ratio,
    )
    return {
        "template": template,
        "cameras": cameras,
        "theta_b": theta_b,
        "matches": matches,
        "frames": frames,
    }


def test_sift_correspondences_are_mostly_correct(textured_pair, artifacts):
    template = textured_pair["template"]
    cameras = textured_pair["cameras"]
    matches = textured_pair["matches"]
    posed_b = template.pose(textured_pair["theta_b"])
    assert len(matches) >= SIFT_MIN_MATCHES
    assert np.all(matches.kind == TEXTURE)
    error = np.zeros(len(matches))
    for c, camera in enumerate(cameras):
        rows = matches.camera == c
        error[rows] = np.linalg.norm(
            camera.project(posed_b[matches.vertex[rows]]) - matches.pixel[rows], axis=1
        )
    share = float(np.mean(error < SIFT_WITHIN_PX))
    assert share > SIFT_CORRECT_SHARE, f"{share:.2f} of {len(matches)} within {SIFT_WITHIN_PX} px"
    # picture for people: frame t+1 of view 0 with the matched pixels (green: right, red: wrong)
    image = cv2.cvtColor(textured_pair["frames"][0][1], cv2.COLOR_RGB2BGR)
    for pixel, err in zip(
        matches.pixel[matches.camera == 0], error[matches.camera == 0], strict=True
    ):
        colour = (0, 200, 0) if err < SIFT_WITHIN_PX else (0, 0, 255)
        cv2.circle(image, tuple(int(v) for v in np.rint(pixel)), 3, colour, 1)
    cv2.imwrite(str(artifacts / "local_optimisation_sift_matches.png"), image)


def test_texture_matches_tie_features_to_visible_vertices(textured_pair):
    template = textured_pair["template"]
    parts = np.asarray(BODY_PARTS)[template.vertex_parts[textured_pair["matches"].vertex]]
    # every match sits on the body; the clothed parts carry the print
    assert len(set(parts)) >= 3


def test_match_features_ratio_and_cross_check():
    rng = np.random.default_rng(0)
    base = rng.random((20, 128)).astype(np.float32)
    a = Features(rng.random((20, 2)), base)
    b = Features(rng.random((21, 2)), np.vstack([base[::-1] + 0.001, base[:1] + 0.0011]))
    pairs = match_features(a, b, ratio=0.75)
    # feature 0 has two near-identical candidates in b: the ratio test drops it
    assert 0 not in pairs[:, 0]
    assert len(pairs) == 19
    assert np.all(pairs[:, 1] == 19 - pairs[:, 0])


HEAD_RADIUS_PX = 40  # a dark disc (hair seen from behind) on top of a printed torso
HEAD_CENTRE_PX = (100, 60)
TORSO_BOX_PX = (50, 95, 150, 280)  # x0, y0, x1, y1
PRINT_BLUR_PX = 2.0  # the torso's print: Gaussian-blurred noise, std 60 grey levels
PRINT_STD = 60.0


def test_keypoints_whose_blob_reaches_the_silhouette_are_dropped():
    """The dark disc of a head gives a SIFT blob at its centre about as large as the disc: it
    follows the occluding contour, not the surface (on a turning head it holds the face
    back). min_inside_sizes = 1 drops every keypoint closer to the mask's edge than its size,
    that blob among them, and keeps most of the print."""
    rng = np.random.default_rng(0)
    h, w = 300, 200
    yy, xx = np.mgrid[:h, :w]
    cx, cy = HEAD_CENTRE_PX
    head = (xx - cx) ** 2 + (yy - cy) ** 2 <= HEAD_RADIUS_PX**2
    x0, y0, x1, y1 = TORSO_BOX_PX
    body = head | ((xx >= x0) & (xx < x1) & (yy >= y0) & (yy < y1))
    texture = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)), (0, 0), PRINT_BLUR_PX)
    image = np.full((h, w), 220.0)
    image[body] = 120.0 + PRINT_STD * (texture / texture.std())[body]
    image[head] = 40.0
    image = np.clip(image, 0, 255).astype(np.uint8)
    everything = detect_features(image, body)
    inside = detect_features(image, body, min_inside_sizes=1.0)
    assert len(everything) // 2 < len(inside) < len(everything)
    edge = cv2.distanceTransform(body.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    at = lambda f: edge[f.points[:, 1].astype(int), f.points[:, 0].astype(int)]  # noqa: E731
    assert np.all(at(inside) >= inside.sizes)
    near = 0.25 * HEAD_RADIUS_PX
    near_head = lambda f: np.linalg.norm(f.points - HEAD_CENTRE_PX, axis=1) < near  # noqa: E731
    assert np.any(near_head(everything) & (everything.sizes > HEAD_RADIUS_PX))
    assert not np.any(near_head(inside))


def test_texture_speeds_up_the_first_iteration(textured_pair):
    """With SIFT matches (alpha = 2 in the first iteration) the optimisation gets there sooner:
    measured contour energy after 3 iterations ~13 mm^2 with texture, ~90 mm^2 without."""
    template = textured_pair["template"]
    skeleton = template.skeleton
    cameras = textured_pair["cameras"]
    theta_b = textured_pair["theta_b"]
    renderer = SceneRenderer([RenderMesh(template.pose(theta_b), template.faces, 1)])
    observations = [observe(c, renderer.render(c).person > 0) for c in cameras]
    theta_a = theta_b.copy()
    theta_a[:3] -= [0.02, 0.01, 0.0]
    theta_a[5] -= 0.05
    theta_a[_dof(skeleton, "elbow_l", 0)] -= 0.15
    theta_a[_dof(skeleton, "hip_r", 0)] -= 0.1
    runs = {}
    for name, texture in (("contour", None), ("texture", textured_pair["matches"])):
        runs[name] = local_optimisation(
            template,
            theta_a,
            observations,
            theta_prediction=theta_a,
            texture=texture,
            settings=TrackingSettings(),
        )
    assert runs["texture"].iterations >= 3 and runs["contour"].iterations >= 3
    assert runs["texture"].energies[3] < TEXTURE_SPEEDUP * runs["contour"].energies[3]
    assert runs["texture"].texture_inliers > SIFT_CORRECT_SHARE * len(textured_pair["matches"])
    after = _joint_error_mm(skeleton, runs["texture"].theta, theta_b)
    assert after.mean() < JOINT_ERROR_MM


WRONG_MATCHES_PER_VIEW = 100
WRONG_MATCH_PX = 35.0  # inside the first iteration's 40 px gate, outside the later 6 px


def _wrong_texture(template, theta, cameras, seed: int = 0) -> Correspondences:
    """Texture matches that point far away: per view WRONG_MATCHES_PER_VIEW random vertices,
    each matched to its projection at ``theta`` moved WRONG_MATCH_PX in a random direction."""
    rng = np.random.default_rng(seed)
    posed = template.pose(theta)
    vertex, camera, pixel = [], [], []
    for c, cam in enumerate(cameras):
        v = rng.choice(len(posed), WRONG_MATCHES_PER_VIEW, replace=False)
        angle = rng.uniform(0.0, 2.0 * np.pi, len(v))
        offset = WRONG_MATCH_PX * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        vertex.append(v)
        camera.append(np.full(len(v), c))
        pixel.append(cam.project(posed[v]) + offset)
    n = WRONG_MATCHES_PER_VIEW * len(cameras)
    return Correspondences(
        np.concatenate(vertex), np.concatenate(camera), np.concatenate(pixel), np.full(n, TEXTURE)
    )


def test_rejected_texture_led_first_iteration_is_retried_with_alpha_after(template, scene):
    """Wrong SIFT matches with alpha_first = 2 make every halving of the first step raise the
    energy (docs/notes/rigs.md, Xbot p2 frame 3). Without the retry the pose stays at the
    start (56 mm off); retried with alpha_after it converges (measured 3.6 mm, 5 iterations)."""
    skeleton = template.skeleton
    cameras = [o.camera for o in scene["observations"]]
    texture = _wrong_texture(template, scene["theta0"], cameras)
    runs = {}
    for retry in (False, True):
        settings = TrackingSettings()
        local = settings.local.model_copy(update={"retry_first_with_alpha_after": retry})
        runs[retry] = local_optimisation(
            template,
            scene["theta0"],
            scene["observations"],
            theta_prediction=scene["theta0"],
            texture=texture,
            settings=settings.model_copy(update={"local": local}),
        )
    plain, retried = runs[False], runs[True]
    assert plain.iterations == 0
    assert np.array_equal(plain.theta, scene["theta0"])
    assert plain.notes == ["iteration 0: no step lowered the energy, stopped"]
    assert not any("retried" in note for note in plain.notes)
    assert retried.iterations >= 2
    assert "retried with alpha 0.1" in retried.notes[0]
    assert np.all(np.diff(retried.energies) <= 0.0), retried.energies
    assert retried.energies[-1] < ENERGY_DROP * retried.energies[0]
    after = _joint_error_mm(skeleton, retried.theta, scene["theta_true"])
    assert after.mean() < JOINT_ERROR_MM, f"mean joint error {after.mean():.2f} mm"
    assert after.max() < JOINT_ERROR_MAX_MM, f"worst joint error {after.max():.2f} mm"


def test_paper_profile_does_not_retry_the_first_iteration():
    assert TrackingSettings().local.retry_first_with_alpha_after
    assert not profile("paper").tracking.local.retry_first_with_alpha_after


def test_correspondences_table_keeps_rows_together():
    a = Correspondences([1, 2], [0, 1], [[1.0, 2.0], [3.0, 4.0]], [CONTOUR, TEXTURE])
    b = Correspondences.concatenate([a, Correspondences.empty(), a.select(np.array([1]))])
    assert len(b) == 3 and b.vertex.tolist() == [1, 2, 2]
    assert b.contour.vertex.tolist() == [1] and b.texture.pixel.tolist() == [[3, 4], [3, 4]]
    with pytest.raises(ValueError, match="camera: 1 rows, vertex has 2"):
        Correspondences([1, 2], [0], [[1.0, 2.0], [3.0, 4.0]], [0, 0])


# ----------------------------------------------------------------------------- prediction
def test_prediction_extrapolates_constant_acceleration():
    t = np.arange(4) * 0.04
    angles = 0.1 + 0.8 * t[:, None] - 2.0 * t[:, None] ** 2 * np.arange(1, 6)
    history = np.zeros((4, 11))
    history[:, 6:] = angles
    # root: a constant screw motion (rotation and translation growing linearly)
    screw = np.array([0.3, -0.1, 0.2, 0.0, 0.4, 1.0])
    for i, ti in enumerate(t):
        history[i, :6] = log_twist(
            exp_twist(screw * ti) @ exp_twist(np.array([0, 0, 0.9, 0, 0, 0]))
        )
    predicted = predict_pose(history[:3])
    assert np.max(np.abs(predicted - history[3])) < PREDICTION_EXACT


def test_prediction_with_a_short_history():
    one = np.zeros((1, 8))
    one[0, 6:] = [0.2, -0.1]
    assert np.allclose(predict_pose(one), one[0])
    two = np.vstack([one, one + np.r_[np.zeros(6), 0.1, 0.1]])
    assert np.allclose(predict_pose(two)[6:], [0.4, 0.1])
    with pytest.raises(PredictionError, match=r"expected shape \(T, D\)"):
        predict_pose(np.zeros((0, 8)))


def test_autoregression_fit_recovers_coefficients():
    rng = np.random.default_rng(1)
    a = np.array([1.6, -0.9, 0.25])
    x = np.zeros((60, 10))
    x[:3, 6:] = rng.normal(size=(3, 4))
    for t in range(3, 60):
        x[t, 6:] = a[0] * x[t - 1, 6:] + a[1] * x[t - 2, 6:] + a[2] * x[t - 3, 6:]
    fitted = fit_autoregression(x, order=3, ridge=0.0)
    assert np.max(np.abs(fitted - a)) < AR_FIT_TOL


ARM_WIDTH_PX = 14  # a forearm at 640 x 640 and 4 m: about 14 px across
EDGE_DEPTH_PX = 2.0  # keypoints this close to the edge describe the contour


def test_body_relative_filter_keeps_thin_limbs_middle():
    """On a coarse print on a strip a few keypoint sizes wide the absolute test
    (min_inside_sizes = 1) keeps about a quarter of the keypoints; the body-relative one
    (min_inside_relative = 0.5) also keeps those along the middle (measured 19 of 70 against
    45), still none at the edge."""
    rng = np.random.default_rng(1)
    h, w = 120, 400
    strip = np.zeros((h, w), bool)
    strip[60 - ARM_WIDTH_PX // 2 : 60 + ARM_WIDTH_PX // 2, 20:380] = True
    texture = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)), (0, 0), 3.0)
    image = np.full((h, w), 220.0)
    image[strip] = 120.0 + PRINT_STD * (texture / texture.std())[strip]
    image = np.clip(image, 0, 255).astype(np.uint8)
    absolute = detect_features(image, strip, min_inside_sizes=1.0)
    relative = detect_features(image, strip, min_inside_sizes=1.0, min_inside_relative=0.5)
    assert len(relative) >= 2 * len(absolute) > 0
    edge = cv2.distanceTransform(strip.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    depth = edge[relative.points[:, 1].astype(int), relative.points[:, 0].astype(int)]
    assert depth.min() >= EDGE_DEPTH_PX
