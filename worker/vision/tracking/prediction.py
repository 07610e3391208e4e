"""Pose prediction by a 3rd-order autoregression (paper Sec. 4.1.1, regulariser of eq. (4)).

    theta_hat_t = a1 theta_{t-1} + a2 theta_{t-2} + a3 theta_{t-3}.

The tracker uses the fixed coefficients ``a = (3, -3, 1)`` by default
(``TrackingSettings.local.autoregression_coefficients``): the exact extrapolation of a motion
with constant acceleration (the quadratic through the last three poses, evaluated one frame
on). ``fit_autoregression`` gives the alternative, coefficients fitted by least squares over a
longer history, for callers who want them.

Joint angles are extrapolated entry by entry. The root twist (v, omega) is not a vector space
quantity, so for coefficients that sum to 1 (all of the above) it is extrapolated as a rigid
motion, in the tangent space at the last root transform T_{t-1}:

    T_hat = exp(sum_k a_k log(T_{t-k} T_{t-1}^-1)) T_{t-1},

which is the same formula as for the angles when the motions are small (the log of
T_{t-1} T_{t-1}^-1 is 0, and sum_k a_k = 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.body.twists import exp_twist, log_twist

#: Default AR coefficients (a1, a2, a3): constant-acceleration extrapolation.
CONSTANT_ACCELERATION = (3.0, -3.0, 1.0)
#: Ridge (Tikhonov) weight of the least-squares AR fit, relative to the data scale (unitless).
AR_FIT_RIDGE = 1e-6
#: Coefficients used when fewer frames than the order are known: constant pose (1 frame),
#: constant velocity (2 frames).
_SHORT_HISTORY = {1: (1.0,), 2: (2.0, -1.0)}


class PredictionError(ValueError):
    """Bad pose history or coefficients."""


def _as_history(history: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
    h = np.asarray(history, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] == 0:
        raise PredictionError(
            f"history: expected shape (T, D) with T >= 1, most recent last; got {h.shape}"
        )
    if h.shape[1] < ROOT_DOF:
        raise PredictionError(f"history: poses need at least {ROOT_DOF} entries, got {h.shape[1]}")
    return h


def _predict_root(roots: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
    """Root twist extrapolated as a rigid motion (module docstring). roots: (n, 6), oldest
    first, n == len(coefficients); coefficients a_1..a_n apply to t-1..t-n."""
    T = exp_twist(roots[::-1])  # T[0] = frame t-1
    last_inv = np.linalg.inv(T[0])
    relative = log_twist(T @ last_inv)  # (n, 6), relative[0] = 0
    step = np.einsum("k,kd->d", coefficients, relative)
    return log_twist(exp_twist(step) @ T[0])


def predict_pose(
    history: Sequence[np.ndarray] | np.ndarray,
    coefficients: Sequence[float] = CONSTANT_ACCELERATION,
) -> np.ndarray:
    """theta_hat of the next frame from the poses so far.

    history: (T, D) float64 pose vectors (root twist (v m, omega rad), joint angles rad),
        oldest first, most recent last; T >= 1.
    coefficients: (a1, ..., an) applied to t-1, ..., t-n (paper: order 3). With T < n frames,
        constant pose (T = 1) or constant velocity (T = 2) is used instead.
    Returns (D,) float64, the predicted pose.
    """
    h = _as_history(history)
    a = np.asarray(coefficients, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise PredictionError("coefficients: at least one is needed")
    if h.shape[0] < a.size:
        a = np.asarray(_SHORT_HISTORY[min(h.shape[0], 2)], dtype=np.float64)
    recent = h[-a.size :][::-1]  # recent[0] = t-1
    out = np.einsum("k,kd->d", a, recent)
    if np.isclose(a.sum(), 1.0):
        out[:ROOT_DOF] = _predict_root(h[-a.size :, :ROOT_DOF], a)
    return out


def without_gimbal_drift(
    skeleton: Skeleton, theta_last: np.ndarray, prediction: np.ndarray, rcond: float
) -> np.ndarray:
    """The prediction with the angle changes that do not rotate any 3-DoF joint removed.

    A joint of three revolute axes (a rig's ball joint, the built-in human's spine, neck,
    shoulders and hips) in gimbal lock has two axes nearly aligned: turning one by +a and the
    other by -a leaves the joint's rotation as it was, so the silhouettes say nothing about
    that combination, and the AR prediction above extrapolates whatever drift it has
    (quadratically, for constant acceleration) until the angles reach thousands of radians
    and the rest of the pose follows. Per such joint, with J (3, 3) its world rotation axes at
    ``theta_last`` (``Skeleton.posed_dof_lines``: the angular-velocity Jacobian), the change
    d = prediction - theta_last is projected onto the right singular vectors of J whose
    singular value is above ``rcond`` times the largest: the part of d that rotates the joint
    is kept, the null-space part (zero rotation to first order) is dropped. Away from gimbal
    lock every singular value passes and the prediction is unchanged.

    theta_last, prediction: (D,) float64. rcond: relative singular-value cut, (0, 1).
    Returns (D,) float64.
    """
    out = np.asarray(prediction, dtype=np.float64).copy()
    last = np.asarray(theta_last, dtype=np.float64)
    axes, _ = skeleton.posed_dof_lines(last)
    for j, joint in enumerate(skeleton.joints):
        if joint.n_dof != 3:
            continue
        dofs = skeleton.dof_slices[j]
        jac = axes[dofs.start - ROOT_DOF : dofs.stop - ROOT_DOF].T
        _, sv, vt = np.linalg.svd(jac)
        keep = sv > rcond * sv[0]
        if keep.all():
            continue
        v = vt[keep]
        out[dofs] = last[dofs] + v.T @ (v @ (out[dofs] - last[dofs]))
    return out


def fit_autoregression(
    history: Sequence[np.ndarray] | np.ndarray, order: int = 3, ridge: float = AR_FIT_RIDGE
) -> np.ndarray:
    """Least-squares AR coefficients shared by all joint angles (the alternative to (3, -3, 1)).

    Solves min_a sum_{t, j} (theta_t,j - sum_k a_k theta_{t-k},j)^2 + ridge * s * n * |a|^2 over
    the joint angles (root excluded) of ``history`` (T, D), T >= order + 2, oldest first, with s
    the mean squared angle and n the number of equations. Returns (order,) float64 coefficients
    for ``predict_pose``.
    """
    h = _as_history(history)[:, ROOT_DOF:]
    if h.shape[0] < order + 2:
        raise PredictionError(
            f"history: need at least {order + 2} frames to fit order {order}, got {h.shape[0]}"
        )
    x = h
    rows = np.stack([x[order - k - 1 : len(x) - k - 1] for k in range(order)], axis=-1)
    A = rows.reshape(-1, order)  # (n * J, order)
    b = x[order:].reshape(-1)
    scale = max(float(np.mean(A * A)), 1e-12)
    lhs = A.T @ A + ridge * scale * len(A) * np.eye(order)
    return np.linalg.solve(lhs, A.T @ b)
