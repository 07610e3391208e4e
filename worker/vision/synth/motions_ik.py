"""Point-target inverse kinematics on a twist skeleton, for retargeting and scripted motions.

Given world target positions for points rigidly attached to bones, find the pose Theta that
puts them there, in the least-squares sense, with the joint limits as hard bounds and a
quadratic pull towards a prior pose (the previous frame, for smooth sequences):

    min  sum_i w_i^2 |X_i(Theta) - Y_i|^2 + sum_k lambda_k^2 (theta_k - prior_k)^2

solved by scipy's trust-region reflective least squares with the analytic Jacobian of the
kinematic chain (the Plücker point-to-ray error of paper eq. (3), linearised): a point X driven by the
rotational DoF k moves by dX/dtheta_k = omega'_k x (X - q'_k). The root is optimised as
(pelvis position p, rotation vector r) rather than as the twist (v, omega), because then
dX/dp = I and dX/dr = -[X - p]x J_l(r) are exact; the result is converted back with
:func:`worker.vision.synth.motions_pose.root_twist`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.body.twists import exp_twist
from worker.vision.synth.motions_pose import (
    continuous_rotvec,
    left_jacobian_so3,
    root_pose,
    root_twist,
)

#: Default pull of a joint angle towards the prior, metres of point error per radian.
DEFAULT_PRIOR_WEIGHT_M_PER_RAD = 0.02
#: Joint angles are kept this far (radians) inside their limits: least squares needs a strictly
#: feasible start.
LIMIT_MARGIN_RAD = 1e-6
#: Stopping tolerance on the relative change of the cost and of the parameters.
SOLVER_TOLERANCE = 1e-8
#: Most function evaluations per solve.
MAX_EVALUATIONS = 200


class IkError(ValueError):
    """Inconsistent IK input (shapes, unknown joints)."""


@dataclass
class IkResult:
    """theta: (D,) the pose; errors: (P,) metres, |X_i - Y_i| per target point; evaluations."""

    theta: np.ndarray
    errors: np.ndarray
    evaluations: int


class PointIK:
    """IK for a fixed set of attached points.

    skeleton: the twist skeleton.
    joints: (P,) int, the bone each point rides on.
    points: (P, 3) float64, metres, reference-pose world positions of the points.
    free: (D,) bool, which entries of Theta may change (all by default); the root is free when
        any of its 6 entries is marked free (it is then optimised as a whole).
    """

    def __init__(
        self,
        skeleton: Skeleton,
        joints: Sequence[int] | np.ndarray,
        points: np.ndarray,
        free: np.ndarray | None = None,
    ):
        self.skeleton = skeleton
        self.joints = np.asarray(joints, dtype=np.int64)
        self.points = np.asarray(points, dtype=np.float64)
        P = len(self.joints)
        if self.points.shape != (P, 3):
            raise IkError(f"points: expected shape ({P}, 3), got {self.points.shape}")
        if P and (self.joints.min() < 0 or self.joints.max() >= skeleton.n_joints):
            raise IkError("joints index outside the skeleton")
        free = np.ones(skeleton.n_dof, bool) if free is None else np.asarray(free, bool)
        if free.shape != (skeleton.n_dof,):
            raise IkError(f"free: expected shape ({skeleton.n_dof},), got {free.shape}")
        self.root_free = bool(free[:ROOT_DOF].any())
        self.free_dofs = np.flatnonzero(free[ROOT_DOF:])  # indices into the rotational DoF
        # influence[i, k]: does rotational DoF k move point i (is its joint on i's chain)?
        chains = [set(skeleton.chain(int(j))) for j in self.joints]
        self.influence = np.array(
            [[skeleton.dof_joint[k] in c for k in range(len(skeleton.dof_joint))] for c in chains],
            dtype=bool,
        ).reshape(P, -1)
        self.lower = skeleton.lower_limits[ROOT_DOF:][self.free_dofs]
        self.upper = skeleton.upper_limits[ROOT_DOF:][self.free_dofs]

    # ------------------------------------------------------------------ kinematics
    def kinematics(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint transforms (J, 4, 4) of eq. (2) and the posed axis (K, 3) and point (K, 3) of
        every rotational DoF, in one pass (same products as Skeleton.forward_kinematics)."""
        sk = self.skeleton
        local = exp_twist(theta[ROOT_DOF:, None] * sk.dof_twists)
        T = np.empty((sk.n_joints, 4, 4))
        axes = np.empty_like(sk.dof_axes)
        origins = np.empty_like(sk.dof_axes)
        root = exp_twist(theta[:ROOT_DOF])
        k = 0
        for i, joint in enumerate(sk.joints):
            M = T[joint.parent] if i > 0 else root
            q = sk.positions[i]
            for _ in range(joint.n_dof):
                axes[k] = M[:3, :3] @ sk.dof_axes[k]
                origins[k] = M[:3, :3] @ q + M[:3, 3]
                M = M @ local[k]
                k += 1
            T[i] = M
        return T, axes, origins

    def posed_points(self, theta: np.ndarray) -> np.ndarray:
        """(P, 3) world positions of the points at pose theta (D,)."""
        T, _, _ = self.kinematics(np.asarray(theta, dtype=np.float64))
        Tj = T[self.joints]
        return np.einsum("pab,pb->pa", Tj[:, :3, :3], self.points) + Tj[:, :3, 3]

    # ------------------------------------------------------------------ solving
    def _unpack(self, x: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        theta = base.copy()
        r = None
        n = 0
        if self.root_free:
            p, r = x[:3], x[3:6]
            theta[:ROOT_DOF] = root_twist(self.skeleton, Rotation.from_rotvec(r).as_matrix(), p, r)
            n = 6
        theta[ROOT_DOF + self.free_dofs] = x[n:]
        return theta, r

    def solve(
        self,
        targets: np.ndarray,
        theta0: np.ndarray,
        *,
        weights: np.ndarray | None = None,
        prior: np.ndarray | None = None,
        prior_weight: float | np.ndarray = DEFAULT_PRIOR_WEIGHT_M_PER_RAD,
        max_evaluations: int = MAX_EVALUATIONS,
    ) -> IkResult:
        """Fit the pose to ``targets`` (P, 3) metres, starting from ``theta0`` (D,).

        weights: (P,) per-point weights (1 by default; 0 ignores a point).
        prior: (D,) pose the free joint angles are pulled towards (theta0 by default), with
            ``prior_weight`` (scalar or (D,), metres per radian). The root has no prior.
        Entries of Theta that are not free keep their value in theta0.
        """
        sk = self.skeleton
        P = len(self.joints)
        targets = np.asarray(targets, dtype=np.float64)
        if targets.shape != (P, 3):
            raise IkError(f"targets: expected shape ({P}, 3), got {targets.shape}")
        theta0 = np.asarray(theta0, dtype=np.float64)
        if theta0.shape != (sk.n_dof,):
            raise IkError(f"theta0: expected shape ({sk.n_dof},), got {theta0.shape}")
        w = np.ones(P) if weights is None else np.asarray(weights, dtype=np.float64)
        prior = theta0 if prior is None else np.asarray(prior, dtype=np.float64)
        lam = np.broadcast_to(np.asarray(prior_weight, dtype=np.float64), (sk.n_dof,))
        lam = lam[ROOT_DOF:][self.free_dofs]
        prior_free = prior[ROOT_DOF:][self.free_dofs]

        x0, lower, upper = self._start(theta0)
        if x0.size == 0:
            errors = np.linalg.norm(self.posed_points(theta0) - targets, axis=1)
            return IkResult(theta0.copy(), errors, 0)

        problem = _IkProblem(self, targets, theta0, w, lam, prior_free)
        sol = least_squares(
            problem.fun,
            x0,
            jac=problem.jac,
            bounds=(lower, upper),
            method="trf",
            x_scale=1.0,
            ftol=SOLVER_TOLERANCE,
            xtol=SOLVER_TOLERANCE,
            gtol=SOLVER_TOLERANCE,
            max_nfev=max_evaluations,
        )
        theta, _ = self._unpack(sol.x, theta0)
        errors = np.linalg.norm(self.posed_points(theta) - targets, axis=1)
        return IkResult(theta, errors, int(sol.nfev))

    def _start(self, theta0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unknowns x at theta0 (D,) and their bounds: root position (metres) and rotation
        vector (radians) when the root is free, then the free joint angles (radians), kept
        LIMIT_MARGIN_RAD inside their limits. Returns (x0, lower, upper), (n,) each."""
        sk = self.skeleton
        x0_parts = []
        lower: list[float] | np.ndarray = []
        upper: list[float] | np.ndarray = []
        if self.root_free:
            R0, p0 = root_pose(sk, theta0)
            r0 = continuous_rotvec(R0, theta0[3:ROOT_DOF])
            x0_parts += [p0, r0]
            lower += [-np.inf] * 6
            upper += [np.inf] * 6
        angles0 = theta0[ROOT_DOF:][self.free_dofs]
        angles0 = np.clip(angles0, self.lower + LIMIT_MARGIN_RAD, self.upper - LIMIT_MARGIN_RAD)
        x0 = np.concatenate(x0_parts + [angles0])
        lower = np.concatenate([lower, self.lower])
        upper = np.concatenate([upper, self.upper])
        return x0, lower, upper


class _IkProblem:
    """Residuals and Jacobian of one ``PointIK.solve``: the weighted point offsets
    w_i (X_i(x) - target_i) (metres) and the prior lam (angles - prior) on the free angles.

    ik: the PointIK; targets: (P, 3) metres; theta0: (D,) the pose the unknowns complete;
    w: (P,) point weights; lam: (K',) prior weights, metres per radian; prior_free: (K',)
    radians. The kinematics of the last x are cached (least_squares asks fun and jac at the
    same x).
    """

    def __init__(
        self,
        ik: PointIK,
        targets: np.ndarray,
        theta0: np.ndarray,
        w: np.ndarray,
        lam: np.ndarray,
        prior_free: np.ndarray,
    ):
        self.ik = ik
        self.targets = targets
        self.theta0 = theta0
        self.w = w
        self.lam = lam
        self.prior_free = prior_free
        self.n_root = 6 if ik.root_free else 0
        self.cache: dict = {}

    def evaluate(self, x: np.ndarray) -> dict:
        """Pose, root rotation vector, points X (P, 3) metres and posed DoF axes and origins
        at x, computed once per x."""
        ik, cache = self.ik, self.cache
        key = x.tobytes()
        if cache.get("key") != key:
            theta, r = ik._unpack(x, self.theta0)
            T, axes, origins = ik.kinematics(theta)
            Tj = T[ik.joints]
            X = np.einsum("pab,pb->pa", Tj[:, :3, :3], ik.points) + Tj[:, :3, 3]
            cache.update(key=key, theta=theta, r=r, X=X, axes=axes, origins=origins)
        return cache

    def fun(self, x: np.ndarray) -> np.ndarray:
        """Residuals (3 P + K',)."""
        c = self.evaluate(x)
        w, lam = self.w, self.lam
        res_points = (w[:, None] * (c["X"] - self.targets)).ravel()
        return np.concatenate([res_points, lam * (x[self.n_root :] - self.prior_free)])

    def jac(self, x: np.ndarray) -> np.ndarray:
        """Jacobian (3 P + K', n) of ``fun``: root translation and rotation (left Jacobian of
        SO(3)) columns, then axis x (X - origin) for every free angle that moves the point."""
        ik, w, lam, n_root = self.ik, self.w, self.lam, self.n_root
        P = len(ik.joints)
        c = self.evaluate(x)
        X = c["X"]
        J = np.zeros((3 * P + len(lam), x.size))
        if ik.root_free:
            p, r = x[:3], c["r"]
            Jl = left_jacobian_so3(r)
            for i in range(P):
                d = X[i] - p
                J[3 * i : 3 * i + 3, 0:3] = np.eye(3) * w[i]
                # d(omega x d) = -[d]x omega, with omega = J_l(r) dr
                dx = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
                J[3 * i : 3 * i + 3, 3:6] = -dx @ Jl * w[i]
        axes = c["axes"][ik.free_dofs]  # (K', 3)
        origins = c["origins"][ik.free_dofs]
        infl = ik.influence[:, ik.free_dofs]  # (P, K')
        cols = np.cross(axes[None, :, :], X[:, None, :] - origins[None, :, :])  # (P, K', 3)
        cols *= (infl * w[:, None])[:, :, None]
        J[: 3 * P, n_root:] = cols.transpose(0, 2, 1).reshape(3 * P, -1)
        J[3 * P :, n_root:] = np.diag(lam)
        return J


def joint_point_specs(skeleton: Skeleton, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Joint centres as IK points: joint indices (P,) and reference positions (P, 3)."""
    try:
        idx = np.array([skeleton.index[n] for n in names], dtype=np.int64)
    except KeyError as e:
        raise IkError(f"unknown joint {e.args[0]!r}") from None
    return idx, skeleton.positions[idx].copy()
