"""Learned landmarks in the global optimisation: a keypoint term of eq. (9) and the keypoint
test beside eq. (5)'s misalignment test (not in the paper).

The rows are those of the local optimisation (``keypoint_rows``: a visible limb landmark of a
view, the joint it stands for, its visibility w_r). For a pose Theta let d_r(Theta) be the
image distance, px, between the projection of row r's joint and its landmark, and s_c the
person's projected size in view c (the diagonal of the box of his joints projected at the
reference pose, px; fixed for the call so that E_K compares poses). Then

    E_K(Theta) = sum_r w_r min(d_r / s_c, g)^2 / sum_r w_r,

a truncated quadratic of the body-relative distance (g = ``local.keypoint_outlier_body``: a
landmark BlazePose put on the wrong person or limb costs g^2 whatever the pose, so it cannot
drag a limb), and the fitness of eq. (9) becomes E_S + gamma ||x - P(theta_hat)||^2 +
kappa E_K with kappa = ``global.keypoint_weight``.

Keypoint test. A limb whose landmarks lie far from its projection can still look aligned to
eq. (5) (a forearm folded inside the torso's outline has contour correspondences all along
it). For each distal landmark joint (elbows, wrists, knees, ankles) seen in at least
``MIN_VIEWS`` views, the median over the views of d_r / s_c above
``global.keypoint_misalignment_body`` labels the limb that carries that joint (its parent's
bone: an elbow or wrist off means the upper or lower arm is wrong); eq. (5)'s walk towards the
root then labels the rest of the chain. Where the test can decide (``decides``), it replaces
eq. (5)'s contour test by default (``global.keypoint_test_replaces_contour``): on real
footage the contour residuals of a well-placed body exceed eq. (5)'s threshold for most limbs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from worker.vision.body.skeleton import Skeleton
from worker.vision.tracking.keypoint_rows import KeypointRows, keypoint_rows
from worker.vision.tracking.observations import ViewObservation

#: A landmark joint is tested for misalignment only when this many views see its landmark: a
#: single view's landmark may be the other person's or the mirrored limb's.
MIN_VIEWS = 2
#: BlazePose landmarks whose joints the keypoint test checks: elbows, wrists, knees, ankles
#: (the shoulders and hips lie on the outline, not at the joint centre, and move with the trunk).
DISTAL_LANDMARKS = (13, 14, 15, 16, 25, 26, 27, 28)


class KeypointEnergy:
    """E_K of one person in one frame for batches of poses, and the keypoint test.

    skeleton: the person's Skeleton. observations: the views (their ``landmarks``, (33, 3) px
    and visibility, or None). joint_of: landmark index -> joint index
    (``learned.joint_map.landmark_joints``). theta_reference: (D,) the pose whose projected
    joints give each view's scale s_c (the local optimum). min_visibility: landmarks less
    visible are not used. outlier_body: g of the truncation, a fraction of s_c.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        observations: Sequence[ViewObservation],
        joint_of: Mapping[int, int],
        theta_reference: np.ndarray,
        min_visibility: float,
        outlier_body: float,
    ) -> None:
        self.skeleton = skeleton
        self.observations = list(observations)
        self.rows: KeypointRows = keypoint_rows(self.observations, joint_of, min_visibility)
        self.outlier_body = float(outlier_body)
        joints = skeleton.joint_positions(np.asarray(theta_reference, dtype=np.float64))
        self.scale = np.ones(len(self.observations))
        for c in np.unique(self.rows.camera):
            px, _ = self.observations[c].camera.project_with_depth(joints)
            self.scale[c] = max(float(np.linalg.norm(px.max(axis=0) - px.min(axis=0))), 1.0)

    def __len__(self) -> int:
        return len(self.rows)

    def relative_distances(self, thetas: np.ndarray) -> np.ndarray:
        """d_r / s_c for poses ``thetas`` (N, D): (N, R) float64; inf where the joint lies
        behind the camera."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=np.float64))
        joints = self.skeleton.joint_positions(thetas)  # (N, J, 3)
        rows = self.rows
        out = np.empty((len(thetas), len(rows)))
        for c in np.unique(rows.camera):
            at = np.flatnonzero(rows.camera == c)
            points = joints[:, rows.joint[at]].reshape(-1, 3)
            px, depth = self.observations[c].camera.project_with_depth(points)
            d = np.linalg.norm(px.reshape(len(thetas), len(at), 2) - rows.pixel[at], axis=2)
            d = np.where(depth.reshape(len(thetas), len(at)) > 0, d, np.inf)
            out[:, at] = d / self.scale[c]
        return out

    def __call__(self, thetas: np.ndarray) -> np.ndarray:
        """E_K (N,) of poses ``thetas`` (N, D) (module docstring); zeros without rows."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=np.float64))
        if len(self.rows) == 0:
            return np.zeros(len(thetas))
        r = np.minimum(self.relative_distances(thetas), self.outlier_body)
        w = self.rows.weight
        return (r**2 @ w) / w.sum()

    @property
    def decides(self) -> bool:
        """Whether the keypoint test can decide: some distal landmark is seen in at least
        MIN_VIEWS views."""
        distal = np.isin(self.rows.landmark, DISTAL_LANDMARKS)
        return bool(np.any(np.bincount(self.rows.landmark[distal], minlength=33) >= MIN_VIEWS))

    def misaligned_joints(self, theta: np.ndarray, threshold_body: float) -> np.ndarray:
        """The keypoint test (module docstring) at pose ``theta`` (D,): (J,) bool, True at the
        limbs (bone of joint m) whose distal landmark's median relative distance over at least
        MIN_VIEWS views exceeds ``threshold_body``."""
        out = np.zeros(self.skeleton.n_joints, dtype=bool)
        if len(self.rows) == 0:
            return out
        r = self.relative_distances(np.asarray(theta)[None])[0]
        for k in DISTAL_LANDMARKS:
            at = self.rows.landmark == k
            if np.count_nonzero(at) < MIN_VIEWS:
                continue
            if float(np.median(r[at])) > threshold_body:
                joint = int(self.rows.joint[at][0])
                parent = self.skeleton.joints[joint].parent
                out[parent if parent >= 0 else joint] = True
        return out
