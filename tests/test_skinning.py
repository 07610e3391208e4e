"""Dual quaternions and blend skinning (paper eq. (1); Kavan et al. [50])."""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.spatial.transform import Rotation

from worker.vision.body.dual_quaternion import (
    DegenerateDualQuaternionError,
    DualQuaternionShapeError,
    NotRigidError,
    dual_quaternions_to_matrices,
    matrices_to_dual_quaternions,
    quaternion_multiply,
)
from worker.vision.body.skinning import (
    SkinningShapeError,
    dual_quaternion_skinning,
    linear_blend_skinning,
    skin,
)

# Tolerances, all in one place.
EXACT_M = 1e-12  # identity / rigid cases, metres (model about 1 m)
ROUND_TRIP_TOL = 1e-12  # matrix entries after matrices -> DQ -> matrices
SMALL_ANGLE_RAD = 1e-3  # joint rotations for the DQS ~ LBS comparison
SMALL_ANGLE_AGREEMENT_M = 1e-5  # DQS vs LBS at SMALL_ANGLE_RAD on a 1 m model
DQS_VOLUME_TOL = 0.05  # relative volume change DQS may make on the twisted cylinder
LBS_MIN_LOSS_STRONG = 0.20  # LBS loses more than this at twists >= 135 deg (candy wrapper)
LBS_MIN_LOSS_90 = 0.10  # and more than this at 90 deg
NEAR_RIGID_TOL_M = 1e-9  # skinning with product-accumulated, slightly non-orthonormal matrices

TUBE_RADIUS_M = 0.1
TUBE_HEIGHT_M = 1.0
BLEND_START_M, BLEND_END_M = 0.2, 0.8  # weights blend smoothly between these heights


def tube_mesh(rings: int = 81, sections: int = 64) -> trimesh.Trimesh:
    """Closed cylinder along z, z in [0, TUBE_HEIGHT_M], with `rings` rings on its side."""
    side = [[TUBE_RADIUS_M, z] for z in np.linspace(0.0, TUBE_HEIGHT_M, rings)]
    cap = [[TUBE_RADIUS_M * f, 0.0] for f in (0.25, 0.5, 0.75)]
    profile = np.array([[0.0, 0.0], *cap, *side, *[[r, TUBE_HEIGHT_M] for r, _ in cap[::-1]]])
    profile = np.vstack([profile, [0.0, TUBE_HEIGHT_M]])
    mesh = trimesh.creation.revolve(profile, sections=sections)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh


def blend_weights(vertices: np.ndarray) -> np.ndarray:
    """Two-bone weights, smoothstep in z across the middle of the tube. Returns (V, 2)."""
    s = np.clip((vertices[:, 2] - BLEND_START_M) / (BLEND_END_M - BLEND_START_M), 0.0, 1.0)
    upper = s * s * (3.0 - 2.0 * s)
    return np.column_stack([1.0 - upper, upper])


def rigid(rotation: Rotation, translation: np.ndarray) -> np.ndarray:
    """(M, 4, 4) transforms from a batch of rotations and (M, 3) translations (metres)."""
    out = np.tile(np.eye(4), (len(rotation), 1, 1))
    out[:, :3, :3] = rotation.as_matrix()
    out[:, :3, 3] = translation
    return out


def rotation_about_point(rotation: Rotation, point: np.ndarray) -> np.ndarray:
    """Transforms x -> R (x - p) + p. rotation: batch of M; point: (M, 3) metres."""
    r = rotation.as_matrix()
    return rigid(rotation, point - np.einsum("mij,mj->mi", r, point))


def random_weights(rng: np.random.Generator, n_vertices: int, n_bones: int, k: int) -> np.ndarray:
    """Dense (V, M) weights with k non-zero random entries per row, rows summing to 1."""
    weights = np.zeros((n_vertices, n_bones))
    for row in range(n_vertices):
        cols = rng.choice(n_bones, size=k, replace=False)
        weights[row, cols] = rng.random(k) + 0.05
    return weights / weights.sum(axis=1, keepdims=True)


# --- dual quaternions -------------------------------------------------------------------


def test_dual_quaternion_round_trip_and_antipodal_sign() -> None:
    rng = np.random.default_rng(0)
    transforms = rigid(Rotation.random(200, random_state=1), rng.normal(scale=2.0, size=(200, 3)))
    dq = matrices_to_dual_quaternions(transforms)
    assert dq.shape == (200, 8)
    np.testing.assert_allclose(np.linalg.norm(dq[:, :4], axis=1), 1.0, atol=ROUND_TRIP_TOL)
    # A unit dual quaternion has real . dual = 0.
    np.testing.assert_allclose(np.sum(dq[:, :4] * dq[:, 4:], axis=1), 0.0, atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(dual_quaternions_to_matrices(dq), transforms, atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(dual_quaternions_to_matrices(-dq), transforms, atol=ROUND_TRIP_TOL)
    # A non-unit multiple is normalised by |real|.
    np.testing.assert_allclose(
        dual_quaternions_to_matrices(3.5 * dq), transforms, atol=ROUND_TRIP_TOL
    )


def test_dual_quaternion_round_trip_near_pi_and_identity() -> None:
    angles = np.array([0.0, 1e-9, np.pi - 1e-9, np.pi])
    rotation = Rotation.from_rotvec(angles[:, None] * np.array([0.0, 0.6, 0.8]))
    transforms = rigid(rotation, np.array([[0.1, -0.2, 0.3]] * 4))
    dq = matrices_to_dual_quaternions(transforms)
    np.testing.assert_allclose(dual_quaternions_to_matrices(dq), transforms, atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(dq[0], [1, 0, 0, 0, 0, 0.05, -0.1, 0.15], atol=ROUND_TRIP_TOL)


def test_dual_quaternion_product_is_matrix_product() -> None:
    rng = np.random.default_rng(2)
    a = rigid(Rotation.random(20, random_state=3), rng.normal(size=(20, 3)))
    b = rigid(Rotation.random(20, random_state=4), rng.normal(size=(20, 3)))
    qa, qb = matrices_to_dual_quaternions(a), matrices_to_dual_quaternions(b)
    real = quaternion_multiply(qa[:, :4], qb[:, :4])
    dual = quaternion_multiply(qa[:, :4], qb[:, 4:]) + quaternion_multiply(qa[:, 4:], qb[:, :4])
    product = dual_quaternions_to_matrices(np.hstack([real, dual]))
    np.testing.assert_allclose(product, a @ b, atol=ROUND_TRIP_TOL)


def test_dual_quaternion_refuses_non_rigid_and_bad_shapes() -> None:
    scaled = np.eye(4)[None].copy()
    scaled[0, :3, :3] *= 1.1
    with pytest.raises(NotRigidError, match=r"transforms\[0\]"):
        matrices_to_dual_quaternions(scaled)
    reflection = np.diag([1.0, 1.0, -1.0, 1.0])[None]
    with pytest.raises(NotRigidError, match="det"):
        matrices_to_dual_quaternions(reflection)
    with pytest.raises(DualQuaternionShapeError, match=r"\(M, 4, 4\).*\(4, 4\)"):
        matrices_to_dual_quaternions(np.eye(4))
    with pytest.raises(DualQuaternionShapeError, match=r"\(N, 8\).*\(3, 7\)"):
        dual_quaternions_to_matrices(np.zeros((3, 7)))
    with pytest.raises(DegenerateDualQuaternionError, match=r"dq\[0\]"):
        dual_quaternions_to_matrices(np.zeros((1, 8)))


# --- skinning ---------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["dqs", "lbs"])
@pytest.mark.parametrize("sparse", [False, True])
def test_identity_transforms_return_rest_mesh(method: str, sparse: bool) -> None:
    rng = np.random.default_rng(5)
    vertices = rng.uniform(-0.5, 0.5, size=(500, 3))
    weights = random_weights(rng, 500, 6, 3)
    transforms = np.tile(np.eye(4), (6, 1, 1))
    posed = skin(vertices, sp.csr_matrix(weights) if sparse else weights, transforms, method)
    np.testing.assert_allclose(posed, vertices, rtol=0.0, atol=EXACT_M)


@pytest.mark.parametrize("method", ["dqs", "lbs"])
def test_single_bone_moves_rigidly(method: str) -> None:
    rng = np.random.default_rng(6)
    vertices = rng.uniform(-0.5, 0.5, size=(300, 3))
    transforms = rigid(Rotation.random(4, random_state=7), rng.normal(size=(4, 3)))
    bone = rng.integers(0, 4, size=300)
    weights = np.eye(4)[bone]
    expected = np.einsum("vij,vj->vi", transforms[bone, :3, :3], vertices)
    expected += transforms[bone, :3, 3]
    np.testing.assert_allclose(skin(vertices, weights, transforms, method), expected, atol=EXACT_M)


def test_dqs_and_lbs_agree_for_small_rotations() -> None:
    """Joint rotations of 1e-3 rad on a 1 m tube: DQS and LBS differ by < 1e-5 m."""
    rng = np.random.default_rng(8)
    mesh = tube_mesh()
    n_bones = 4
    joints = np.column_stack([np.zeros(n_bones), np.zeros(n_bones), np.linspace(0, 0.75, n_bones)])
    axes = rng.normal(size=(n_bones, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    local = rotation_about_point(Rotation.from_rotvec(SMALL_ANGLE_RAD * axes), joints)
    transforms = local.copy()
    for m in range(1, n_bones):  # kinematic chain: each bone moves with its parents
        transforms[m] = transforms[m - 1] @ local[m]
    weights = random_weights(rng, len(mesh.vertices), n_bones, 3)
    dqs = dual_quaternion_skinning(mesh.vertices, weights, transforms)
    lbs = linear_blend_skinning(mesh.vertices, weights, transforms)
    difference = np.linalg.norm(dqs - lbs, axis=1).max()
    moved = np.linalg.norm(dqs - mesh.vertices, axis=1).max()
    print(
        f"\nsmall rotations {SMALL_ANGLE_RAD} rad: max |DQS - LBS| = {difference:.3e} m, "
        f"max displacement {moved:.3e} m"
    )
    assert moved > 100 * difference  # the pose does move the mesh
    assert difference < SMALL_ANGLE_AGREEMENT_M


@pytest.mark.parametrize("twist_deg", [90.0, 135.0, 180.0])
def test_dqs_keeps_volume_of_twisted_cylinder_where_lbs_collapses(twist_deg: float) -> None:
    mesh = tube_mesh()
    weights = blend_weights(mesh.vertices)
    transforms = np.tile(np.eye(4), (2, 1, 1))
    transforms[1, :3, :3] = Rotation.from_euler("z", twist_deg, degrees=True).as_matrix()
    rest_volume = mesh.volume
    volumes = {}
    for method in ("dqs", "lbs"):
        posed = trimesh.Trimesh(
            skin(mesh.vertices, weights, transforms, method), mesh.faces, process=False
        )
        assert posed.is_watertight
        volumes[method] = posed.volume / rest_volume - 1.0
    print(
        f"\ntwist {twist_deg:.0f} deg: volume change DQS {volumes['dqs']:+.4f}, "
        f"LBS {volumes['lbs']:+.4f} (rest {rest_volume:.5f} m^3)"
    )
    assert abs(volumes["dqs"]) < DQS_VOLUME_TOL
    min_loss = LBS_MIN_LOSS_STRONG if twist_deg >= 135.0 else LBS_MIN_LOSS_90
    assert volumes["lbs"] < -min_loss


def test_dqs_blends_along_the_short_arc() -> None:
    """+170 and -170 deg about z are 20 deg apart; half-half blends to 180 deg, not to 0."""
    transforms = rigid(
        Rotation.from_euler("z", [[170.0], [-170.0]], degrees=True), np.zeros((2, 3))
    )
    vertices = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5]])
    weights = np.array([[0.5, 0.5], [0.5, 0.5]])
    posed = dual_quaternion_skinning(vertices, weights, transforms)
    np.testing.assert_allclose(posed, [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.5]], atol=EXACT_M)
    # Uneven weights: the blend moves towards the heavier bone, along the short arc.
    posed = dual_quaternion_skinning(vertices[:1], np.array([[0.75, 0.25]]), transforms)
    np.testing.assert_allclose(
        posed[0], [np.cos(np.radians(175.0)), np.sin(np.radians(175.0)), 0], atol=1e-3
    )


@pytest.mark.parametrize("method", ["dqs", "lbs"])
def test_sparse_weights_match_dense(method: str) -> None:
    rng = np.random.default_rng(9)
    vertices = rng.uniform(-0.5, 0.5, size=(400, 3))
    weights = random_weights(rng, 400, 10, 4)
    transforms = rigid(Rotation.random(10, random_state=10), rng.normal(size=(10, 3)))
    dense = skin(vertices, weights, transforms, method)
    # A CSR matrix with each entry stored as two halves (duplicates, not canonical).
    split = sp.csr_matrix(weights)
    doubled = sp.csr_matrix(
        (
            np.repeat(split.data / 2.0, 2),
            np.repeat(split.indices, 2),
            split.indptr * 2,
        ),
        shape=split.shape,
    )
    assert not doubled.has_canonical_format
    for sparse in (split, sp.csc_matrix(weights), sp.csr_array(weights), doubled):
        np.testing.assert_allclose(skin(vertices, sparse, transforms, method), dense, atol=EXACT_M)


def test_dqs_accepts_slightly_non_orthonormal_products() -> None:
    rng = np.random.default_rng(11)
    steps = rigid(Rotation.random(300, random_state=12), rng.normal(scale=0.01, size=(300, 3)))
    product = np.eye(4)
    for step in steps:
        product = product @ step
    deviation = np.abs(product[:3, :3].T @ product[:3, :3] - np.eye(3)).max()
    vertices = rng.uniform(-0.5, 0.5, size=(50, 3))
    posed = dual_quaternion_skinning(vertices, np.ones((50, 1)), product[None])
    expected = vertices @ product[:3, :3].T + product[:3, 3]
    print(f"\nproduct of 300 transforms: |R^T R - I| = {deviation:.2e}")
    np.testing.assert_allclose(posed, expected, atol=NEAR_RIGID_TOL_M)


def test_skinning_refuses_bad_input() -> None:
    vertices = np.zeros((5, 3))
    transforms = np.tile(np.eye(4), (2, 1, 1))
    with pytest.raises(SkinningShapeError, match=r"\(5, 2\).*\(5, 3\)"):
        skin(vertices, np.ones((5, 3)), transforms)
    with pytest.raises(SkinningShapeError, match=r"\(V, 3\).*\(5, 2\)"):
        skin(np.zeros((5, 2)), np.ones((5, 2)), transforms)
    with pytest.raises(SkinningShapeError, match=r"\(M, 4, 4\).*\(2, 3, 4\)"):
        skin(vertices, np.ones((5, 2)), np.zeros((2, 3, 4)))
    scaled = transforms.copy()
    scaled[1, :3, :3] *= 2.0
    with pytest.raises(NotRigidError, match=r"transforms\[1\]"):
        skin(vertices, np.ones((5, 2)) / 2, scaled, "dqs")
    with pytest.raises(ValueError, match="'dqs' or 'lbs'"):
        skin(vertices, np.ones((5, 2)) / 2, transforms, "slerp")  # type: ignore[arg-type]


def test_benchmark_10k_vertices_40_bones() -> None:
    """Print (do not assert) the time to skin 10k vertices with 40 bones, 4 influences."""
    rng = np.random.default_rng(13)
    vertices = rng.uniform(-0.5, 0.5, size=(10_000, 3))
    weights = sp.csr_matrix(random_weights(rng, 10_000, 40, 4))
    transforms = rigid(Rotation.random(40, random_state=14), rng.normal(size=(40, 3)))
    timings = {}
    for method in ("dqs", "lbs"):
        for name, w in (("csr", weights), ("dense", weights.toarray())):
            skin(vertices, w, transforms, method)
            start = time.perf_counter()
            for _ in range(10):
                posed = skin(vertices, w, transforms, method)
            timings[f"{method}/{name}"] = (time.perf_counter() - start) / 10 * 1e3
            assert np.all(np.isfinite(posed))
    print(
        "\nskin 10k vertices x 40 bones (ms): "
        + ", ".join(f"{k} {v:.2f}" for k, v in timings.items())
    )
