"""Silhouette energy E_S (eq. (7)-(8)) and interacting simulated annealing (Sec. 4.1.2).

Scene: the parametric human, right elbow bent 80 deg and left knee 57 deg, rendered (full
template mesh) by 8 ring cameras at 200 x 200; E_S is evaluated on the 1000-vertex energy mesh
at render_scale 1 (a 200-pixel grid here is about the 0.25 grid of a 1000 x 1000 camera: one
grid pixel ~ 2 cm at 4.2 m). The wrong local minima are a limb twisted about its own bone axis
(upper arm -120 deg, thigh 180 deg), the case of paper Fig. 3: the bent forearm / shank points
the wrong way and contour correspondences cannot turn it back. Checked outside these tests (the
local optimiser belongs to another module): worker.vision.tracking.local_optimisation started there,
on these silhouettes, without texture, keeps them (limb errors 731 and 541 mm after it, from
759 and 725 mm); at 75 / 80 deg twists it recovers by itself. The prediction is the truth with
8 deg of seeded noise per DoF.
Silhouette overlays of the recovery go to ``tests/artifacts/global_optimisation/`` (grey:
silhouette; red: the wrong minimum; blue: the prediction; green: the result).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from body_scenes import body_ring, joint_dofs
from scipy.spatial.transform import Rotation

from worker.vision.body.human_template import human_template
from worker.vision.body.skinning import dual_quaternion_skinning, linear_blend_skinning
from worker.vision.cameras import Camera
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.global_optimisation import (
    GlobalOptimisationError,
    annealing_beta,
    energy_render_scale,
    global_optimisation,
    isa_select,
    particle_count,
)
from worker.vision.tracking.observations import observe
from worker.vision.tracking.settings import GlobalOptimisationSettings, TrackingSettings
from worker.vision.tracking.silhouette_energy import (
    SilhouetteEnergy,
    SilhouetteEnergyError,
    build_energy_mesh,
    energy_mesh,
    moving_joints,
    paired_half_edges,
    silhouette_energy,
    skin_batch,
    visible_parts_from_layers,
)

# ---------------------------------------------------------------- tolerances (one place)
LIMB_ERROR_MM = 30.0
"""Largest error of the recovered limb's joints (elbow / knee, wrist / ankle, hand / foot tip)."""

START_ERROR_MM = 150.0
"""The wrong minimum must be at least this far off (so that the recovery means something)."""

SKINNING_TOL_M = 1e-12
"""Batched skinning against worker.vision.body.skinning, metres."""

ENERGY_TOL = 1e-9
"""Equal energies (same render, different evaluation paths), absolute."""

SELF_ENERGY_TOL = 1e-12
"""E_S of a pose on the silhouettes rendered from the same mesh at the same grid."""

DECIMATED_SELF_ENERGY_MAX = 1.5
"""E_S of the true pose, 1000-vertex energy mesh on full-mesh silhouettes (measured 0.92 here;
lambda = 80 times the 1.2 % of silhouette grid pixels the decimated surface leaves uncovered)."""

DECIMATED_IOU_MIN = 0.97
"""Silhouette IoU of the energy mesh against the full template, per view."""

RASTER_PIXEL_SLACK = 1
"""Grid pixels per view where scan conversion and ray casting may disagree (a pixel centre on
a projected edge)."""

ROOT_ERROR_M = 0.01
"""Root translation error after the global optimisation of the root twist, metres."""

# ---------------------------------------------------------------- scene constants
LAMBDA_F = 80.0
N_CAMERAS = 8
IMAGE_SIZE_PX = 200
RENDER_SCALE = 1.0
PREDICTION_NOISE_RAD = np.deg2rad(8.0)
ARM_TWIST_DEG = -120.0
LEG_TWIST_DEG = 180.0
PERTURBATION_RAD = (0.0, 0.05, 0.1, 0.2, 0.4)
PERTURBATION_SAMPLES = 16
OVERLAY_ZOOM = 3


def _twisted(skeleton, theta: np.ndarray, joint: str, axis, degrees: float) -> np.ndarray:
    """theta with ``joint`` turned by ``degrees`` about ``axis`` (reference-pose bone axis)
    before its own rotation: the limb twisted about itself (joint frames are the world's)."""
    out = theta.copy()
    dof = joint_dofs(skeleton, joint)
    rotation = Rotation.from_euler("XYZ", theta[dof]) * Rotation.from_rotvec(
        np.deg2rad(degrees) * np.asarray(axis, dtype=np.float64)
    )
    out[dof] = rotation.as_euler("XYZ")  # the joint's DoF are exp(x) exp(y) exp(z)
    return out


def _limb_error_mm(skeleton, theta, truth, joints: tuple[str, ...], tip_joint: str) -> float:
    """Largest position error of ``joints`` and of the tip of ``tip_joint``'s bone, mm."""
    index = [skeleton.index[n] for n in joints]
    errors = list(
        np.linalg.norm(
            skeleton.joint_positions(theta)[index] - skeleton.joint_positions(truth)[index],
            axis=1,
        )
    )
    tip = skeleton.joints[skeleton.index[tip_joint]].tip
    ta = skeleton.forward_kinematics(theta)[skeleton.index[tip_joint]]
    tb = skeleton.forward_kinematics(truth)[skeleton.index[tip_joint]]
    errors.append(np.linalg.norm((ta[:3, :3] - tb[:3, :3]) @ tip + ta[:3, 3] - tb[:3, 3]))
    return 1000.0 * float(max(errors))


@pytest.fixture(scope="module")
def scene():
    template = human_template()
    skeleton = template.skeleton
    cameras = body_ring(N_CAMERAS, IMAGE_SIZE_PX)
    truth = skeleton.zero_pose()
    truth[joint_dofs(skeleton, "shoulder_r")] = [0.4, 0.2, -0.3]
    truth[joint_dofs(skeleton, "elbow_r")] = [1.4]
    truth[joint_dofs(skeleton, "hip_l")] = [0.5, 0.0, 0.0]
    truth[joint_dofs(skeleton, "knee_l")] = [1.0]
    renderer = SceneRenderer(
        [RenderMesh(template.pose(truth), template.faces, 1, template.face_parts)]
    )
    layers = renderer.render_many(cameras)
    observations = [observe(c, lay.person > 0) for c, lay in zip(cameras, layers, strict=True)]
    return {
        "template": template,
        "skeleton": skeleton,
        "cameras": cameras,
        "truth": truth,
        "layers": layers,
        "observations": observations,
        "settings": GlobalOptimisationSettings(render_scale=RENDER_SCALE),
    }


def _reference_energy(template, mesh, theta, reference, observations, rois, scale, visible=None):
    """E_S by the definition of eq. (7)-(8): render the whole energy mesh at ``theta`` and count
    pixels; Z_B from the render of ``reference``; visible: per view a set of part ids or None."""
    skeleton = template.skeleton

    def render(pose, obs, roi):
        posed = skin_batch(
            mesh.vertices, mesh.bones, mesh.bone_weights, skeleton.forward_kinematics(pose)[None]
        )[0]
        return SceneRenderer([RenderMesh(posed, mesh.faces, 1, mesh.face_parts)]).render(
            obs.camera, scale=scale, roi=roi
        )

    total = 0.0
    for c, (obs, roi) in enumerate(zip(observations, rois, strict=True)):
        parts = list(range(len(template.part_names))) if visible is None else sorted(visible[c])
        layers, ref_layers = render(theta, obs, roi), render(reference, obs, roi)
        x0, y0, x1, y1 = roi
        h, w = layers.shape

        def grid(image, box=(x0, y0, x1, y1), size=(w, h)):
            crop = image[box[1] : box[3], box[0] : box[2]].astype(np.float32)
            return cv2.resize(crop, size, interpolation=cv2.INTER_AREA).astype(np.float64)

        inside = grid(obs.silhouette) >= 0.5
        occluded = np.zeros_like(inside) if obs.occluded is None else grid(obs.occluded) >= 0.5
        distance = grid(obs.distance)
        covered = layers.part >= 0
        shown = np.isin(layers.part, parts)
        z_b = np.count_nonzero(np.isin(ref_layers.part, parts))
        total += LAMBDA_F / inside.sum() * np.count_nonzero(inside & ~covered)
        total += distance[shown & ~inside & ~occluded].sum() / z_b
    return total / len(observations)


# ---------------------------------------------------------------- energy mesh and skinning
def test_skin_batch_matches_per_pose_skinning(scene):
    template, skeleton = scene["template"], scene["skeleton"]
    mesh = energy_mesh(template)
    rng = np.random.default_rng(3)
    thetas = skeleton.clamp(
        scene["truth"]
        + rng.normal(0.0, 0.4, (4, skeleton.n_dof)) * (np.arange(skeleton.n_dof) >= 3)
    )
    transforms = skeleton.forward_kinematics(thetas)
    weights = template.weights[mesh.source]
    for method, reference in (("dqs", dual_quaternion_skinning), ("lbs", linear_blend_skinning)):
        batch = skin_batch(mesh.vertices, mesh.bones, mesh.bone_weights, transforms, method)
        for i in range(len(thetas)):
            expected = reference(mesh.vertices, weights, transforms[i])
            np.testing.assert_allclose(batch[i], expected, atol=SKINNING_TOL_M, rtol=0)
    # The full mesh under 40 poses is skinned in chunks (SKIN_CHUNK_ELEMENTS).
    full = build_energy_mesh(template, None)
    many = skeleton.clamp(rng.normal(0.0, 0.4, (40, skeleton.n_dof)))
    transforms = skeleton.forward_kinematics(many)
    batch = skin_batch(full.vertices, full.bones, full.bone_weights, transforms)
    for i in (0, 39):
        expected = dual_quaternion_skinning(full.vertices, template.weights, transforms[i])
        np.testing.assert_allclose(batch[i], expected, atol=SKINNING_TOL_M, rtol=0)


def test_energy_mesh_is_a_closed_decimation_with_template_weights(scene):
    template = scene["template"]
    mesh = build_energy_mesh(template)
    assert 900 <= mesh.n_vertices <= 1100
    # Closed and consistently oriented: every half-edge has exactly one opposite.
    pairs, solos = paired_half_edges(mesh.faces)
    assert solos.size == 0 and 2 * len(pairs) == 3 * mesh.n_faces
    np.testing.assert_allclose(mesh.vertices, template.vertices[mesh.source], atol=0)
    np.testing.assert_allclose(mesh.bone_weights.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(
        mesh.face_parts, template.vertex_parts[mesh.source][mesh.faces[:, 0]]
    )
    full = build_energy_mesh(template, None)
    assert full.n_vertices == template.n_vertices
    # Silhouette IoU against the full surface.
    posed = template.pose(scene["truth"])
    low = skin_batch(
        mesh.vertices,
        mesh.bones,
        mesh.bone_weights,
        template.skeleton.forward_kinematics(scene["truth"])[None],
    )[0]
    low_layers = SceneRenderer([RenderMesh(low, mesh.faces, 1)]).render_many(scene["cameras"])
    for high, lo in zip(scene["layers"], low_layers, strict=True):
        a, b = high.person > 0, lo.person > 0
        assert np.count_nonzero(a & b) / np.count_nonzero(a | b) >= DECIMATED_IOU_MIN
    assert posed.shape == template.vertices.shape


def test_energy_mesh_is_cached_per_template(scene):
    template = scene["template"]
    assert energy_mesh(template) is energy_mesh(template)
    assert energy_mesh(template, 500) is not energy_mesh(template)


def test_moving_joints_follow_the_chain(scene):
    skeleton = scene["skeleton"]
    moving = moving_joints(skeleton, joint_dofs(skeleton, "elbow_r"))
    assert set(np.flatnonzero(moving)) == {skeleton.index["elbow_r"], skeleton.index["wrist_r"]}
    assert moving_joints(skeleton, np.array([4])).all()  # a root rotation moves everything
    assert not moving_joints(skeleton, np.array([], dtype=np.int64)).any()


# ---------------------------------------------------------------- E_S
def test_true_pose_costs_nothing_on_its_own_render(scene):
    template, truth = scene["template"], scene["truth"]
    full = build_energy_mesh(template, None)
    e = silhouette_energy(template, truth, scene["observations"], mesh=full, render_scale=1.0)
    assert abs(e) <= SELF_ENERGY_TOL
    e_low = silhouette_energy(template, truth, scene["observations"], render_scale=1.0)
    assert 0.0 < e_low <= DECIMATED_SELF_ENERGY_MAX
    # A carried (refined) surface replaces the template's: shifted 5 cm it no longer fits.
    shifted = template.vertices + [0.05, 0.0, 0.0]
    e_shifted = silhouette_energy(
        template, truth, scene["observations"], mesh=full, surface=shifted, render_scale=1.0
    )
    assert e_shifted > 10 * DECIMATED_SELF_ENERGY_MAX


def test_energy_grows_with_the_perturbation(scene):
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    dofs = joint_dofs(skeleton, "shoulder_r", "elbow_r", "wrist_r")
    energy = SilhouetteEnergy(
        template,
        scene["observations"],
        theta_reference=truth,
        moving_dofs=dofs,
        render_scale=RENDER_SCALE,
    )
    rng = np.random.default_rng(5)
    directions = rng.normal(size=(PERTURBATION_SAMPLES, dofs.size))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    means = []
    for size in PERTURBATION_RAD:
        thetas = np.tile(truth, (PERTURBATION_SAMPLES, 1))
        thetas[:, dofs] += size * directions
        means.append(energy(thetas).mean())
    assert np.all(np.diff(means) > 0.0), means


def test_batched_energy_matches_the_definition(scene):
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    mesh = energy_mesh(template)
    rng = np.random.default_rng(7)
    for dofs in (
        joint_dofs(skeleton, "shoulder_r", "elbow_r", "wrist_r"),
        np.arange(skeleton.n_dof),
    ):
        reference = truth.copy()
        thetas = np.tile(reference, (6, 1))
        step = np.where(dofs < 6, 0.02, 0.3)
        thetas[:, dofs] += rng.normal(size=(6, dofs.size)) * step
        thetas = skeleton.clamp(thetas)
        for scale in (1.0, 0.5):
            kwargs = {"theta_reference": reference, "moving_dofs": dofs, "render_scale": scale}
            by_raster = SilhouetteEnergy(template, scene["observations"], **kwargs)
            by_rays = SilhouetteEnergy(template, scene["observations"], rasterise=False, **kwargs)
            raster, rays = by_raster.per_view(thetas), by_rays.per_view(thetas)
            assert by_rays.rays_cast > 0 and by_raster.rays_cast == 0
            # One grid pixel costs at most lambda / Z_F (or d / Z_B, smaller here).
            pixel = max(LAMBDA_F / v.z_f for v in by_raster.views)
            assert np.abs(raster - rays).max() <= RASTER_PIXEL_SLACK * pixel + ENERGY_TOL
            for theta, value in zip(thetas[:3], rays.mean(axis=1), strict=False):
                expected = _reference_energy(
                    template, mesh, theta, reference, scene["observations"], by_rays.rois, scale
                )
                assert abs(value - expected) <= ENERGY_TOL


def test_vertices_behind_a_camera_fall_back_to_rays(scene):
    """A camera inside the body's box (part of the body behind it): no scan conversion there,
    the rays give the energy of the definition."""
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    K = np.array([[100.0, 0.0, 99.5], [0.0, 100.0, 99.5], [0.0, 0.0, 1.0]])
    inside = Camera.look_at("inside", 200, 200, K, eye=[0.25, -0.05, 1.2], target=[2.0, 0.3, 1.0])
    layers = SceneRenderer(
        [RenderMesh(template.pose(truth), template.faces, 1, template.face_parts)]
    ).render(inside)
    views = [observe(inside, layers.person > 0), *scene["observations"][:2]]
    thetas = np.tile(truth, (3, 1))
    thetas[:, 6:] += np.random.default_rng(9).normal(0.0, 0.1, (3, skeleton.n_dof - 6))
    thetas = skeleton.clamp(thetas)
    energy = SilhouetteEnergy(
        template, views, theta_reference=truth, moving_dofs=None, render_scale=0.5
    )
    values = energy(thetas)
    assert energy.rays_cast > 0 and energy.rois[0] == (0, 0, 200, 200)
    mesh = energy_mesh(template)
    for theta, value in zip(thetas, values, strict=True):
        expected = _reference_energy(template, mesh, theta, truth, views, energy.rois, 0.5)
        assert abs(value - expected) <= ENERGY_TOL


def test_occluded_pixels_and_hidden_parts_cost_nothing(scene):
    """The right arm is cut out of the silhouettes: as an occluded region, or as parts hidden
    in the previous frame, the arm's model pixels outside the silhouette are not errors."""
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    arm_parts = {template.part_names.index(p) for p in ("upper_arm_r", "lower_arm_r", "hand_r")}
    full = build_energy_mesh(template, None)
    cut, occluded_obs = [], []
    for obs, layers in zip(scene["observations"], scene["layers"], strict=True):
        arm = np.isin(layers.part, list(arm_parts))
        cut.append(observe(obs.camera, obs.silhouette & ~arm))
        occluded_obs.append(observe(obs.camera, obs.silhouette & ~arm, occluded=arm))
    kwargs = {"mesh": full, "render_scale": 1.0}
    assert silhouette_energy(template, truth, cut, **kwargs) > 0.1
    assert abs(silhouette_energy(template, truth, occluded_obs, **kwargs)) <= SELF_ENERGY_TOL
    visible = [set(range(len(template.part_names))) - arm_parts] * len(cut)
    assert abs(silhouette_energy(template, truth, cut, visible, **kwargs)) <= SELF_ENERGY_TOL
    # With hidden parts the energy needs the front-most part: rays, checked by definition.
    dofs = joint_dofs(skeleton, "shoulder_r", "elbow_r")
    thetas = np.tile(truth, (3, 1))
    thetas[:, dofs] += np.random.default_rng(2).normal(0.0, 0.3, (3, dofs.size))
    mesh = energy_mesh(template)
    energy = SilhouetteEnergy(template, cut, visible, theta_reference=truth, moving_dofs=dofs)
    values = energy(thetas)
    assert energy.rays_cast > 0
    for theta, value in zip(thetas, values, strict=True):
        expected = _reference_energy(
            template, mesh, theta, truth, cut, energy.rois, energy.render_scale, visible
        )
        assert abs(value - expected) <= ENERGY_TOL


def test_visible_parts_from_layers(scene):
    template = scene["template"]
    layers = scene["layers"][0]
    n_parts = len(template.part_names)
    seen = visible_parts_from_layers(layers, 1, n_parts)
    assert seen == set(np.unique(layers.part[layers.part >= 0]).tolist())
    # Another person covering the right hand hides it; self-occluded parts stay visible.
    hand = template.part_names.index("hand_r")
    person = layers.person.copy()
    person[layers.part == hand] = 2
    joint = replace(layers, person=person)
    assert visible_parts_from_layers(joint, 1, n_parts, alone=layers) == set(range(n_parts)) - {
        hand
    }


def test_energy_guards_shapes(scene):
    template, truth = scene["template"], scene["truth"]
    obs = scene["observations"]
    with pytest.raises(SilhouetteEnergyError, match=r"expected shape"):
        SilhouetteEnergy(template, obs, theta_reference=truth[:-1])
    with pytest.raises(SilhouetteEnergyError, match=r"2 sets for 8 views"):
        SilhouetteEnergy(template, obs, [set(), set()], theta_reference=truth)
    energy = SilhouetteEnergy(template, obs, theta_reference=truth, moving_dofs=[10])
    moved = truth.copy()
    moved[11] += 0.1
    with pytest.raises(SilhouetteEnergyError, match=r"outside moving_dofs"):
        energy(moved)


# ---------------------------------------------------------------- ISA pieces
def test_particle_count():
    settings = GlobalOptimisationSettings()
    assert particle_count(6, settings) == 120
    assert particle_count(39, settings) == 300
    assert particle_count(0, settings) == 0


def test_annealing_beta_fits_the_survival_rate():
    energies = np.random.default_rng(0).uniform(0.0, 10.0, 200)
    beta = annealing_beta(energies, 0.0, 0.5)
    w = np.exp(-beta * (energies - energies.min()))
    assert w.sum() ** 2 / (w * w).sum() == pytest.approx(100.0, rel=1e-6)
    assert annealing_beta(energies, 10 * beta, 0.5) == 10 * beta  # never decreases
    assert annealing_beta(np.full(10, 3.0), 0.7) == 0.7


def test_isa_selection_keeps_the_best_and_replaces_in_proportion():
    rng = np.random.default_rng(0)
    weights = np.array([0.97, 0.01, 0.01, 0.01])
    picks = np.concatenate([isa_select(weights, rng) for _ in range(200)])
    assert np.mean(picks == 0) > 0.95
    uniform = np.full(5, 0.2)
    np.testing.assert_array_equal(isa_select(uniform, rng), np.arange(5))


# ---------------------------------------------------------------- global optimisation
def _save_overlay(artifacts, name, scene, thetas):
    """Silhouette (grey) with the outlines of the given poses (BGR colours) for 4 views,
    cropped to the person and enlarged OVERLAY_ZOOM times."""
    out_dir = artifacts / "global_optimisation"
    out_dir.mkdir(parents=True, exist_ok=True)
    template = scene["template"]
    tiles = []
    for view in range(0, N_CAMERAS, 2):
        obs = scene["observations"][view]
        size = (IMAGE_SIZE_PX * OVERLAY_ZOOM, IMAGE_SIZE_PX * OVERLAY_ZOOM)
        grey = (obs.silhouette * 90).astype(np.uint8)
        tile = cv2.resize(grey, size, interpolation=cv2.INTER_NEAREST)
        tile = np.repeat(tile[..., None], 3, axis=2)
        for theta, colour in thetas:
            mesh = RenderMesh(template.pose(theta), template.faces, 1)
            mask = SceneRenderer([mesh]).render(obs.camera).person > 0
            big = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
            contours, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(tile, contours, -1, colour, 1)
        ys, xs = np.nonzero(tile.any(axis=2))
        margin = 4 * OVERLAY_ZOOM
        tiles.append(
            tile[
                max(ys.min() - margin, 0) : ys.max() + margin,
                max(xs.min() - margin, 0) : xs.max() + margin,
            ]
        )
    height = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, height - t.shape[0]), (0, 2), (0, 0))) for t in tiles]
    cv2.imwrite(str(out_dir / f"{name}.png"), np.hstack(tiles))


@pytest.mark.parametrize(
    ("limb", "joints", "twist_axis", "twist_deg", "tip"),
    [
        (
            "arm",
            ("shoulder_r", "elbow_r", "wrist_r"),
            (np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4)),
            ARM_TWIST_DEG,
            "wrist_r",
        ),
        ("leg", ("hip_l", "knee_l", "ankle_l"), (0.0, 0.0, -1.0), LEG_TWIST_DEG, "ankle_l"),
    ],
)
def test_recovers_a_limb_twisted_into_a_wrong_minimum(
    scene, artifacts, limb, joints, twist_axis, twist_deg, tip
):
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    dofs = joint_dofs(skeleton, *joints)
    local = _twisted(skeleton, truth, joints[0], twist_axis, twist_deg)
    rng = np.random.default_rng(11)
    prediction = truth.copy()
    prediction[dofs] += PREDICTION_NOISE_RAD * rng.standard_normal(dofs.size)
    prediction = skeleton.clamp(prediction)
    measured = joints[1:]
    assert _limb_error_mm(skeleton, local, truth, measured, tip) > START_ERROR_MM

    result = global_optimisation(
        template,
        local,
        prediction,
        dofs,
        scene["observations"],
        None,
        settings=scene["settings"],
        rng=np.random.default_rng(0),
    )
    error = _limb_error_mm(skeleton, result.theta, truth, measured, tip)
    _save_overlay(
        artifacts,
        f"twisted_{limb}",
        scene,
        [(local, (0, 0, 255)), (prediction, (255, 128, 0)), (result.theta, (0, 255, 0))],
    )
    assert error < LIMB_ERROR_MM, f"{limb}: {error:.1f} mm"
    assert result.n_particles == 120 and result.iterations == 15
    assert result.energy < result.energy_local
    assert np.all(np.diff(result.betas) >= 0.0)
    others = np.setdiff1d(np.arange(skeleton.n_dof), dofs)
    np.testing.assert_array_equal(result.theta[others], local[others])
    low, high = skeleton.lower_limits[dofs], skeleton.upper_limits[dofs]
    assert np.all((result.theta[dofs] >= low) & (result.theta[dofs] <= high))


def test_both_estimates_recover_the_arm(scene):
    """The weighted mean and the best particle both land near the truth (over 6 seeds each,
    arm / leg scenes above: mean limb error 13.4 / 11.3 mm for "best", the default, 10.1 /
    8.2 mm for "mean"; see worker.vision.tracking.global_optimisation)."""
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    joints = ("shoulder_r", "elbow_r", "wrist_r")
    dofs = joint_dofs(skeleton, *joints)
    axis = (np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4))
    local = _twisted(skeleton, truth, "shoulder_r", axis, ARM_TWIST_DEG)
    for estimate in ("best", "mean"):
        result = global_optimisation(
            template,
            local,
            truth,
            dofs,
            scene["observations"],
            None,
            settings=scene["settings"],
            rng=1,
            estimate=estimate,
        )
        assert result.estimate == estimate
        assert _limb_error_mm(skeleton, result.theta, truth, joints[1:], "wrist_r") < LIMB_ERROR_MM


def test_recovers_the_root_translation(scene):
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    local = truth.copy()
    local[:3] += [0.06, -0.04, 0.0]  # near identity rotation, v is the translation
    prediction = truth.copy()
    prediction[:3] += [0.01, 0.01, 0.0]
    result = global_optimisation(
        template,
        local,
        prediction,
        np.arange(6),
        scene["observations"],
        None,
        settings=scene["settings"],
        rng=0,
    )
    pelvis = skeleton.index["pelvis"]
    shift = skeleton.joint_positions(result.theta)[pelvis] - skeleton.joint_positions(truth)[pelvis]
    assert np.linalg.norm(shift) < ROOT_ERROR_M


def test_render_scale_grows_for_small_persons():
    from worker.vision.cameras import Camera

    K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 319.5], [0.0, 0.0, 1.0]])
    camera = Camera.look_at("c", 640, 640, K, [0.0, -4.0, 1.0], [0.0, 0.0, 1.0])

    def view(height_px):
        sil = np.zeros((640, 640), dtype=bool)
        sil[10 : 10 + height_px, 300:340] = True
        return observe(camera, sil)

    settings = GlobalOptimisationSettings()  # render_scale 0.25, render_min_body_px 120
    # A 600 px person keeps the render scale; a 300 px one (a 640 x 640 view) gets 0.4; the
    # median over the views decides; nothing goes above full resolution.
    assert energy_render_scale([view(600)], settings) == settings.render_scale
    assert energy_render_scale([view(300)], settings) == pytest.approx(0.4)
    assert energy_render_scale([view(300), view(600), view(600)], settings) == 0.25
    assert energy_render_scale([view(60)], settings) == 1.0
    off = settings.model_copy(update={"render_min_body_px": None})
    assert energy_render_scale([view(300)], off) == settings.render_scale


def test_deterministic_by_seed(scene):
    template, skeleton, truth = scene["template"], scene["skeleton"], scene["truth"]
    dofs = joint_dofs(skeleton, "elbow_r", "wrist_r")
    local = truth.copy()
    local[dofs] += 0.3
    local = skeleton.clamp(local)
    settings = GlobalOptimisationSettings(
        render_scale=0.5, render_min_body_px=None, iterations=4, max_particles=40
    )

    def run(seed):
        return global_optimisation(
            template, local, truth, dofs, scene["observations"], None, settings=settings, rng=seed
        )

    a, b, c = run(4), run(4), run(5)
    np.testing.assert_array_equal(a.theta, b.theta)
    assert a.energy == b.energy
    assert not np.array_equal(a.theta, c.theta)
    # TrackingSettings carry the seed and the skinning method.
    tracking = TrackingSettings.model_validate({"global": settings.model_dump(), "seed": 4})
    d = global_optimisation(
        template, local, truth, dofs, scene["observations"], None, settings=tracking
    )
    np.testing.assert_array_equal(a.theta, d.theta)


def test_empty_search_space_returns_the_local_pose(scene):
    template, truth = scene["template"], scene["truth"]
    result = global_optimisation(
        template,
        truth,
        truth,
        np.array([], dtype=np.int64),
        scene["observations"],
        None,
        settings=scene["settings"],
        rng=0,
    )
    np.testing.assert_array_equal(result.theta, truth)
    assert result.n_particles == 0 and result.energy == result.energy_local


def test_global_optimisation_guards_inputs(scene):
    template, truth = scene["template"], scene["truth"]
    obs = scene["observations"]
    with pytest.raises(GlobalOptimisationError, match=r"theta_local: expected shape"):
        global_optimisation(template, truth[:5], truth, [7], obs, None)
    with pytest.raises(GlobalOptimisationError, match=r"dof_indices"):
        global_optimisation(template, truth, truth, [7, 7], obs, None)
    with pytest.raises(GlobalOptimisationError, match=r"estimate"):
        global_optimisation(template, truth, truth, [7], obs, None, estimate="median")
