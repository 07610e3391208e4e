"""Automatic skinning weights by bone heat diffusion (Baran & Popovic [51], "Automatic rigging
and animation of 3D characters", SIGGRAPH 2007, Sec. 4), as used by the paper (Sec. 4, after
eq. (2)) for templates without weights.

For each bone m the weights w_m (V,) solve the heat equilibrium on the surface

    (-Delta + H) w_m = H p_m,   discretised as   (L + M H) w_m = M H p_m,

with L the positive semi-definite cotangent matrix (worker.vision.body.laplacian, L = -M Delta) and M
the lumped mass matrix of mixed Voronoi vertex areas, i.e. the mass-normalised Laplacian
Delta = -M^-1 L of [51]. This is the form of libigl's ``bone_heat`` (-L + M H) and, up to the
area definition, of the Pinocchio reference code (whose vertex "area" is the whole one-ring area,
three times the barycentric area, so its c = 1 acts like c = 3 here). Multiplying by M makes the
system symmetric and keeps it independent of mesh resolution and of the unit of length
(L is dimensionless, M H is too).

H is diagonal, H_jj = c / d_j^2, d_j the distance from vertex j to the nearest bone segment
visible from it; p_m,j = 1 if bone m is that bone (shared as 1/k between k bones equally near
within TIE_REL), else 0. A vertex that sees no bone has H_jj = 0 and takes its weights by
diffusion only. Because L 1 = 0 and sum_m p_m = 1 wherever H_jj > 0, the weights of every vertex
sum to 1. L + M H is factorised once (scipy.sparse.linalg.splu) and solved for all bones.

Visibility: a bone is visible from a vertex if the straight segment from the closest point on the
bone to the vertex does not cross the mesh before reaching it, allowing an epsilon at both ends
(Open3D RaycastingScene.test_occlusions, Embree).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

from worker.vision.body.laplacian import check_mesh, cotangent_laplacian, vertex_areas

#: Heat constant c of [51] (dimensionless), H_jj = c / d_j^2 (then times the vertex area).
DEFAULT_HEAT_CONSTANT = 1.0

#: Bones kept per vertex (glTF skins and GPU skinning commonly take 4).
DEFAULT_MAX_INFLUENCES = 4

#: Slack at both ends of a visibility segment, as a fraction of the mesh bounding-box diagonal
#: (dimensionless): hits closer than this to the vertex or the bone are not occlusions.
VISIBILITY_EPSILON_REL = 1e-4

#: Bones whose distance is within this fraction of the nearest one count as equally near.
TIE_REL = 1e-4

#: Distances to a bone below this fraction of the bounding-box diagonal are clamped to it, so
#: that H stays finite for a vertex lying on a bone (dimensionless).
MIN_DISTANCE_REL = 1e-6

#: Weights below this are dropped before keeping the largest max_influences (dimensionless).
WEIGHT_FLOOR = 1e-8

#: Floor on a vertex area, as a fraction of the mean non-zero area, so that vertices in only
#: degenerate faces still get a (tiny) heat term (dimensionless).
MIN_AREA_REL = 1e-9


class BoneHeatError(ValueError):
    """Bone segments have the wrong shape or the weights cannot be computed."""


def _check_bones(bone_segments: np.ndarray) -> np.ndarray:
    bones = np.asarray(bone_segments, dtype=np.float64)
    if bones.ndim != 3 or bones.shape[1:] != (2, 3) or bones.shape[0] == 0:
        raise BoneHeatError(
            f"bone_segments: expected shape (M, 2, 3) with M >= 1, got {bones.shape}"
        )
    if not np.all(np.isfinite(bones)):
        raise BoneHeatError("bone_segments: contains non-finite coordinates")
    return bones


def closest_points_on_segments(
    points: np.ndarray, bone_segments: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on every segment to every point.

    points: (V, 3) metres; bone_segments: (M, 2, 3) metres (start, end; start == end allowed).
    Returns (closest (V, M, 3) metres, distance (V, M) metres).
    """
    points = np.asarray(points, dtype=np.float64)
    bones = _check_bones(bone_segments)
    start = bones[:, 0]
    axis = bones[:, 1] - start  # (M, 3)
    length_sq = np.einsum("md,md->m", axis, axis)
    rel = points[:, None, :] - start[None, :, :]  # (V, M, 3)
    t = np.einsum("vmd,md->vm", rel, axis) / np.where(length_sq > 0.0, length_sq, 1.0)
    t = np.clip(np.where(length_sq > 0.0, t, 0.0), 0.0, 1.0)
    closest = start[None] + t[..., None] * axis[None]
    return closest, np.linalg.norm(points[:, None, :] - closest, axis=2)


def bone_visibility(
    vertices: np.ndarray,
    faces: np.ndarray,
    closest: np.ndarray,
    epsilon: float,
) -> np.ndarray:
    """Whether the segment from closest[j, m] to vertex j is free of the mesh.

    vertices: (V, 3) metres; faces: (F, 3); closest: (V, M, 3) metres (points on the bones);
    epsilon: metres of slack at each end. Returns (V, M) bool.
    """
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(vertices.astype(np.float32)),  # type: ignore[call-overload]  # open3d stub incomplete
        o3d.core.Tensor(faces.astype(np.uint32)),  # type: ignore[call-overload]  # open3d stub incomplete
    )
    offset = vertices[:, None, :] - closest  # (V, M, 3)
    dist = np.linalg.norm(offset, axis=2)
    long_enough = dist > 2.0 * epsilon
    unit = offset / np.where(long_enough, dist, 1.0)[..., None]
    # Rays start epsilon off the bone and have length dist - 2 epsilon, so t in [0, 1] covers
    # exactly the segment that must be free.
    origin = closest + epsilon * unit
    direction = unit * np.where(long_enough, dist - 2.0 * epsilon, 1.0)[..., None]
    rays = np.concatenate([origin, direction], axis=2).reshape(-1, 6).astype(np.float32)
    occluded = scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy()  # type: ignore[call-overload]  # open3d stub incomplete
    return ~occluded.reshape(dist.shape) | ~long_enough


def _heat_targets(
    distance: np.ndarray, visible: np.ndarray, min_distance: float, c: float
) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal H (V,) in 1/m^2 and targets p (V, M) from distances to the visible bones."""
    candidate = np.where(visible, distance, np.inf)
    nearest = candidate.min(axis=1)
    seen = np.isfinite(nearest)
    tied = candidate <= (nearest * (1.0 + TIE_REL))[:, None]
    tied &= seen[:, None]
    targets = tied / np.maximum(tied.sum(axis=1, keepdims=True), 1)
    heat = np.where(seen, c / np.maximum(np.where(seen, nearest, 1.0), min_distance) ** 2, 0.0)
    return heat, targets


def _keep_largest(weights: np.ndarray, max_influences: int) -> np.ndarray:
    """Zero all but the largest max_influences entries of each row, then renormalise rows."""
    weights = np.where(weights > WEIGHT_FLOOR, np.minimum(weights, 1.0), 0.0)
    n_bones = weights.shape[1]
    if max_influences < n_bones:
        drop = np.argpartition(-weights, max_influences, axis=1)[:, max_influences:]
        np.put_along_axis(weights, drop, 0.0, axis=1)
    total = weights.sum(axis=1, keepdims=True)
    return weights / np.where(total > 0.0, total, 1.0)


def bone_heat_weights(
    vertices: np.ndarray,
    faces: np.ndarray,
    bone_segments: np.ndarray,
    *,
    c: float = DEFAULT_HEAT_CONSTANT,
    max_influences: int = DEFAULT_MAX_INFLUENCES,
    visibility: bool = True,
    as_dense: bool = False,
) -> sp.csr_matrix | np.ndarray:
    """Skinning weights by bone heat diffusion ([51] Sec. 4; see the module docstring).

    vertices: (V, 3) float64, metres, rest pose; faces: (F, 3) int (a closed mesh is expected;
    open or degenerate ones work). bone_segments: (M, 2, 3) float64, metres, world frame,
    (start = joint, end = child joint or tip). c: heat constant (dimensionless). max_influences:
    non-zero weights kept per vertex (>= 1). visibility: use the visibility test (otherwise
    every bone is visible). as_dense: return a dense array instead of CSR.

    Returns (V, M) float64 weights, non-negative, each row summing to 1 (CSR by default).
    A connected part of the mesh from which no bone is visible falls back to the nearest bone
    regardless of visibility (otherwise its system would be singular).
    """
    vertices, faces = check_mesh(vertices, faces)
    bones = _check_bones(bone_segments)
    if max_influences < 1:
        raise BoneHeatError(f"max_influences: expected >= 1, got {max_influences}")
    if not c > 0.0:
        raise BoneHeatError(f"c: expected > 0, got {c}")
    diagonal = float(np.linalg.norm(np.ptp(np.vstack([vertices, bones.reshape(-1, 3)]), axis=0)))
    scale = diagonal if diagonal > 0.0 else 1.0

    closest, distance = closest_points_on_segments(vertices, bones)
    if visibility and faces.shape[0] > 0:
        visible = bone_visibility(vertices, faces, closest, VISIBILITY_EPSILON_REL * scale)
    else:
        visible = np.ones(distance.shape, dtype=bool)
    min_distance = MIN_DISTANCE_REL * scale
    heat, targets = _heat_targets(distance, visible, min_distance, c)

    lap = cotangent_laplacian(vertices, faces)
    lap.eliminate_zeros()
    n_parts, part = connected_components(lap, directed=False)
    heated = np.bincount(part, weights=(heat > 0.0), minlength=n_parts) > 0
    if not heated.all():
        # No vertex of these parts sees a bone: use the nearest bone for all of them.
        cold = ~heated[part]
        all_heat, all_targets = _heat_targets(distance, np.ones_like(visible), min_distance, c)
        heat[cold], targets[cold] = all_heat[cold], all_targets[cold]

    area = vertex_areas(vertices, faces)
    positive = area[area > 0.0]
    floor = MIN_AREA_REL * (positive.mean() if positive.size else 1.0)
    mass_heat = np.maximum(area, floor) * heat  # (V,), dimensionless
    system = (lap + sp.diags(mass_heat)).tocsc()
    try:
        solver = splu(system, permc_spec="MMD_AT_PLUS_A")
    except RuntimeError as exc:  # exactly singular factor
        raise BoneHeatError(f"bone heat system is singular: {exc}") from exc
    weights = solver.solve(mass_heat[:, None] * targets)
    if not np.all(np.isfinite(weights)):
        raise BoneHeatError("bone heat solve produced non-finite weights")
    weights = _keep_largest(weights, max_influences)
    empty = weights.sum(axis=1) == 0.0
    if np.any(empty):  # cannot happen in exact arithmetic; keep rows summing to 1 anyway
        weights[empty, np.argmin(distance[empty], axis=1)] = 1.0
    return weights if as_dense else sp.csr_matrix(weights)
