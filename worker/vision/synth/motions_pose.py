"""Pose helpers shared by the motion generators and the BVH retargeting.

Everything is relative to the skeleton's reference pose (Theta = 0): for
:func:`worker.vision.body.human_skeleton.human_skeleton` that is the A-pose at the origin, standing on
z = 0 facing +y (x = the person's right, z = up).

* :func:`root_twist` builds the global twist theta_0 xi_0 of Theta (paper eq. (2); layout
  (v, omega) of :mod:`worker.vision.body.twists`) from the wanted pelvis rotation and position.
* :func:`foot_points` gives heel and toe points (on the floor in the reference pose).
* :func:`translate_root` and :func:`turn_about_origin` move whole poses.
* :func:`torso_centres` is the point used to check that two persons do not interpenetrate.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.body.twists import exp_twist, skew

#: The root rotation vector is re-wrapped once its angle exceeds this (radians); below it the
#: vector is kept continuous from frame to frame (the map to v is singular at 2 pi).
ROOT_WRAP_ANGLE_RAD = 1.5 * np.pi
#: Heel point behind the ankle, as a fraction of stature (the toe is the ankle joint's tip).
HEEL_BACK_FRACTION = 0.025


class PoseError(ValueError):
    """A pose helper got arrays of the wrong shape."""


def _check_shape(array: np.ndarray, shape: tuple, name: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape[-len(shape) :] != shape:
        raise PoseError(
            f"{name}: expected shape (..., {', '.join(map(str, shape))}), got {array.shape}"
        )
    return array


def left_jacobian_so3(r: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3) at rotation vector r (3,): R(r + d) ~ exp([J_l(r) d]x) R(r).

    J_l = I + (1 - cos t)/t^2 [r]x + (t - sin t)/t^3 [r]x^2, t = |r| (Murray et al. [49]; the
    same matrix V as in the SE(3) exponential of :func:`worker.vision.body.twists.exp_twist`).
    """
    r = _check_shape(r, (3,), "r")
    t = float(np.linalg.norm(r))
    W = skew(r)
    if t < 1e-6:
        return np.eye(3) + 0.5 * W + W @ W / 6.0
    return np.eye(3) + (1 - np.cos(t)) / t**2 * W + (t - np.sin(t)) / t**3 * (W @ W)


def continuous_rotvec(R: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Rotation vector of R (3, 3), chosen among the equivalent r + 2 pi k r/|r| to be closest
    to ``previous`` (3,) while its angle stays below :data:`ROOT_WRAP_ANGLE_RAD`."""
    r = Rotation.from_matrix(_check_shape(R, (3, 3), "R")).as_rotvec()
    if previous is None:
        return r
    t = np.linalg.norm(r)
    if t < 1e-9:
        return r
    axis = r / t
    best = r
    for k in (-1, 1):
        cand = axis * (t + 2 * np.pi * k)
        if np.linalg.norm(cand) < ROOT_WRAP_ANGLE_RAD and np.linalg.norm(
            cand - previous
        ) < np.linalg.norm(best - previous):
            best = cand
    return best


def root_twist(
    skeleton: Skeleton, rotation: np.ndarray, pelvis: np.ndarray, rotvec: np.ndarray | None = None
) -> np.ndarray:
    """Root twist (v, omega) (6,) that turns the reference pose by ``rotation`` (3, 3) and puts
    the root joint (pelvis) at ``pelvis`` (3,), metres, world frame.

    The transform is T = [R, p - R q] with q the root's reference position; omega is the rotation
    vector ``rotvec`` if given (any angle below 2 pi, e.g. from :func:`continuous_rotvec`) and v
    solves V(omega) v = p - R q (inverse of the SE(3) exponential, :mod:`worker.vision.body.twists`).
    """
    R = _check_shape(rotation, (3, 3), "rotation")
    p = _check_shape(pelvis, (3,), "pelvis")
    w = Rotation.from_matrix(R).as_rotvec() if rotvec is None else np.asarray(rotvec, float)
    translation = p - R @ skeleton.positions[0]
    V = left_jacobian_so3(w)
    v = np.linalg.solve(V, translation)
    return np.concatenate([v, w])


def root_twists(skeleton: Skeleton, rotations: np.ndarray, pelvis: np.ndarray) -> np.ndarray:
    """Per-frame :func:`root_twist` with a continuous rotation vector.

    rotations: (N, 3, 3); pelvis: (N, 3) metres. Returns (N, 6).
    """
    rotations = _check_shape(rotations, (3, 3), "rotations").reshape(-1, 3, 3)
    pelvis = _check_shape(pelvis, (3,), "pelvis").reshape(-1, 3)
    if len(rotations) != len(pelvis):
        raise PoseError(f"{len(rotations)} rotations but {len(pelvis)} pelvis positions")
    out = np.empty((len(pelvis), ROOT_DOF))
    prev = None
    for i, (R, p) in enumerate(zip(rotations, pelvis, strict=True)):
        prev = continuous_rotvec(R, prev)
        out[i] = root_twist(skeleton, R, p, prev)
    return out


def root_pose(skeleton: Skeleton, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`root_twist`: pelvis rotation (..., 3, 3) and position (..., 3)."""
    theta = np.asarray(theta, dtype=np.float64)
    T = exp_twist(theta[..., :ROOT_DOF])
    return T[..., :3, :3], T[..., :3, :3] @ skeleton.positions[0] + T[..., :3, 3]


def yaw_rotation(yaw: np.ndarray) -> np.ndarray:
    """Rotations about +z by ``yaw`` radians: (...,) -> (..., 3, 3). Yaw 0 faces +y."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(yaw.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def facing_yaw(direction: np.ndarray) -> np.ndarray:
    """Yaw (radians) that turns the reference facing +y towards horizontal ``direction`` (..., 2+)."""
    d = np.asarray(direction, dtype=np.float64)
    return np.arctan2(-d[..., 0], d[..., 1])


def stature(skeleton: Skeleton) -> float:
    """Height of the skeleton, metres: the top of the highest bone (head tip) above the floor."""
    seg = skeleton.bone_segments()
    return float(seg[..., 2].max())


def foot_point_specs(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Heel and toe points of both feet: joint indices (4,) and reference positions (4, 3).

    Order: heel_l, toe_l, heel_r, toe_r; in the reference pose they lie on z = 0.
    """
    H = stature(skeleton)
    joints, points = [], []
    for side in ("l", "r"):
        j = skeleton.index[f"ankle_{side}"]
        ankle = skeleton.positions[j]
        tip = skeleton.joints[j].tip
        heel = np.array([ankle[0], ankle[1] - HEEL_BACK_FRACTION * H, 0.0])
        toe = np.array([tip[0], tip[1], 0.0]) if tip is not None else ankle * [1, 1, 0]
        joints += [j, j]
        points += [heel, toe]
    return np.array(joints), np.array(points)


def attached_points(
    skeleton: Skeleton, theta: np.ndarray, joints: np.ndarray, points: np.ndarray
) -> np.ndarray:
    """Posed positions of reference points rigidly attached to ``joints``' bones.

    theta: (D,) or (N, D); joints: (P,) int; points: (P, 3) metres, reference pose.
    Returns (P, 3) or (N, P, 3), metres, world frame.
    """
    points = _check_shape(points, (3,), "points")
    T = skeleton.forward_kinematics(theta)[..., joints, :, :]
    return np.einsum("...pab,pb->...pa", T[..., :3, :3], points) + T[..., :3, 3]


def foot_points(skeleton: Skeleton, theta: np.ndarray) -> np.ndarray:
    """Posed heel/toe points (see :func:`foot_point_specs`): (4, 3) or (N, 4, 3), metres."""
    joints, points = foot_point_specs(skeleton)
    return attached_points(skeleton, theta, joints, points)


def lowest_foot_height(skeleton: Skeleton, theta: np.ndarray) -> np.ndarray:
    """Height (metres) of the lowest heel/toe point: scalar or (N,)."""
    return foot_points(skeleton, theta)[..., 2].min(axis=-1)


def translate_root(skeleton: Skeleton, theta: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Shift whole poses by world ``offset`` (3,) or (N, 3) metres. theta: (N, D). Returns a copy."""
    theta = np.array(theta, dtype=np.float64, copy=True).reshape(-1, skeleton.n_dof)
    offset = np.broadcast_to(np.asarray(offset, dtype=np.float64), (len(theta), 3))
    R, p = root_pose(skeleton, theta)
    for i in range(len(theta)):
        theta[i, :ROOT_DOF] = root_twist(skeleton, R[i], p[i] + offset[i], theta[i, 3:ROOT_DOF])
    return theta


def turn_about_origin(
    skeleton: Skeleton, theta: np.ndarray, yaw: np.ndarray | float, offset: np.ndarray | None = None
) -> np.ndarray:
    """Turn whole poses about the world z axis by ``yaw`` (radians, scalar or (N,)), then
    shift them by ``offset`` (3,) metres. theta: (N, D). Returns (N, D)."""
    theta = np.array(theta, dtype=np.float64, copy=True).reshape(-1, skeleton.n_dof)
    n = len(theta)
    Rz = yaw_rotation(np.broadcast_to(np.asarray(yaw, dtype=np.float64), (n,)))
    shift = np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64)
    R, p = root_pose(skeleton, theta)
    theta[:, :ROOT_DOF] = root_twists(skeleton, Rz @ R, np.einsum("nab,nb->na", Rz, p) + shift)
    return theta


def torso_centres(skeleton: Skeleton, theta: np.ndarray) -> np.ndarray:
    """Torso centre: the midpoint of the spine and chest joints. (3,) or (N, 3), metres."""
    P = skeleton.joint_positions(theta)
    return 0.5 * (P[..., skeleton.index["spine"], :] + P[..., skeleton.index["chest"], :])
