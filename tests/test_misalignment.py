"""Misalignment detection (paper eq. (5), Fig. 3) and the projection P onto the labelled DoF."""

from __future__ import annotations

import numpy as np
import pytest
from body_scenes import body_ring, posed

from worker.vision.body.human_template import human_template
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.correspondences import (
    CONTOUR,
    TEXTURE,
    ContourGenerator,
    Correspondences,
    contour_correspondences,
    outline_vertices,
)
from worker.vision.tracking.misalignment import (
    MisalignmentError,
    detect_misalignment,
    label_limbs,
    labelling_dof,
    limb_energies,
    projection_dof,
)
from worker.vision.tracking.observations import observe
from worker.vision.tracking.settings import GlobalOptimisationSettings, TrackingSettings

# Tolerances and scene sizes, all in one place.
ENERGY_RTOL = 1e-9  # eq. (5) on hand-made correspondences, relative
ALIGNED_MAX_MM2 = 200.0  # every limb of the true pose stays well below E_bar = 400 mm^2
COVERAGE_THRESHOLD_MM2 = 400.0  # the coverage test, switched on (it is off by default)
N_CAMERAS = 8
SIZE_PX = 200


def _ring():
    return body_ring(N_CAMERAS, SIZE_PX)


@pytest.fixture(scope="module")
def template():
    return human_template()


def _detect(template, theta_true, theta_model):
    """Silhouettes of theta_true, correspondences and eq. (5) at theta_model."""
    cameras = _ring()
    renderer = SceneRenderer([RenderMesh(template.pose(theta_true), template.faces, 1)])
    observations = [observe(c, renderer.render(c).person > 0) for c in cameras]
    vertices = template.pose(theta_model)
    result, _ = _eq5(template, vertices, observations, TrackingSettings().local.contour_search_px)
    return result


def _eq5(template, vertices, observations, search_px):
    """Contour correspondences of ``vertices`` (default settings) and the eq. (5) test."""
    settings = TrackingSettings()
    corr = contour_correspondences(
        vertices,
        ContourGenerator(template.faces),
        observations,
        search_px=search_px,
        max_per_view=settings.local.max_contour_points_per_view,
    )
    return detect_misalignment(template, vertices, corr, observations, settings.global_), corr


# ----------------------------------------------------------------------------- labelling rules
def test_a_shank_labels_its_thigh(template):
    skeleton = template.skeleton
    misaligned = np.zeros(skeleton.n_joints, dtype=bool)
    misaligned[skeleton.index["knee_l"]] = True
    labelled = label_limbs(skeleton, misaligned)
    names = {skeleton.names[j] for j in np.flatnonzero(labelled)}
    assert names == {"knee_l", "hip_l"}  # the knee has 1 DoF, the hip 3: the walk stops there


def test_a_hand_labels_forearm_and_upper_arm(template):
    skeleton = template.skeleton
    misaligned = np.zeros(skeleton.n_joints, dtype=bool)
    misaligned[skeleton.index["wrist_r"]] = True
    names = {skeleton.names[j] for j in np.flatnonzero(label_limbs(skeleton, misaligned))}
    assert names == {"wrist_r", "elbow_r", "shoulder_r"}  # wrist 2 DoF, elbow 1, shoulder 3


def test_a_three_dof_joint_labels_nothing_else(template):
    skeleton = template.skeleton
    for joint in ("shoulder_l", "hip_r", "neck", "pelvis"):
        misaligned = np.zeros(skeleton.n_joints, dtype=bool)
        misaligned[skeleton.index[joint]] = True
        assert np.array_equal(label_limbs(skeleton, misaligned), misaligned)


def _ball_joint_arm():
    """A rig's arm: every joint a 3-DoF ball joint (SecondLife names), a finger frozen."""
    from worker.vision.body.skeleton import Joint, Skeleton

    xyz, none = np.eye(3), np.zeros((0, 3))
    rows = [("hip", -1, xyz), ("chest", 0, xyz), ("lShldr", 1, xyz), ("lForeArm", 2, xyz),
            ("lHand", 3, xyz), ("lIndex1", 4, none)]  # fmt: skip
    return Skeleton(
        [Joint(n, p, np.array([0.0, 0.1 * k, 1.0]), axes=a) for k, (n, p, a) in enumerate(rows)]
    )


def test_a_rigs_hand_labels_its_arm_with_the_body_dof():
    skeleton = _ball_joint_arm()
    assert labelling_dof(skeleton).tolist() == [3, 3, 3, 3, 3, 0]
    assert labelling_dof(skeleton, body=True).tolist() == [3, 3, 3, 1, 2, 0]
    for hand in ("lHand", "lIndex1"):  # the frozen finger walks to the hand in both rules
        misaligned = np.zeros(skeleton.n_joints, dtype=bool)
        misaligned[skeleton.index[hand]] = True
        own = {skeleton.names[j] for j in np.flatnonzero(label_limbs(skeleton, misaligned))}
        body = label_limbs(skeleton, misaligned, labelling_dof(skeleton, body=True))
        assert own == {hand, "lHand"}
        assert {skeleton.names[j] for j in np.flatnonzero(body)} == {
            hand, "lHand", "lForeArm", "lShldr"
        }  # fmt: skip


def test_the_body_dof_rule_leaves_the_built_in_human_alone(template):
    skeleton = template.skeleton
    assert np.array_equal(labelling_dof(skeleton, body=True), labelling_dof(skeleton))


def test_projection_keeps_the_labelled_dof(template):
    skeleton = template.skeleton
    labelled = np.zeros(skeleton.n_joints, dtype=bool)
    labelled[[skeleton.index["knee_l"], skeleton.index["hip_l"]]] = True
    dof = projection_dof(skeleton, labelled)
    names = [skeleton.dof_names[k] for k in dof]
    assert names == ["hip_l.0", "hip_l.1", "hip_l.2", "knee_l.0"]
    labelled[:] = False
    labelled[0] = True  # the root limb: the six parameters of the global twist
    assert projection_dof(skeleton, labelled).tolist() == list(range(6))


def test_whole_space_when_more_than_half_is_labelled(template):
    skeleton = template.skeleton
    n = skeleton.n_joints
    counts = np.zeros(n, dtype=np.int64)
    vertices = template.vertices
    bones = template.dominant_bone
    cameras = _ring()
    # one correspondence per limb, in camera 0, at a known distance from its vertex
    rows = [int(np.flatnonzero(bones == m)[0]) for m in range(n) if np.any(bones == m)]
    pixels = cameras[0].project(vertices[rows])
    corr = Correspondences(rows, np.zeros(len(rows)), pixels + 5.0, np.full(len(rows), CONTOUR))
    observations = [observe(c, np.zeros((SIZE_PX, SIZE_PX), bool)) for c in cameras]
    strict = GlobalOptimisationSettings(misalignment_threshold_mm2=1.0)
    result = detect_misalignment(template, vertices, corr, observations, strict)
    counts[bones[rows]] = 1
    assert np.array_equal(result.counts, counts)
    assert result.whole_space and result.dof.tolist() == list(range(skeleton.n_dof))
    lenient = GlobalOptimisationSettings(misalignment_threshold_mm2=1e12)
    result = detect_misalignment(template, vertices, corr, observations, lenient)
    assert not result.any and not result.whole_space and result.dof.size == 0


# ----------------------------------------------------------------------------- eq. (5)
def test_limb_energy_is_the_mean_squared_ray_distance(template):
    cameras = _ring()
    observations = [observe(c, np.zeros((SIZE_PX, SIZE_PX), bool)) for c in cameras]
    vertices = template.vertices
    bones = template.dominant_bone
    shin = np.flatnonzero(bones == template.skeleton.index["knee_l"])[:4]
    # rays through the projections of points 10, 20, 30, 40 mm from each vertex (sideways
    # to camera 2's viewing direction, so the distance to the ray is exactly that)
    camera = cameras[2]
    side = np.cross(camera.R[2], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    offsets = np.array([10.0, 20.0, 30.0, 40.0])
    shifted = vertices[shin] + side * offsets[:, None] / 1000.0
    # the ray through the shifted point's pixel passes at a distance d from the vertex with
    # d = |offset| * sin(angle between side and ray) : compute it exactly for the check
    _, dirs = camera.backproject(camera.project(shifted))
    rel = vertices[shin] - camera.center
    expected = np.linalg.norm(np.cross(rel, dirs), axis=1) * 1000.0
    corr = Correspondences(
        np.r_[shin, shin],
        np.full(8, 2),
        np.vstack([camera.project(shifted)] * 2),
        np.r_[np.full(4, CONTOUR), np.full(4, TEXTURE)],  # texture rows do not count
    )
    energies, counts = limb_energies(
        template.skeleton.n_joints, vertices, bones, corr, observations
    )
    knee = template.skeleton.index["knee_l"]
    assert counts[knee] == 4 and counts.sum() == 4
    assert energies[knee] == pytest.approx(np.mean(expected**2), rel=ENERGY_RTOL)
    assert np.isnan(energies[template.skeleton.index["hip_r"]])


def test_rejects_bad_inputs(template):
    with pytest.raises(MisalignmentError, match=r"vertices: expected shape \(V, 3\)"):
        limb_energies(18, np.zeros((4, 2)), np.zeros(4, int), Correspondences.empty(), [])
    with pytest.raises(MisalignmentError, match=r"misaligned: expected shape \(18,\)"):
        label_limbs(template.skeleton, np.zeros(3, bool))


# ----------------------------------------------------------------------------- rendered scenes
def test_the_true_pose_is_not_misaligned(template):
    theta = posed(template.skeleton, [("hip_l", 0, 80.0), ("knee_l", 0, 90.0)])
    result = _detect(template, theta, theta)
    assert not result.any and result.dof.size == 0
    assert np.nanmax(result.energies_mm2) < ALIGNED_MAX_MM2


def test_a_flipped_shank_is_labelled_and_nothing_else(template):
    """True: thigh raised forward, shank hanging down; model: shank pointing forward."""
    skeleton = template.skeleton
    truth = posed(skeleton, [("hip_l", 0, 80.0), ("knee_l", 0, 90.0)])
    model = posed(skeleton, [("hip_l", 0, 80.0), ("knee_l", 0, 0.0)])
    result = _detect(template, truth, model)
    assert set(result.labelled_joints(skeleton)) == {"hip_l", "knee_l", "ankle_l"}
    assert result.misaligned[skeleton.index["knee_l"]]
    assert not result.misaligned[skeleton.index["hip_l"]]  # labelled through the knee
    assert not result.whole_space
    names = {skeleton.dof_names[k] for k in result.dof}
    assert names == {"hip_l.0", "hip_l.1", "hip_l.2", "knee_l.0", "ankle_l.0", "ankle_l.1"}


def test_a_wrong_forearm_labels_the_arm(template):
    skeleton = template.skeleton
    truth = posed(skeleton, [("elbow_l", 0, 100.0)])
    model = posed(skeleton, [("elbow_l", 0, 0.0)])
    result = _detect(template, truth, model)
    assert set(result.labelled_joints(skeleton)) == {"shoulder_l", "elbow_l", "wrist_l"}
    assert not result.misaligned[skeleton.index["shoulder_l"]]


def test_a_limb_far_from_every_contour_keeps_its_correspondences(template):
    """eq. (5) on the paper's closest points (misalignment_search_px): a forearm bent far
    from where the model holds it is misaligned, although with a local-optimisation search
    radius that its outline does not reach it would have almost no correspondences left and
    a small mean error."""
    skeleton = template.skeleton
    cameras = _ring()
    truth = posed(skeleton, [("elbow_l", 0, 120.0)])
    model = posed(skeleton, [("elbow_l", 0, 0.0)])
    renderer = SceneRenderer([RenderMesh(template.pose(truth), template.faces, 1)])
    observations = [observe(c, renderer.render(c).person > 0) for c in cameras]
    vertices = template.pose(model)
    settings = GlobalOptimisationSettings()
    forearm = skeleton.index["elbow_l"]
    narrow_px = 3.0  # ~6 cm at this image size, as 40 px are ~15 cm at 1000 x 1000

    def detect(search_px):
        corr = contour_correspondences(
            vertices, ContourGenerator(template.faces), observations, search_px=search_px
        )
        return detect_misalignment(template, vertices, corr, observations, settings)

    narrow = detect(narrow_px)
    wide = detect(settings.misalignment_search_px)
    assert wide.misaligned[forearm]
    assert wide.counts[forearm] > narrow.counts[forearm]
    assert wide.energies_mm2[forearm] > np.nan_to_num(narrow.energies_mm2[forearm])


# ----------------------------------------------------------------------------- coverage test
def _coverage(template, theta_true, theta_model, occluded_of=None, **settings):
    """The misalignment test at theta_model, on silhouettes of theta_true, with the coverage
    test; occluded_of(camera, true_pixels, model_pixels) -> the view's occluded mask."""
    cameras = _ring()
    truth = SceneRenderer([RenderMesh(template.pose(theta_true), template.faces, 1)])
    vertices = template.pose(theta_model)
    model = SceneRenderer([RenderMesh(vertices, template.faces, 1)])
    observations = []
    for c in cameras:
        true_px, model_px = truth.render(c).person > 0, model.render(c).person > 0
        occluded = None if occluded_of is None else occluded_of(c, true_px, model_px)
        observations.append(observe(c, true_px, occluded=occluded))
    defaults = TrackingSettings()
    settings = {"coverage_threshold_mm2": COVERAGE_THRESHOLD_MM2, **settings}
    generator = ContourGenerator(template.faces)
    corr = contour_correspondences(
        vertices,
        generator,
        observations,
        search_px=defaults.global_.misalignment_search_px,
        max_per_view=defaults.local.max_contour_points_per_view,
    )
    outline = outline_vertices(vertices, generator, cameras, defaults.local.contour_render_side_px)
    strict = defaults.global_.model_copy(update=settings)
    return detect_misalignment(template, vertices, corr, observations, strict, outline)


def test_coverage_of_the_true_pose_is_small(template):
    assert GlobalOptimisationSettings().coverage_threshold_mm2 is None  # off by default
    theta = posed(template.skeleton, [("elbow_l", 0, 100.0)])
    result = _coverage(template, theta, theta)
    assert not result.any
    assert np.nanmax(result.coverage_mm2) < ALIGNED_MAX_MM2


def _model_outside_the_truth(camera, true_px, model_px):
    """Occluded: wherever the model leaves the true silhouette ("another person" there)."""
    return model_px & ~true_px


def _everything_outside_the_truth(camera, true_px, model_px):
    return ~true_px


def _bent_forearm(template, occluded_of, **settings):
    """The coverage test of a model with the left forearm bent 100 degrees on silhouettes of
    the straight arm, eq. (5) switched off (a huge E_bar)."""
    skeleton = template.skeleton
    truth = posed(skeleton, [])
    model = posed(skeleton, [("elbow_l", 0, 100.0)])
    return _coverage(
        template, truth, model, occluded_of, misalignment_threshold_mm2=1e12, **settings
    )


def test_coverage_labels_an_arm_that_leaves_its_image_unexplained(template):
    """The model's forearm bent onto pixels of "another person": with eq. (5) off, only the
    image's straight forearm, matched back to the model outline, can label the arm."""
    skeleton = template.skeleton
    result = _bent_forearm(template, _model_outside_the_truth)
    forearm = skeleton.index["elbow_l"]
    assert result.coverage_mm2[forearm] > 10 * COVERAGE_THRESHOLD_MM2
    assert set(result.labelled_joints(skeleton)) == {"shoulder_l", "elbow_l", "wrist_l"}
    off = _bent_forearm(template, _model_outside_the_truth, coverage_threshold_mm2=None)
    assert not off.any and off.coverage_mm2 is None  # the paper's eq. (5) only


def test_coverage_leaves_out_the_occluders_edge(template):
    """Where every silhouette pixel borders another person, the image contour is the
    occluder's edge: no pixel is matched back and nothing is labelled."""
    result = _bent_forearm(template, _everything_outside_the_truth)
    assert np.isnan(result.coverage_mm2).all() and not result.any


# ----------------------------------------------------------------------------- occluders
OCCLUDER_OFFSET_M = (0.3, 0.0, 0.0)  # a second body beside the first: it hides part of it
OCCLUDER_SIZE_PX = 400


@pytest.mark.parametrize("margin_px", [0, TrackingSettings().local.occlusion_margin_px])
def test_the_true_pose_behind_another_person_is_aligned_only_with_the_occlusion_margin(
    template, margin_px
):
    """Outline vertices just beside another person's pixels have their own contour hidden
    under the occluder's edge; matched anyway (margin 0) they pair with the occluder's edge or
    a contour further off, and eq. (5) flags limbs of the true pose (the shoulder here, at
    thousands of mm^2). With the default margin every limb stays well below E_bar."""
    skeleton = template.skeleton
    cameras = body_ring(N_CAMERAS, OCCLUDER_SIZE_PX)
    vertices = template.pose(skeleton.zero_pose())
    other = vertices + np.array(OCCLUDER_OFFSET_M)
    scene = SceneRenderer(
        [RenderMesh(vertices, template.faces, 1), RenderMesh(other, template.faces, 2)]
    )
    observations = []
    for c in cameras:
        person = scene.render(c).person
        observations.append(observe(c, person == 1, None, person == 2, margin_px))
    assert sum(o.occluded.any() for o in observations) >= 2  # the scene has occlusions
    search_px = TrackingSettings().global_.misalignment_search_px
    result, corr = _eq5(template, vertices, observations, search_px)
    if margin_px == 0:
        assert result.any
    else:
        assert not result.any
        assert np.nanmax(result.energies_mm2) < ALIGNED_MAX_MM2
        for c, obs in enumerate(observations):  # no kept vertex lies within the margin
            px = np.rint(obs.camera.project(vertices[corr.vertex[corr.camera == c]]))
            px = px.astype(np.int64)
            assert not obs.contour_hidden[px[:, 1], px[:, 0]].any()
