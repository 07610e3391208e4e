"""The occlusion rules of eq. (8)'s I_B term (worker.vision.tracking.occlusion).

Scene: the parametric human at rest, seen by 4 ring cameras at 160 x 160; the silhouettes are
his render at rest. The evaluated poses raise the right arm sideways, out of the silhouette,
onto pixels labelled as another person (O = every pixel outside the silhouette, grown by 2 px
into it so that every grid pixel is in F or in O). The other
person is a wall facing each camera, either 1 m from it (in front of the arm) or 9 m away
(behind the person): one occluder mesh per camera, each seen only by its own camera.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from body_scenes import body_ring, joint_dofs

from worker.vision.body.human_template import human_template
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.observations import observe
from worker.vision.tracking.occlusion import OcclusionError, covered_costs, occluder_depth
from worker.vision.tracking.silhouette_energy import SilhouetteEnergy

ENERGY_TOL = 1e-9
"""Equal energies (the same pixels counted by the same evaluation path), absolute."""

RASTER_PIXEL_SLACK = 2
"""Grid pixels per view where scan conversion and ray casting may disagree (pixel centres on
a projected edge; as tests/test_global_optimisation.py)."""

ARM_COST_MIN = 0.05
"""E_S the raised arm adds when its pixels on O cost (measured ~0.5 here), so that 'free'
and 'costs' are told apart."""

N_CAMERAS = 4
IMAGE_SIZE_PX = 160
WALL_NEAR_M = 1.0
WALL_FAR_M = 9.0
ARM_RAISE_RAD = (-1.2, -0.9, -0.6)
LABEL_OVERLAP_PX = 2
WALL_SHIFT_PX = 0.37


def _others_pixels(silhouette: np.ndarray) -> np.ndarray:
    """O: the pixels outside the silhouette, grown LABEL_OVERLAP_PX into it, (H, W) bool."""
    size = 2 * LABEL_OVERLAP_PX + 1
    return cv2.dilate((~silhouette).astype(np.uint8), np.ones((size, size), np.uint8)) > 0


def _wall(camera, distance_m: float, person_id: int) -> RenderMesh:
    """A square facing the camera at distance_m along its optical axis, filling its image
    (and only that camera's: the walls of the other ring cameras lie outside its view)."""
    right, down, forward = camera.R  # camera axes in the world frame (x_cam = R X + t)
    half = distance_m * camera.width / camera.K[0, 0]  # twice the image's half-width
    # Off-centre by a fraction of a pixel, so that no pixel centre lies on the shared diagonal.
    centre = camera.center + distance_m * (forward + WALL_SHIFT_PX / camera.K[0, 0] * right)
    corners = [
        centre + sx * half * right + sy * half * down
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]
    return RenderMesh(np.array(corners), np.array([[0, 1, 2], [0, 2, 3]]), person_id)


@pytest.fixture(scope="module")
def scene():
    template = human_template()
    skeleton = template.skeleton
    cameras = body_ring(N_CAMERAS, IMAGE_SIZE_PX)
    rest = skeleton.zero_pose()
    layers = SceneRenderer([RenderMesh(template.pose(rest), template.faces, 1)]).render_many(
        cameras
    )
    silhouettes = [lay.person > 0 for lay in layers]
    dofs = joint_dofs(skeleton, "shoulder_r", "elbow_r")
    thetas = np.tile(rest, (len(ARM_RAISE_RAD), 1))
    # Shoulder about the body's front axis: the arm swings out sideways (sign checked below).
    for k, angle in enumerate(ARM_RAISE_RAD):
        thetas[k, dofs[1]] = angle
    return {
        "template": template,
        "cameras": cameras,
        "rest": rest,
        "dofs": dofs,
        "thetas": thetas,
        "plain": [observe(c, s) for c, s in zip(cameras, silhouettes, strict=True)],
        "labelled": [
            observe(c, s, occluded=_others_pixels(s))
            for c, s in zip(cameras, silhouettes, strict=True)
        ],
        "near": [_wall(c, WALL_NEAR_M, 2 + k) for k, c in enumerate(cameras)],
        "far": [_wall(c, WALL_FAR_M, 2 + k) for k, c in enumerate(cameras)],
    }


def _energy(scene, observations, *, rasterise=False, **options) -> np.ndarray:
    energy = SilhouetteEnergy(
        scene["template"],
        observations,
        theta_reference=scene["rest"],
        moving_dofs=scene["dofs"],
        render_scale=0.5,
        rasterise=rasterise,
        **options,
    )
    return energy(scene["thetas"])


def test_the_raised_arm_costs_only_where_o_is_not_free(scene):
    costs = _energy(scene, scene["plain"])
    free = _energy(scene, scene["labelled"])  # "labels": O costs nothing
    assert np.all(costs - free > ARM_COST_MIN), (costs, free)


@pytest.mark.parametrize("rule", ["depth", "render"])
def test_a_partner_in_front_leaves_the_arm_free(scene, rule):
    free = _energy(scene, scene["labelled"])
    near = _energy(scene, scene["labelled"], occluders=scene["near"], occlusion=rule)
    assert np.abs(near - free).max() <= ENERGY_TOL


@pytest.mark.parametrize("rule", ["depth", "render"])
def test_a_partner_behind_makes_the_arm_cost_as_background(scene, rule):
    costs = _energy(scene, scene["plain"])
    far = _energy(scene, scene["labelled"], occluders=scene["far"], occlusion=rule)
    assert np.abs(far - costs).max() <= ENERGY_TOL


def test_labels_ignore_the_partners_depth(scene):
    free = _energy(scene, scene["labelled"])
    far = _energy(scene, scene["labelled"], occluders=scene["far"], occlusion="labels")
    assert np.abs(far - free).max() <= ENERGY_TOL


def test_render_frees_unlabelled_pixels_and_depth_does_not(scene):
    """Without O, 'render' still frees the pixels where the partner's model is in front (the
    joint projection of all persons), 'depth' frees nothing."""
    costs = _energy(scene, scene["plain"])
    free = _energy(scene, scene["labelled"])
    render = _energy(scene, scene["plain"], occluders=scene["near"], occlusion="render")
    depth = _energy(scene, scene["plain"], occluders=scene["near"], occlusion="depth")
    assert np.abs(render - free).max() <= ENERGY_TOL
    assert np.abs(depth - costs).max() <= ENERGY_TOL


@pytest.mark.parametrize("walls", ["near", "far"])
def test_scan_conversion_with_depth_matches_the_rays(scene, walls):
    """Rasterised views cast rays only at the depth-dependent pixels; the energy is the rays'
    up to pixel centres on a projected edge."""
    options = {"occluders": scene[walls], "occlusion": "depth"}
    rays = _energy(scene, scene["labelled"], **options)
    raster = _energy(scene, scene["labelled"], rasterise=True, **options)
    energy = SilhouetteEnergy(
        scene["template"], scene["labelled"], theta_reference=scene["rest"], render_scale=0.5
    )
    pixel = max(80.0 / v.z_f for v in energy.views) / N_CAMERAS
    assert np.abs(raster - rays).max() <= RASTER_PIXEL_SLACK * pixel + ENERGY_TOL


def test_occluder_depth_is_the_walls_distance(scene):
    camera = scene["cameras"][0]
    shape = (IMAGE_SIZE_PX // 2, IMAGE_SIZE_PX // 2)
    roi = (0, 0, IMAGE_SIZE_PX, IMAGE_SIZE_PX)
    (depth,) = occluder_depth([camera], scene["near"][:1], 0.5, [roi], [shape], margin_m=0.25)
    assert np.abs(depth - (WALL_NEAR_M - 0.25)).max() <= 1e-5  # float32 z-buffer
    (none,) = occluder_depth([camera], [], 0.5, [roi], [shape])
    assert np.all(np.isinf(none))


def test_covered_costs_by_rule():
    inside = np.array([[True, False, False, False]])
    occluded = np.array([[False, True, True, False]])
    g_b = np.array([[1.0, 2.0, 3.0, 4.0]])
    other = np.array([[np.inf, 5.0, np.inf, 5.0]])
    front, behind = covered_costs("labels", inside, occluded, g_b, other)
    np.testing.assert_array_equal(front, [[0.0, 0.0, 0.0, 4.0]])
    np.testing.assert_array_equal(behind, front)
    front, behind = covered_costs("depth", inside, occluded, g_b, other)
    np.testing.assert_array_equal(front, [[0.0, 2.0, 3.0, 4.0]])
    np.testing.assert_array_equal(behind, [[0.0, 0.0, 3.0, 4.0]])
    front, behind = covered_costs("render", inside, occluded, g_b, other)
    np.testing.assert_array_equal(front, [[0.0, 2.0, 3.0, 4.0]])
    np.testing.assert_array_equal(behind, [[0.0, 0.0, 3.0, 0.0]])
    with pytest.raises(OcclusionError, match="expected one of"):
        covered_costs("nearest", inside, occluded, g_b, other)
