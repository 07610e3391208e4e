"""Unit dual quaternions for rigid transforms (Kavan et al. [50], "Geometric skinning with
approximate dual quaternion blending", ACM TOG 2008, Sec. 2-3).

Conventions, written once here:

* A quaternion is a 4-vector in scalar-first order ``(w, x, y, z)``.
* A dual quaternion is an 8-vector ``(real wxyz, dual wxyz)`` = ``q0 + eps * q_eps``.
* The rigid transform ``x -> R x + t`` (4x4 homogeneous, metres) is the unit dual quaternion
  with ``q0`` the rotation quaternion of ``R`` and ``q_eps = 1/2 (0, t) q0`` (quaternion
  product), so ``t = 2 vec(q_eps q0*)``.
* ``q`` and ``-q`` are the same transform (antipodal sign); conversions to matrices accept both.

Quaternion products of non-unit quaternions (the dual part) are not offered by scipy's
``Rotation``; they are written here by hand, vectorised. Rotation <-> quaternion conversion uses
``scipy.spatial.transform.Rotation``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: Largest |R^T R - I| entry, |det R - 1| and |bottom row - (0,0,0,1)| entry accepted for a
#: rigid transform (dimensionless). Products of many float64 transforms stay far below this.
RIGID_TOLERANCE = 1e-6

#: Below this norm of the real part a dual quaternion has no defined rotation (dimensionless).
MIN_REAL_NORM = 1e-12


class DualQuaternionShapeError(ValueError):
    """An array given to a dual-quaternion function has the wrong shape."""


class NotRigidError(ValueError):
    """A 4x4 matrix is not a rigid transform (rotation + translation) within tolerance."""


class DegenerateDualQuaternionError(ValueError):
    """A dual quaternion has a (near) zero real part, so it is no rigid transform."""


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of quaternions, not necessarily unit.

    a, b: (..., 4) float64, wxyz; broadcast against each other. Returns (..., 4) float64.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
        raise DualQuaternionShapeError(
            f"quaternions: expected shapes (..., 4), got {a.shape} and {b.shape}"
        )
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)``. q: (..., 4) float64 wxyz. Returns (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise DualQuaternionShapeError(f"q: expected shape (..., 4), got {q.shape}")
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _check_transforms(transforms: np.ndarray) -> np.ndarray:
    transforms = np.asarray(transforms, dtype=np.float64)
    if transforms.ndim != 3 or transforms.shape[1:] != (4, 4):
        raise DualQuaternionShapeError(
            f"transforms: expected shape (M, 4, 4), got {transforms.shape}"
        )
    return transforms


def check_rigid(transforms: np.ndarray, tolerance: float = RIGID_TOLERANCE) -> np.ndarray:
    """Refuse matrices that are not rigid transforms; return them as float64.

    transforms: (M, 4, 4) homogeneous, metres. Raises NotRigidError naming the first bad index
    and the measured deviation, DualQuaternionShapeError on a wrong shape.
    """
    transforms = _check_transforms(transforms)
    if not np.all(np.isfinite(transforms)):
        bad = int(np.argwhere(~np.isfinite(transforms).all(axis=(1, 2)))[0, 0])
        raise NotRigidError(f"transforms[{bad}] has non-finite entries")
    rot = transforms[:, :3, :3]
    gram = np.einsum("mji,mjk->mik", rot, rot) - np.eye(3)
    orth_dev = np.abs(gram).max(axis=(1, 2))
    det_dev = np.abs(np.linalg.det(rot) - 1.0)
    row_dev = np.abs(transforms[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    worst = np.maximum(np.maximum(orth_dev, det_dev), row_dev)
    if np.any(worst > tolerance):
        bad = int(np.argmax(worst > tolerance))
        raise NotRigidError(
            f"transforms[{bad}] is not rigid: |R^T R - I| = {orth_dev[bad]:.3g}, "
            f"|det R - 1| = {det_dev[bad]:.3g}, |bottom row - (0,0,0,1)| = {row_dev[bad]:.3g} "
            f"(tolerance {tolerance:g})"
        )
    return transforms


def matrices_to_dual_quaternions(transforms: np.ndarray) -> np.ndarray:
    """Unit dual quaternions of rigid transforms (Kavan et al. [50], Sec. 2).

    transforms: (M, 4, 4) float64, homogeneous ``[[R, t], [0, 1]]``, t in metres. Rotations
    with tiny non-orthonormality (up to RIGID_TOLERANCE, e.g. from long products) are accepted
    and replaced by the nearest rotation (scipy's ``Rotation.from_matrix``).
    Returns (M, 8) float64: (real wxyz, dual wxyz); the sign of each is whatever scipy gives.
    """
    transforms = check_rigid(transforms)
    real = Rotation.from_matrix(transforms[:, :3, :3]).as_quat(scalar_first=True)
    t_quat = np.zeros_like(real)
    t_quat[:, 1:] = transforms[:, :3, 3]
    dual = 0.5 * quaternion_multiply(t_quat, real)
    return np.concatenate([real, dual], axis=1)


def normalize_dual_quaternions(dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit real part and translation of (blended) dual quaternions ([50], Sec. 3, DLB).

    dq: (N, 8) float64, not necessarily unit. Dividing by |q0| gives c0 + eps c_eps; the
    translation is ``t = 2 vec(c_eps c0*)`` (the scalar part, the non-rigid remainder of a blend,
    is dropped as in [50]).
    Returns (real (N, 4) unit wxyz, translation (N, 3) metres). Raises
    DegenerateDualQuaternionError where |q0| < MIN_REAL_NORM.
    """
    dq = np.asarray(dq, dtype=np.float64)
    if dq.ndim != 2 or dq.shape[1] != 8:
        raise DualQuaternionShapeError(f"dq: expected shape (N, 8), got {dq.shape}")
    norm = np.linalg.norm(dq[:, :4], axis=1)
    if np.any(~(norm >= MIN_REAL_NORM)):
        bad = int(np.argmax(~(norm >= MIN_REAL_NORM)))
        raise DegenerateDualQuaternionError(
            f"dq[{bad}] has real-part norm {norm[bad]:.3g} < {MIN_REAL_NORM:g}"
        )
    real = dq[:, :4] / norm[:, None]
    dual = dq[:, 4:] / norm[:, None]
    translation = 2.0 * quaternion_multiply(dual, quaternion_conjugate(real))[:, 1:]
    return real, translation


def dual_quaternions_to_matrices(dq: np.ndarray) -> np.ndarray:
    """Rigid 4x4 transforms of dual quaternions; ``dq`` and ``-dq`` give the same matrix.

    dq: (M, 8) float64 (real wxyz, dual wxyz), normalised here by |real| ([50], Sec. 3).
    Returns (M, 4, 4) float64 ``[[R, t], [0, 1]]``, t in metres.
    """
    real, translation = normalize_dual_quaternions(dq)
    out = np.zeros((real.shape[0], 4, 4))
    out[:, :3, :3] = Rotation.from_quat(real, scalar_first=True).as_matrix()
    out[:, :3, 3] = translation
    out[:, 3, 3] = 1.0
    return out


def rotate_points(real: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Rotate each point by its own unit quaternion: ``p' = q p q*``.

    real: (N, 4) unit wxyz; points: (N, 3) metres. Returns (N, 3) metres. Uses the expanded
    form p' = p + 2w (v x p) + 2 v x (v x p), cheaper than building N rotation matrices.
    """
    real = np.asarray(real, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    if real.ndim != 2 or real.shape[1] != 4 or points.shape != (real.shape[0], 3):
        raise DualQuaternionShapeError(
            f"rotate_points: expected real (N, 4) and points (N, 3), "
            f"got {real.shape} and {points.shape}"
        )
    w = real[:, :1]
    v = real[:, 1:]
    vxp = np.cross(v, points)
    return points + 2.0 * w * vxp + 2.0 * np.cross(v, vxp)
