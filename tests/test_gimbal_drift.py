"""The AR prediction without gimbal drift (worker.vision.tracking.prediction.without_gimbal_drift):
a ball joint in gimbal lock keeps no angle change that does not rotate it."""

from __future__ import annotations

import numpy as np

from worker.vision.body.skeleton import ROOT_DOF, Joint, Skeleton
from worker.vision.tracking.prediction import without_gimbal_drift
from worker.vision.tracking.settings import LocalOptimisationSettings

RCOND = LocalOptimisationSettings().prediction_gimbal_rcond
ANGLE_TOL_RAD = 1e-9
ROTATION_TOL = 1e-9


def _ball_joint() -> Skeleton:
    """A root and one 3-DoF joint (x, y, z axes, as a rig's ball joint), a hand below it."""
    xyz = np.eye(3)
    return Skeleton(
        [
            Joint("hip", -1, np.array([0.0, 0.0, 1.0])),
            Joint("lShldr", 0, np.array([0.2, 0.0, 1.4]), axes=xyz),
            Joint("lHand", 1, np.array([0.2, 0.0, 0.9])),
        ]
    )


def _rotation(skeleton: Skeleton, theta: np.ndarray) -> np.ndarray:
    return skeleton.forward_kinematics(theta)[1][:3, :3]


def test_a_locked_joint_loses_the_change_that_does_not_rotate_it():
    sk = _ball_joint()
    dofs = sk.dof_slices[1]
    last = np.zeros(sk.n_dof)
    last[dofs] = (0.3, np.pi / 2, -0.2)  # the middle axis at 90 degrees: x and the moved z align
    # Which of (a, 0, a) and (a, 0, -a) leaves the rotation unchanged depends on the signs;
    # find it, then drift along it as the AR prediction does.
    for null in ((1.0, 0.0, 1.0), (1.0, 0.0, -1.0)):
        moved = last.copy()
        moved[dofs] += 0.5 * np.array(null)
        if np.abs(_rotation(sk, moved) - _rotation(sk, last)).max() < ROTATION_TOL:
            break
    else:
        raise AssertionError("no null-space direction found")
    out = without_gimbal_drift(sk, last, moved, RCOND)
    assert np.abs(out[dofs] - last[dofs]).max() < ANGLE_TOL_RAD
    # A change that does rotate the joint (about the middle axis) is kept.
    turned = last.copy()
    turned[dofs.start + 1] += 0.1
    out = without_gimbal_drift(sk, last, moved + (turned - last), RCOND)
    np.testing.assert_allclose(out[dofs], turned[dofs], atol=ANGLE_TOL_RAD)
    # The root and the other DoF are never touched.
    assert np.array_equal(out[:ROOT_DOF], moved[:ROOT_DOF])


def test_away_from_gimbal_lock_the_prediction_is_unchanged():
    sk = _ball_joint()
    rng = np.random.default_rng(0)
    last = np.zeros(sk.n_dof)
    last[sk.dof_slices[1]] = (0.3, 0.4, -0.2)
    prediction = last + 0.3 * rng.standard_normal(sk.n_dof)
    assert np.array_equal(without_gimbal_drift(sk, last, prediction, RCOND), prediction)
