"""Kinematic chain of twists (paper Sec. 4, eq. (2)).

The skeleton is described in its *reference pose*, the pose in which all joint angles are zero
(for a template: its first-frame pose). Every joint j has

* ``position`` q_j, world coordinates in the reference pose (metres),
* ``orientation`` O_j, the world rotation of the joint's frame in the reference pose,
* ``axes``, 0 to 3 unit rotation axes given in the joint's frame, each one revolute twist
  xi = (-omega x q_j, omega) with omega = O_j @ axis (the standard twist of a revolute joint; Murray, Li & Sastry 1994, ch. 2).

The pose vector Theta (paper: ``(theta_0 xi_0, Theta_joints)``) is laid out as
``[v (3), omega (3)]`` for the global twist theta_0 xi_0 (world frame, rotation about the world
origin) followed by the joint angles in joint order, each joint's angles in the order of its
axes. ``forward_kinematics`` returns T_m(Theta) of eq. (2) for every joint m: the rigid
transform that carries reference-pose world points rigidly attached to bone m to their posed
world position,

    T_m(Theta) = exp(theta_0 xi_0) * prod_{j in chain(m), root to m} prod_k exp(theta_jk xi_jk).

A joint with ``reference_angles`` theta^0_j (a skeleton re-referenced to a posed frame) uses
``L_j(theta^0_j)^-1 L_j(theta^0_j + theta_j)`` instead of ``L_j(theta_j) = prod_k exp(theta_jk
xi_jk)``: the same motions and joint limits as the rest skeleton it came from (see Joint).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from worker.vision.body.twists import exp_twist, revolute_twist

#: Number of parameters of the global (root) twist theta_0 xi_0.
ROOT_DOF = 6


class SkeletonError(ValueError):
    """A skeleton definition or a pose vector is inconsistent."""


@dataclass(frozen=True)
class Joint:
    """One joint of the chain, in the reference pose.

    name: unique joint name.
    parent: index of the parent joint, -1 for the root (exactly one root, index 0).
    position: (3,) float64, metres, world frame.
    orientation: (3, 3) float64, world rotation of the joint frame.
    axes: (n, 3) float64 unit rotation axes in the joint frame, n in 0..3.
    limits: (n, 2) float64 radians (low, high), or None for no limits. They bound the
        *composed* angles ``reference_angles + theta`` (the angles of the original rest
        parametrisation), so a re-referenced joint keeps its anatomical range.
    tip: (3,) float64 metres, end of the bone for a joint without children (bone heat), or None.
    reference_angles: (n,) float64 radians or None (zeros): the joint's angles theta^0 in the
        parametrisation its axes and limits were defined in, at this skeleton's reference pose.
        Set by re-referencing a template to a posed frame (``worker.vision.body.template.rereference``):
        the joint's local motion is then ``L(theta^0)^-1 L(theta^0 + theta)`` with
        ``L(a) = prod_k exp(a_k xi_k)``, which is the identity at theta = 0 and spans exactly the
        rest skeleton's joint motions (for a 2-DoF joint a plain ``L(theta)`` about the moved
        axes would not), while the limits stay the rest-pose limits on the composed angles.
    """

    name: str
    parent: int
    position: np.ndarray
    orientation: np.ndarray = field(default_factory=lambda: np.eye(3))
    axes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    limits: np.ndarray | None = None
    tip: np.ndarray | None = None
    reference_angles: np.ndarray | None = None

    @property
    def n_dof(self) -> int:
        return int(len(self.axes))


class Skeleton:
    """A tree of joints with revolute twists, plus the 6-DoF root twist.

    joints: ordered so that every parent comes before its children; joint 0 is the root.
    """

    def __init__(self, joints: Sequence[Joint]):
        joints = tuple(joints)
        if not joints:
            raise SkeletonError("a skeleton needs at least one joint")
        names = [j.name for j in joints]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise SkeletonError(f"duplicate joint names: {dup}")
        for i, j in enumerate(joints):
            if (i == 0) != (j.parent == -1):
                raise SkeletonError(f"joint {j.name!r}: only joint 0 may be (and must be) the root")
            if i > 0 and not 0 <= j.parent < i:
                raise SkeletonError(f"joint {j.name!r}: parent {j.parent} must come before it")
            axes = np.asarray(j.axes, dtype=np.float64).reshape(-1, 3)
            if len(axes) > 3:
                raise SkeletonError(f"joint {j.name!r}: at most 3 rotational DoF, got {len(axes)}")
            if len(axes) and not np.allclose(np.linalg.norm(axes, axis=1), 1.0, atol=1e-9):
                raise SkeletonError(f"joint {j.name!r}: axes must be unit vectors")
            if j.limits is not None and np.shape(j.limits) != (len(axes), 2):
                raise SkeletonError(
                    f"joint {j.name!r}: limits shape {np.shape(j.limits)},"
                    f" expected ({len(axes)}, 2)"
                )
            if j.reference_angles is not None and np.shape(j.reference_angles) != (len(axes),):
                raise SkeletonError(
                    f"joint {j.name!r}: reference_angles shape {np.shape(j.reference_angles)},"
                    f" expected ({len(axes)},)"
                )
        self.joints = joints
        self.names = names
        self.index = {n: i for i, n in enumerate(names)}
        self.parents = np.array([j.parent for j in joints], dtype=np.int64)
        self.positions = np.array([j.position for j in joints], dtype=np.float64)  # (J, 3)
        self.orientations = np.array([j.orientation for j in joints], dtype=np.float64)
        counts = [j.n_dof for j in joints]
        offsets = ROOT_DOF + np.concatenate([[0], np.cumsum(counts)]).astype(int)
        self.dof_slices = [slice(int(offsets[i]), int(offsets[i + 1])) for i in range(len(joints))]
        self.n_dof = int(offsets[-1])
        # Per rotational DoF: owning joint, world axis omega and the twist xi (reference pose).
        dof_joint, dof_axis = [], []
        for i, j in enumerate(joints):
            for a in np.asarray(j.axes, dtype=np.float64).reshape(-1, 3):
                dof_joint.append(i)
                dof_axis.append(self.orientations[i] @ a)
        self.dof_joint = np.array(dof_joint, dtype=np.int64)  # (D - 6,)
        self.dof_axes = np.array(dof_axis, dtype=np.float64).reshape(-1, 3)  # (D - 6, 3)
        self.dof_twists = revolute_twist(self.dof_axes, self.positions[self.dof_joint])
        # Reference angles theta^0 (D - 6,) and per joint L(theta^0)^-1 (J, 4, 4), see Joint.
        angle0 = np.zeros(self.n_dof)
        for i, j in enumerate(joints):
            if j.reference_angles is not None and j.n_dof:
                angle0[self.dof_slices[i]] = np.asarray(j.reference_angles, dtype=np.float64)
        self.reference_angles = angle0[ROOT_DOF:].copy()
        local0 = exp_twist(self.reference_angles[:, None] * self.dof_twists)
        self._offset_inverse = np.repeat(np.eye(4)[None], len(joints), axis=0)
        self._has_offset = np.zeros(len(joints), dtype=bool)
        dof = 0
        for i, j in enumerate(joints):
            L0 = np.eye(4)
            for _ in range(j.n_dof):
                L0 = L0 @ local0[dof]
                dof += 1
            if np.any(angle0[self.dof_slices[i]]):
                self._has_offset[i] = True
                self._offset_inverse[i] = np.linalg.inv(L0)
        low = np.full(self.n_dof, -np.inf)
        high = np.full(self.n_dof, np.inf)
        for i, j in enumerate(joints):
            if j.limits is not None and j.n_dof:
                low[self.dof_slices[i]] = np.asarray(j.limits)[:, 0]
                high[self.dof_slices[i]] = np.asarray(j.limits)[:, 1]
        # Limits bound reference_angles + theta: as bounds on theta they are shifted per DoF.
        self.lower_limits, self.upper_limits = low - angle0, high - angle0
        self.children: list[list[int]] = [[] for _ in joints]
        for i, p in enumerate(self.parents[1:], start=1):
            self.children[p].append(i)

    # ----------------------------------------------------------------- structure
    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def dof_names(self) -> list[str]:
        """Names of the entries of Theta: root.v0..2, root.w0..2, then <joint>.<k>."""
        out = [f"root.v{k}" for k in range(3)] + [f"root.w{k}" for k in range(3)]
        for j in self.joints:
            out += [f"{j.name}.{k}" for k in range(j.n_dof)]
        return out

    def chain(self, joint: int) -> list[int]:
        """Joint indices from the root to ``joint`` inclusive (the map iota_m of eq. (2))."""
        out = [joint]
        while self.parents[out[-1]] >= 0:
            out.append(int(self.parents[out[-1]]))
        return out[::-1]

    def zero_pose(self) -> np.ndarray:
        """Theta of the reference pose: (D,) zeros."""
        return np.zeros(self.n_dof)

    def clamp(self, theta: np.ndarray) -> np.ndarray:
        """Clip joint angles to the joint limits (the root twist is never limited)."""
        return np.clip(theta, self.lower_limits, self.upper_limits)

    def bone_segments(self) -> np.ndarray:
        """(J, 2, 3) reference-pose segments per joint: from the joint to the mean of its
        children, or to its tip; a joint with neither gets a zero-length segment."""
        seg = np.repeat(self.positions[:, None, :], 2, axis=1)
        for i, j in enumerate(self.joints):
            if self.children[i]:
                seg[i, 1] = self.positions[self.children[i]].mean(axis=0)
            elif j.tip is not None:
                seg[i, 1] = j.tip
        return seg

    # ----------------------------------------------------------------- kinematics
    def _check_theta(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape[-1:] != (self.n_dof,):
            raise SkeletonError(f"theta: expected shape (..., {self.n_dof}), got {theta.shape}")
        return theta

    def forward_kinematics(self, theta: np.ndarray) -> np.ndarray:
        """T_m(Theta) of eq. (2) for every joint m.

        theta: (D,) or (N, D) pose vectors. Returns (J, 4, 4) or (N, J, 4, 4): transforms from
        reference-pose world coordinates to posed world coordinates.
        """
        theta = self._check_theta(theta)
        batch = theta.reshape(-1, self.n_dof)
        n = batch.shape[0]
        # exp((theta^0_k + theta_k) xi_k) for all rotational DoF at once: (N, D-6, 4, 4).
        angles = batch[:, ROOT_DOF:] + self.reference_angles
        local = exp_twist(angles[:, :, None] * self.dof_twists[None])
        out = np.empty((n, self.n_joints, 4, 4))
        out[:, 0] = exp_twist(batch[:, :ROOT_DOF])
        dof = 0
        for i, j in enumerate(self.joints):
            T = out[:, j.parent] if i > 0 else out[:, 0]
            if self._has_offset[i]:
                T = T @ self._offset_inverse[i]
            for _ in range(j.n_dof):
                T = T @ local[:, dof]
                dof += 1
            out[:, i] = T
        return out.reshape(theta.shape[:-1] + (self.n_joints, 4, 4))

    def joint_positions(self, theta: np.ndarray) -> np.ndarray:
        """Posed joint centres: (J, 3) or (N, J, 3), metres, world frame."""
        T = self.forward_kinematics(theta)
        return np.einsum("...jab,jb->...ja", T[..., :3, :3], self.positions) + T[..., :3, 3]

    def joint_orientations(self, theta: np.ndarray) -> np.ndarray:
        """Posed world rotations of the joint frames: (J, 3, 3) or (N, J, 3, 3)."""
        T = self.forward_kinematics(theta)
        return T[..., :3, :3] @ self.orientations

    def posed_dof_lines(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Current world axis omega' and point q' of every rotational DoF (for linearising
        eq. (4): dX/dtheta_k = omega'_k x (X - q'_k)). Returns ((D-6, 3), (D-6, 3))."""
        theta = self._check_theta(theta)
        T = self.forward_kinematics(theta)
        # The DoF k of joint j acts after the parent's transform and the joint's earlier DoF;
        # the axis and point of DoF k are moved by those. Compute by partial products.
        local = exp_twist((theta[ROOT_DOF:] + self.reference_angles)[:, None] * self.dof_twists)
        axes = np.empty_like(self.dof_axes)
        points = np.empty_like(self.dof_axes)
        dof = 0
        for i, j in enumerate(self.joints):
            P = T[j.parent] if i > 0 else exp_twist(theta[:ROOT_DOF])
            if self._has_offset[i]:
                P = P @ self._offset_inverse[i]
            for _ in range(j.n_dof):
                axes[dof] = P[:3, :3] @ self.dof_axes[dof]
                points[dof] = P[:3, :3] @ self.positions[i] + P[:3, 3]
                P = P @ local[dof]
                dof += 1
        return axes, points
