"""E_S (eq. (7)-(8)) under the paper profile's settings (full template mesh, whole image)
against the default's (1000-vertex energy mesh, region of interest) on one rendered frame.

Scene: the parametric human, right arm raised and elbow bent 80 deg, rendered from the full
template by 4 ring cameras at 200 x 200; E_S of the true pose and of 15 seeded perturbations of
the right arm, at render scale 1 in both (so only the mesh and the region differ).
"""

from __future__ import annotations

import numpy as np
import pytest
from body_scenes import body_ring, joint_dofs

from worker.vision.body.human_template import human_template
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.observations import observe
from worker.vision.tracking.profiles import profile
from worker.vision.tracking.silhouette_energy import SilhouetteEnergy

N_CAMERAS = 4
IMAGE_SIZE_PX = 200
RENDER_SCALE = 1.0
N_POSES = 16
PERTURBATION_RAD = 0.3

SAME_MESH_TOL = 1e-9
"""E_S with and without the region of interest, same mesh: the region holds every pixel that
costs anything here, so only the summation order differs (absolute)."""

DECIMATION_OFFSET_MAX = 1.5
"""Largest |E_S(default) - E_S(paper)| of a pose: the band the decimated surface leaves
uncovered (measured 0.72-0.82 here; lambda = 80 times ~1 % of the silhouette)."""

DIFFERENCE_TOL = 0.2
"""Largest change of E_S(pose) - E_S(true pose) between the two settings, i.e. of what the
annealing compares (measured 0.11 here, against differences of 2-6 between poses)."""


@pytest.fixture(scope="module")
def frame():
    template = human_template()
    skeleton = template.skeleton
    cameras = body_ring(N_CAMERAS, IMAGE_SIZE_PX)
    truth = skeleton.zero_pose()
    truth[joint_dofs(skeleton, "shoulder_r")] = [0.4, 0.2, -0.3]
    truth[joint_dofs(skeleton, "elbow_r")] = [1.4]
    layers = SceneRenderer(
        [RenderMesh(template.pose(truth), template.faces, 1, template.face_parts)]
    ).render_many(cameras)
    observations = [observe(c, lay.person > 0) for c, lay in zip(cameras, layers, strict=True)]
    dofs = joint_dofs(skeleton, "shoulder_r", "elbow_r")
    thetas = np.tile(truth, (N_POSES, 1))
    rng = np.random.default_rng(3)
    thetas[1:, dofs] += rng.normal(scale=PERTURBATION_RAD, size=(N_POSES - 1, dofs.size))
    return template, observations, truth, dofs, thetas


def _energies(frame, *, mesh_vertices, roi_margin_fraction) -> tuple[np.ndarray, list]:
    template, observations, truth, dofs, thetas = frame
    energy = SilhouetteEnergy(
        template,
        observations,
        theta_reference=truth,
        moving_dofs=dofs,
        render_scale=RENDER_SCALE,
        mesh_vertices=mesh_vertices,
        roi_margin_fraction=roi_margin_fraction,
    )
    return energy(thetas), energy.rois


def test_paper_energy_settings_render_the_full_mesh_over_the_whole_image(frame) -> None:
    template = frame[0]
    g = profile("paper").tracking.global_
    paper, rois = _energies(
        frame, mesh_vertices=g.energy_mesh_vertices, roi_margin_fraction=g.roi_margin_fraction
    )
    assert rois == [(0, 0, IMAGE_SIZE_PX, IMAGE_SIZE_PX)] * N_CAMERAS
    # the full template on its own render costs nothing at the true pose
    assert abs(paper[0]) <= SAME_MESH_TOL
    cropped, crop_rois = _energies(
        frame, mesh_vertices=template.n_vertices, roi_margin_fraction=0.25
    )
    assert all(r != (0, 0, IMAGE_SIZE_PX, IMAGE_SIZE_PX) for r in crop_rois)
    np.testing.assert_allclose(cropped, paper, rtol=0.0, atol=SAME_MESH_TOL)


def test_default_energy_agrees_with_the_paper_energy(frame) -> None:
    g_paper = profile("paper").tracking.global_
    g_default = profile("default").tracking.global_
    paper, _ = _energies(
        frame,
        mesh_vertices=g_paper.energy_mesh_vertices,
        roi_margin_fraction=g_paper.roi_margin_fraction,
    )
    default, _ = _energies(
        frame,
        mesh_vertices=g_default.energy_mesh_vertices,
        roi_margin_fraction=g_default.roi_margin_fraction,
    )
    assert np.max(np.abs(default - paper)) <= DECIMATION_OFFSET_MAX
    change = (default - default[0]) - (paper - paper[0])
    assert np.max(np.abs(change)) <= DIFFERENCE_TOL
    # the poses rank alike: the best perturbation is the same under both
    assert int(np.argmin(default[1:])) == int(np.argmin(paper[1:]))


def test_paper_profile_occludes_by_the_joint_projection() -> None:
    """eq. (8)'s I_B: the paper projects all persons together (Fig. 4(b)); the default keeps
    the labelled pixels of others free."""
    assert profile("paper").tracking.global_.occlusion == "render"
    assert profile("default").tracking.global_.occlusion == "labels"
