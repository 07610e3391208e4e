"""Blend skinning of a template mesh (paper eq. (1)): linear blend and dual quaternion blending.

Paper eq. (1): a vertex V_i with weights alpha_{i,m} (sum_m alpha_{i,m} = 1) moves by
DLB(alpha_i, T_m(Theta)), the dual-quaternion linear blend of the bone transforms
(Kavan et al. [50], "Geometric skinning with approximate dual quaternion blending", Sec. 3):

    b = sum_m alpha_{i,m} s_{i,m} q_m,   s_{i,m} = sign(<q0_m, q0_{m*(i)}>),

with m*(i) the bone of largest weight of vertex i (all real parts in its hemisphere), then
normalised by |b0| and applied as a rigid transform. Linear blend skinning applies
sum_m alpha_{i,m} T_m to V_i.

``transforms`` are the skinning matrices T_m: they map the rest (bind) position of a vertex to
its posed position in the world frame, i.e. already include any inverse bind matrix.
``weights`` may be a dense (V, M) array or a scipy.sparse matrix (CSR preferred); both paths
are vectorised over vertices, nothing loops in Python.
"""

from __future__ import annotations

from typing import Literal, TypeAlias

import numpy as np
import scipy.sparse as sp

from worker.vision.body.dual_quaternion import (
    MIN_REAL_NORM,
    matrices_to_dual_quaternions,
    quaternion_conjugate,
    quaternion_multiply,
    rotate_points,
)

SkinningMethod = Literal["dqs", "lbs"]

#: Skinning method of the paper (eq. (1), DLB).
DEFAULT_METHOD: SkinningMethod = "dqs"


class SkinningShapeError(ValueError):
    """Vertices, weights or transforms given to a skinning function have the wrong shape."""


Weights: TypeAlias = np.ndarray | sp.spmatrix | sp.sparray


def _check_inputs(
    vertices: np.ndarray, weights: Weights, transforms: np.ndarray
) -> tuple[np.ndarray, np.ndarray | sp.csr_matrix, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise SkinningShapeError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    transforms = np.asarray(transforms, dtype=np.float64)
    if transforms.ndim != 3 or transforms.shape[1:] != (4, 4):
        raise SkinningShapeError(f"transforms: expected shape (M, 4, 4), got {transforms.shape}")
    expected = (vertices.shape[0], transforms.shape[0])
    if sp.issparse(weights):
        weights = sp.csr_matrix(weights, dtype=np.float64)
        if not weights.has_canonical_format:  # sorted, no duplicates: needed by the argmax
            weights = weights.copy()
            weights.sum_duplicates()
    else:
        weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != expected:
        raise SkinningShapeError(
            f"weights: expected shape (V, M) = {expected}, got {tuple(weights.shape)}"
        )
    return vertices, weights, transforms


def linear_blend_skinning(
    vertices: np.ndarray, weights: Weights, transforms: np.ndarray
) -> np.ndarray:
    """Linear blend skinning: V_i' = (sum_m alpha_{i,m} T_m) V_i.

    vertices: (V, 3) float64, metres, rest pose. weights: (V, M) dense or sparse, rows summing
    to 1 (used as given). transforms: (M, 4, 4) float64 skinning matrices (affine allowed).
    Returns (V, 3) float64, metres, posed.
    """
    vertices, weights, transforms = _check_inputs(vertices, weights, transforms)
    # Blend the top 3x4 block of each matrix: (V, M) @ (M, 12) -> (V, 12).
    blended = np.asarray(weights @ transforms[:, :3, :].reshape(-1, 12)).reshape(-1, 3, 4)
    return np.einsum("vij,vj->vi", blended[:, :, :3], vertices) + blended[:, :, 3]


def _sparse_row_argmax(weights: sp.csr_matrix, rows: np.ndarray) -> np.ndarray:
    """Column of the largest stored entry of each CSR row (0 for empty rows), vectorised:
    scipy's own ``argmax(axis=1)`` loops over rows in Python. rows: (nnz,) row of each entry."""
    dominant = np.zeros(weights.shape[0], dtype=np.int64)
    if weights.nnz == 0:
        return dominant
    filled = np.flatnonzero(np.diff(weights.indptr))
    row_max = np.maximum.reduceat(weights.data, weights.indptr[filled])
    best = np.empty(weights.shape[0])
    best[filled] = row_max
    at_max = np.flatnonzero(weights.data == best[rows])
    first = at_max[np.r_[True, np.diff(rows[at_max]) > 0]]
    dominant[rows[first]] = weights.indices[first]
    return dominant


def _signed_weights(weights: np.ndarray | sp.csr_matrix, real: np.ndarray):
    """Weights times the hemisphere signs s_{i,m} relative to each vertex's largest bone."""
    gram = real @ real.T  # (M, M) dot products of the rotation quaternions
    if sp.issparse(weights):
        assert not isinstance(weights, np.ndarray)  # narrowing: issparse said so
        rows = np.repeat(np.arange(weights.shape[0]), np.diff(weights.indptr))
        dominant = _sparse_row_argmax(weights, rows)
        sign = np.where(gram[dominant[rows], weights.indices] >= 0.0, 1.0, -1.0)
        return sp.csr_matrix(
            (weights.data * sign, weights.indices, weights.indptr), shape=weights.shape
        )
    dominant = np.argmax(weights, axis=1)
    return weights * np.where(gram[dominant] >= 0.0, 1.0, -1.0)


def dual_quaternion_skinning(
    vertices: np.ndarray, weights: Weights, transforms: np.ndarray
) -> np.ndarray:
    """Dual quaternion linear blending, paper eq. (1) (DLB of Kavan et al. [50], Sec. 3).

    vertices: (V, 3) float64, metres, rest pose. weights: (V, M) dense or sparse, non-negative
    (rows need not sum exactly to 1: the blend is normalised by |b0|). transforms: (M, 4, 4)
    float64 rigid skinning matrices (tiny non-orthonormality from products is accepted).
    Returns (V, 3) float64, metres, posed. A vertex whose weights are all zero keeps its rest
    position.
    """
    vertices, weights, transforms = _check_inputs(vertices, weights, transforms)
    dq = matrices_to_dual_quaternions(transforms)  # (M, 8)
    blend = np.asarray(_signed_weights(weights, dq[:, :4]) @ dq)  # (V, 8)
    norm = np.linalg.norm(blend[:, :4], axis=1)
    empty = norm < MIN_REAL_NORM
    if np.any(empty):  # no weight at all: identity, so the vertex stays where it is
        blend[empty] = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
        norm[empty] = 1.0
    real = blend[:, :4] / norm[:, None]
    dual = blend[:, 4:] / norm[:, None]
    translation = 2.0 * quaternion_multiply(dual, quaternion_conjugate(real))[:, 1:]
    return rotate_points(real, vertices) + translation


def skin(
    vertices: np.ndarray,
    weights: Weights,
    transforms: np.ndarray,
    method: SkinningMethod = DEFAULT_METHOD,
) -> np.ndarray:
    """Pose a mesh by blend skinning: ``"dqs"`` (paper eq. (1), default) or ``"lbs"``.

    Shapes and units as in dual_quaternion_skinning / linear_blend_skinning.
    """
    if method == "dqs":
        return dual_quaternion_skinning(vertices, weights, transforms)
    if method == "lbs":
        return linear_blend_skinning(vertices, weights, transforms)
    raise ValueError(f"method: expected 'dqs' or 'lbs', got {method!r}")
