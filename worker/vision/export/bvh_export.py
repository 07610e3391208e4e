"""``person_<id>.bvh``: one person's tracked motion for animation tools (worker.vision.synth.bvh).

The BVH joint frames are our joint frames G_j (rigid reference frame [O_j | q_j], posed by
eq. (2): G_j(f) = C @ T_j(theta_f) @ G_j^ref), with C rotating the calibration's ``up`` onto +y
(the usual BVH convention; units stay metres). Each joint's local transform
inv(G_parent) @ G_j = Trans(offset) @ R_local has a constant offset (the joint position in its
parent's frame), so OFFSET = that translation and the channels are ``Zrotation Xrotation
Yrotation`` of R_local (degrees, R = Rz @ Rx @ Ry); the root adds ``Xposition Yposition
Zposition`` relative to its offset. Bone tips become End Sites. Joints are written in
depth-first order, which the format requires; names are the template's.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from api.tracks import TracksDocument
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import rigid_transform
from worker.vision.export.gltf_result import DEFAULT_FPS, up_to_y_rotation
from worker.vision.export.tracks_io import TracksError, person_arrays
from worker.vision.synth.bvh import BvhMotion, BvhSkeleton, write_bvh

#: Rotation channels of every joint (R = Rz @ Rx @ Ry, scipy intrinsic "ZXY").
ROTATION_ORDER = ("Zrotation", "Xrotation", "Yrotation")
POSITION_ORDER = ("Xposition", "Yposition", "Zposition")
#: Length of the End Site of a leaf joint without a tip, metres, along the joint's local y.
DEFAULT_END_SITE_M = 0.05


def depth_first_order(parents: np.ndarray) -> list[int]:
    """Joint indices in depth-first declaration order from the root (joint 0)."""
    children: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    order, todo = [], [int(np.flatnonzero(np.asarray(parents) < 0)[0])]
    while todo:
        j = todo.pop()
        order.append(j)
        todo.extend(reversed(children[j]))
    if len(order) != len(parents):
        raise TracksError("skeleton has several roots; BVH needs one")
    return order


def person_bvh_motion(
    theta: np.ndarray, template: BodyTemplate, up, fps: float = DEFAULT_FPS
) -> tuple[BvhMotion, list[int]]:
    """The BvhMotion of poses ``theta`` (F, D) of ``template`` and the BVH joint order (BVH
    joint k = template joint order[k]). up: (3,) the world's up axis; fps: frames per second."""
    sk = template.skeleton
    theta = np.asarray(theta, dtype=np.float64)
    if theta.ndim != 2 or theta.shape[1] != sk.n_dof:
        raise TracksError(f"theta: expected (F, {sk.n_dof}), got {theta.shape}")
    C4 = rigid_transform(up_to_y_rotation(up), np.zeros(3))
    G_ref = rigid_transform(sk.orientations, sk.positions)
    G = C4 @ sk.forward_kinematics(theta) @ G_ref  # (F, J, 4, 4)
    order = depth_first_order(sk.parents)
    new_of = {old: k for k, old in enumerate(order)}
    names, parents, offsets, end_sites, columns = [], [], [], {}, []
    channels: list[tuple[str, ...]] = []
    children = sk.children
    for k, j in enumerate(order):
        joint = sk.joints[j]
        names.append(joint.name)
        if joint.parent < 0:
            parents.append(-1)
            offset = (C4 @ G_ref[j])[:3, 3]
            local = G[:, j]
            channels.append(POSITION_ORDER + ROTATION_ORDER)
            columns.append(local[:, :3, 3] - offset)
        else:
            parents.append(new_of[joint.parent])
            offset = (np.linalg.inv(G_ref[joint.parent]) @ G_ref[j])[:3, 3]
            local = np.linalg.inv(G[:, joint.parent]) @ G[:, j]
            channels.append(ROTATION_ORDER)
        offsets.append(offset)
        with warnings.catch_warnings():
            # At gimbal lock scipy zeroes one angle; the angles still compose to R_local.
            warnings.filterwarnings("ignore", message="Gimbal lock detected")
            columns.append(Rotation.from_matrix(local[:, :3, :3]).as_euler("ZXY", degrees=True))
        if len(children[j]) == 0:
            if joint.tip is not None:
                end_sites[k] = (np.linalg.inv(G_ref[j]) @ np.append(joint.tip, 1.0))[:3]
            else:
                end_sites[k] = np.array([0.0, DEFAULT_END_SITE_M, 0.0])
    skeleton = BvhSkeleton(names, np.array(parents), np.array(offsets), channels, end_sites)
    return BvhMotion(skeleton, 1.0 / fps, np.concatenate(columns, axis=1)), order


def write_person_bvh(
    path: str | Path, tracks: TracksDocument, pid: str, template: BodyTemplate
) -> Path:
    """Write person ``pid`` of ``tracks`` as a BVH file at ``path``; returns the path."""
    theta, _, _ = person_arrays(tracks, pid)
    motion, _ = person_bvh_motion(theta, template, tracks.up, float(tracks.fps or DEFAULT_FPS))
    write_bvh(motion, path)
    return Path(path)


def bvh_world_positions(motion: BvhMotion, order: list[int], up) -> np.ndarray:
    """(F, J, 3) joint positions of a BVH motion in the world frame (C undone), template joint
    order (BVH joint k = template joint order[k]), metres."""
    C = up_to_y_rotation(up)
    pos = motion.global_positions() @ C  # row vectors: C^T p
    out = np.empty_like(pos)
    out[:, order] = pos
    return out
