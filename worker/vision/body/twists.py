"""Twists and the exponential map of SE(3) (paper Sec. 4, eq. (2); Murray, Li, Sastry [49]).

Conventions, written once here:

* A twist is a 6-vector ``xi = (v, omega)``: the linear part ``v`` first (metres per radian,
  or metres for a pure translation), the angular part ``omega`` last (radians when the angle is
  folded in, i.e. ``theta * xi`` with ``|omega| = theta``).
* ``hat(xi)`` is the 4x4 matrix ``[[skew(omega), v], [0, 0]]``; ``exp(hat(xi))`` is a rigid
  transform that maps points of the reference frame to moved points, in homogeneous form.
* A revolute joint with unit axis ``omega`` through the point ``q`` has the twist
  ``(-omega x q, omega)``; ``exp(theta * xi)`` rotates by ``theta`` radians about that line
  (right-hand rule).
"""

from __future__ import annotations

import numpy as np

#: Below this rotation angle (radians) the Taylor series of the exponential map is used.
SMALL_ANGLE_RAD = 1e-6


class TwistShapeError(ValueError):
    """An array given to a twist function has the wrong shape."""


def _check_last(array: np.ndarray, size: int, name: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape[-1:] != (size,):
        raise TwistShapeError(f"{name}: expected shape (..., {size}), got {array.shape}")
    return array


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(w) @ x == cross(w, x)``.

    w: (..., 3) float64.  Returns (..., 3, 3).
    """
    w = _check_last(w, 3, "w")
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def hat(xi: np.ndarray) -> np.ndarray:
    """4x4 matrix of a twist. xi: (..., 6) as (v, omega). Returns (..., 4, 4)."""
    xi = _check_last(xi, 6, "xi")
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = skew(xi[..., 3:])
    out[..., :3, 3] = xi[..., :3]
    return out


def revolute_twist(axis: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Twist of a rotation about the line through ``point`` along unit ``axis``.

    axis: (..., 3) unit vector; point: (..., 3) metres. Returns (..., 6) = (-axis x point, axis).
    """
    axis = _check_last(axis, 3, "axis")
    point = _check_last(point, 3, "point")
    v = -np.cross(axis, point)
    return np.concatenate([v, np.broadcast_to(axis, v.shape)], axis=-1)


def _exp_coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3, with series near 0."""
    small = theta < SMALL_ANGLE_RAD
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / (t * t))
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / (t * t * t))
    return a, b, c


def exp_twist(xi: np.ndarray) -> np.ndarray:
    """Exponential map se(3) -> SE(3) of ``theta * xi`` (angle folded into the 6-vector).

    Rodrigues: R = I + A [w] + B [w]^2 and p = (I + B [w] + C [w]^2) v, with
    t = |w|, A = sin t / t, B = (1 - cos t)/t^2, C = (t - sin t)/t^3 (Murray et al. [49],
    eq. 2.36, rewritten without normalising w so that t -> 0 is smooth).

    xi: (..., 6) float64. Returns (..., 4, 4) rigid transforms.
    """
    xi = _check_last(xi, 6, "xi")
    v, w = xi[..., :3], xi[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    a, b, c = _exp_coefficients(theta)
    W = skew(w)
    W2 = W @ W
    eye = np.eye(3)
    R = eye + a[..., None, None] * W + b[..., None, None] * W2
    V = eye + b[..., None, None] * W + c[..., None, None] * W2
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = np.einsum("...ij,...j->...i", V, v)
    out[..., 3, 3] = 1.0
    return out


def log_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, radians) of rotation matrices R: (..., 3, 3) -> (..., 3).

    Uses scipy's quaternion-based conversion, which is stable near 0 and pi.
    """
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def log_twist(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`exp_twist`: (..., 4, 4) rigid transforms -> (..., 6) twists (v, omega)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise TwistShapeError(f"T: expected shape (..., 4, 4), got {T.shape}")
    w = log_rotation(T[..., :3, :3])
    theta = np.linalg.norm(w, axis=-1)
    _, b, c = _exp_coefficients(theta)
    W = skew(w)
    V = np.eye(3) + b[..., None, None] * W + c[..., None, None] * (W @ W)
    v = np.linalg.solve(V, T[..., :3, 3][..., None])[..., 0]
    return np.concatenate([v, w], axis=-1)


def rigid_transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix from rotation R (..., 3, 3) and translation p (..., 3)."""
    R = np.asarray(R, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    out = np.zeros(np.broadcast_shapes(R.shape[:-2], p.shape[:-1]) + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform T to points (N, 3). Returns (N, 3)."""
    points = _check_last(points, 3, "points")
    return points @ T[:3, :3].T + T[:3, 3]
