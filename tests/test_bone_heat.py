"""Automatic skinning weights by bone heat diffusion (Baran & Popovic [51])."""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.spatial.transform import Rotation

from worker.vision.body.bone_heat import (
    BoneHeatError,
    bone_heat_weights,
    closest_points_on_segments,
)
from worker.vision.body.skinning import skin

# Tolerances, all in one place.
ROW_SUM_TOL = 1e-12  # |sum_m w_m - 1| per vertex
END_WEIGHT_MIN = 0.97  # weight of the near bone within END_ZONE_M of a tube end
END_ZONE_M = 0.1
BLEND_RANGE = (0.3, 0.7)  # both bones' weights lie in this range within MID_ZONE_M of the joint
MID_ZONE_M = 0.03
SYMMETRY_TOL = 1e-9  # the joint ring of the symmetric tube gets 1/2 from each bone
MONOTONE_TOL = 1e-12  # ring means of the lower bone's weight never rise along z
DQS_VOLUME_TOL = 0.05  # DQS with heat weights keeps the twisted tube's volume
VISIBLE_WEIGHT_MIN = 0.999  # torso vertices keep their own bone when the arm bone is hidden
HIDDEN_ARM_WEIGHT_MIN = 0.5  # without visibility the arm bone grabs the nearby torso vertices
DISTANCE_TOL_M = 1e-12

TUBE_RADIUS_M = 0.1
TUBE_HEIGHT_M = 1.0
JOINT_Z_M = 0.5
TWO_BONES = np.array([[[0, 0, 0.05], [0, 0, JOINT_Z_M]], [[0, 0, JOINT_Z_M], [0, 0, 0.95]]])


def tube_mesh(
    rings: int = 41, sections: int = 48, radius: float = TUBE_RADIUS_M, x: float = 0.0
) -> trimesh.Trimesh:
    """Closed cylinder along z at (x, 0), z in [0, TUBE_HEIGHT_M], `rings` rings on its side."""
    side = [[radius, z] for z in np.linspace(0.0, TUBE_HEIGHT_M, rings)]
    cap = [[radius * f, 0.0] for f in (0.25, 0.5, 0.75)]
    profile = np.array([[0.0, 0.0], *cap, *side, *[[r, TUBE_HEIGHT_M] for r, _ in cap[::-1]]])
    profile = np.vstack([profile, [0.0, TUBE_HEIGHT_M]])
    mesh = trimesh.creation.revolve(profile, sections=sections)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    mesh.apply_translation([x, 0.0, 0.0])
    return mesh


def assert_valid_weights(weights: np.ndarray, max_influences: int) -> None:
    assert np.all(np.isfinite(weights))
    assert weights.min() >= 0.0
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=0.0, atol=ROW_SUM_TOL)
    assert (weights > 0).sum(axis=1).max() <= max_influences


def test_two_bone_tube_weights() -> None:
    mesh = tube_mesh()
    weights = bone_heat_weights(mesh.vertices, mesh.faces, TWO_BONES)
    assert isinstance(weights, sp.csr_matrix) and weights.shape == (len(mesh.vertices), 2)
    weights = weights.toarray()
    assert_valid_weights(weights, 4)
    z = mesh.vertices[:, 2]
    assert weights[z < END_ZONE_M, 0].min() > END_WEIGHT_MIN
    assert weights[z > TUBE_HEIGHT_M - END_ZONE_M, 1].min() > END_WEIGHT_MIN
    middle = np.abs(z - JOINT_Z_M) < MID_ZONE_M
    assert middle.any()
    assert weights[middle].min() > BLEND_RANGE[0] and weights[middle].max() < BLEND_RANGE[1]
    joint_ring = np.abs(z - JOINT_Z_M) < 1e-9
    np.testing.assert_allclose(weights[joint_ring], 0.5, atol=SYMMETRY_TOL)
    # Monotone along the axis: mean weight of the lower bone per ring (caps included).
    heights, ring = np.unique(np.round(z, 9), return_inverse=True)
    ring_mean = np.bincount(ring, weights=weights[:, 0]) / np.bincount(ring)
    assert np.all(np.diff(ring_mean) <= MONOTONE_TOL)
    print(
        "\nlower-bone weight along z: "
        + ", ".join(f"{h:.2f}:{w:.3f}" for h, w in list(zip(heights, ring_mean, strict=True))[::5])
    )


def test_dense_output_and_max_influences() -> None:
    mesh = tube_mesh(rings=21, sections=24)
    bones = np.array([[[0, 0, 0.1 + 0.2 * k], [0, 0, 0.3 + 0.2 * k]] for k in range(4)])
    dense = bone_heat_weights(mesh.vertices, mesh.faces, bones, as_dense=True, max_influences=2)
    assert isinstance(dense, np.ndarray) and dense.shape == (len(mesh.vertices), 4)
    assert_valid_weights(dense, 2)
    one = bone_heat_weights(mesh.vertices, mesh.faces, bones, as_dense=True, max_influences=1)
    assert_valid_weights(one, 1)
    np.testing.assert_array_equal(one.max(axis=1), 1.0)


def test_visibility_keeps_a_nearby_hidden_bone_out() -> None:
    """A thin arm tube beside a wide torso tube: torso vertices facing the arm are nearer to the
    arm bone, but the arm's own surface hides it from them."""
    torso = tube_mesh(rings=21, sections=64, radius=0.3)
    arm = tube_mesh(rings=21, sections=16, radius=0.05, x=0.4)
    mesh = trimesh.util.concatenate([torso, arm])
    bones = np.array([[[0, 0, 0.1], [0, 0, 0.9]], [[0.4, 0, 0.1], [0.4, 0, 0.9]]])
    n_torso = len(torso.vertices)
    near_arm = np.zeros(len(mesh.vertices), dtype=bool)
    _, distance = closest_points_on_segments(mesh.vertices, bones)
    near_arm[:n_torso] = distance[:n_torso, 1] < distance[:n_torso, 0]
    assert near_arm.sum() > 10
    seen = bone_heat_weights(mesh.vertices, mesh.faces, bones, as_dense=True)
    blind = bone_heat_weights(mesh.vertices, mesh.faces, bones, as_dense=True, visibility=False)
    assert_valid_weights(seen, 4)
    assert_valid_weights(blind, 4)
    assert seen[:n_torso, 0].min() > VISIBLE_WEIGHT_MIN
    assert seen[n_torso:, 1].min() > VISIBLE_WEIGHT_MIN
    assert blind[near_arm, 1].max() > HIDDEN_ARM_WEIGHT_MIN


def test_part_that_sees_no_bone_falls_back_to_the_nearest() -> None:
    """A closed box around the bones hides them from a separate sphere outside it."""
    box = trimesh.creation.box(extents=[0.4, 0.4, 1.2])
    box = box.subdivide().subdivide()
    box.apply_translation([0, 0, 0.5])
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    ball.apply_translation([0.6, 0, 0.8])
    mesh = trimesh.util.concatenate([box, ball])
    weights = bone_heat_weights(mesh.vertices, mesh.faces, TWO_BONES, as_dense=True)
    assert_valid_weights(weights, 4)
    ball_weights = weights[len(box.vertices) :]
    np.testing.assert_allclose(ball_weights[:, 1], 1.0, atol=ROW_SUM_TOL)  # the upper bone


def test_degenerate_and_unreferenced_vertices() -> None:
    mesh = tube_mesh(rings=21, sections=24)
    vertices = mesh.vertices.copy()
    faces = mesh.faces.copy()
    a, b = faces[0, 0], faces[0, 1]
    vertices = np.vstack([vertices, 0.5 * (vertices[a] + vertices[b]), [0.0, 0.05, 0.9]])
    faces = np.vstack([faces, [a, len(vertices) - 2, b], [a, a, b]])  # two zero-area faces
    weights = bone_heat_weights(vertices, faces, TWO_BONES, as_dense=True)
    assert_valid_weights(weights, 4)
    np.testing.assert_allclose(weights[-1], [0.0, 1.0], atol=ROW_SUM_TOL)  # lone vertex


def test_heat_weights_drive_dqs_without_volume_loss() -> None:
    mesh = tube_mesh()
    weights = bone_heat_weights(mesh.vertices, mesh.faces, TWO_BONES)
    transforms = np.tile(np.eye(4), (2, 1, 1))
    transforms[1, :3, :3] = Rotation.from_euler("z", 180.0, degrees=True).as_matrix()
    change = {}
    for method in ("dqs", "lbs"):
        posed = trimesh.Trimesh(
            skin(mesh.vertices, weights, transforms, method), mesh.faces, process=False
        )
        change[method] = posed.volume / mesh.volume - 1.0
    print(
        f"\nheat weights, 180 deg twist: volume change DQS {change['dqs']:+.4f}, "
        f"LBS {change['lbs']:+.4f}"
    )
    assert abs(change["dqs"]) < DQS_VOLUME_TOL
    assert change["lbs"] < -DQS_VOLUME_TOL


def test_closest_points_on_segments() -> None:
    points = np.array([[0.0, 1.0, -1.0], [0.0, 1.0, 0.5], [0.0, 1.0, 3.0]])
    bones = np.array([[[0, 0, 0], [0, 0, 1.0]], [[2.0, 0, 0], [2.0, 0, 0]]])  # one a point
    closest, distance = closest_points_on_segments(points, bones)
    np.testing.assert_allclose(
        closest[:, 0], [[0, 0, 0], [0, 0, 0.5], [0, 0, 1]], atol=DISTANCE_TOL_M
    )
    np.testing.assert_allclose(distance[:, 0], [np.sqrt(2), 1.0, np.sqrt(5)], atol=DISTANCE_TOL_M)
    np.testing.assert_allclose(closest[:, 1], [[2.0, 0, 0]] * 3, atol=DISTANCE_TOL_M)


def test_refuses_bad_input() -> None:
    mesh = tube_mesh(rings=5, sections=8)
    with pytest.raises(BoneHeatError, match=r"\(M, 2, 3\).*\(2, 3\)"):
        bone_heat_weights(mesh.vertices, mesh.faces, np.zeros((2, 3)))
    with pytest.raises(BoneHeatError, match=r"\(M, 2, 3\).*\(0, 2, 3\)"):
        bone_heat_weights(mesh.vertices, mesh.faces, np.zeros((0, 2, 3)))
    with pytest.raises(BoneHeatError, match="max_influences"):
        bone_heat_weights(mesh.vertices, mesh.faces, TWO_BONES, max_influences=0)
    with pytest.raises(BoneHeatError, match="c: expected > 0"):
        bone_heat_weights(mesh.vertices, mesh.faces, TWO_BONES, c=0.0)


def test_timing_closed_mesh_5k_vertices() -> None:
    """Print (do not assert) the time for a closed ~5k-vertex mesh with 20 bones."""
    mesh = tube_mesh(rings=101, sections=48)
    heights = np.linspace(0.02, 0.98, 21)
    bones = np.stack(
        [
            np.column_stack([np.zeros(20), np.zeros(20), heights[:-1]]),
            np.column_stack([np.zeros(20), np.zeros(20), heights[1:]]),
        ],
        axis=1,
    )
    start = time.perf_counter()
    weights = bone_heat_weights(mesh.vertices, mesh.faces, bones)
    elapsed = time.perf_counter() - start
    print(f"\nbone heat: {len(mesh.vertices)} vertices, {len(bones)} bones: {elapsed:.3f} s")
    assert_valid_weights(weights.toarray(), 4)
