"""Local pose optimisation (paper Sec. 4.1.1, eq. (3)-(4)).

Minimises

    1/2 sum_i w_i |X_i(Theta) x D_i - M_i|^2  +  1/2 sum_j beta^2 (theta_j - theta_hat_j)^2

over the pose Theta, with (D_i, M_i) the Plücker line of the ray through the pixel x_i of
correspondence i (Camera.plucker), X_i(Theta) = T_{m_i}(Theta) V_i its model vertex moved
rigidly by its dominant bone m_i = argmax_m alpha_{i,m} (no skinning inside the energy, as the
paper says after eq. (3)) and theta_hat the autoregressive prediction (prediction.py; the
tracker passes it in as ``theta_prediction``). The regulariser rows beta theta_j = beta
theta_hat_j apply to every entry of Theta; for the root twist the difference is the world twist
log(T_hat_0 T_0^-1) from the current to the predicted root motion.

Gauss-Newton. Each iteration linearises at the current pose with exp(theta xi) ~ I + theta xi
(the Plücker point-to-ray error of paper eq. (3), linearised) and solves the D x D (39 x 39 for the human)
normal equations (J^T W J + beta^2 I) delta = -J^T W e + beta^2 (theta_hat - theta), built bone
by bone. The root update is composed on the left, T_0 <- exp(delta_0) T_0; joint angles are
added and kept inside their limits by a small active-set solve.

Contour points slide: x_i is the closest point of the image contour, so the contour rows are
linearised as u_i . e_i with u_i = N_i x D_i (N_i the 3D direction, perpendicular to the ray, of
the image contour normal at x_i), the derivative of eq. (3) for a locally straight contour; its
fixed point is that of eq. (4). Texture rows keep all three components (a SIFT feature does not
slide). The derivation: docs/notes/tracking.md.

Per iteration (settings.local):

* contour correspondences are recomputed at the current pose, all with w^C = 1;
* texture correspondences (SIFT, fixed for the frame) share sum w^T = alpha sum w^C, alpha =
  ``alpha_first`` (2.0) in the first iteration and ``alpha_after`` (0.1) after;
* texture outliers: reprojection error above ``texture_outlier_px`` from the second iteration
  on, above ``contour_search_px`` in the first (the prediction may be off by more);
* the surface is re-posed by dual-quaternion skinning (template.pose) between iterations;
* learned 2D landmarks (``ViewObservation.landmarks``, where the foreground used the learned
  stage; not in the paper) add rows of the same point-to-ray form whose model point is the
  joint centre (``keypoint_rows.py``): sum w^K = ``keypoint_weight`` sum w^C, shared in
  proportion to visibility; a landmark farther from its projected joint at the iteration's
  pose than ``keypoint_outlier_body`` x the person's projected size is left out of that
  iteration.

Step control. A step is accepted when neither the iteration's objective nor the contour energy
(mean squared point-to-ray distance, mm^2, eq. (5)) rises at the new pose; otherwise it is
halved, up to ``MAX_STEP_HALVINGS`` times, and then the optimisation stops. Not in the paper:
when this happens in the first iteration and ``retry_first_with_alpha_after`` is set (the
default; off in the ``paper`` profile), that iteration is tried once more with alpha =
``alpha_after`` (same texture gate), so wrong SIFT matches leading the first step do not end
the frame at the previous pose; a note in LocalResult.notes says so (measurements:
docs/notes/rigs.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.body.skinning import SkinningMethod
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import exp_twist, log_twist
from worker.vision.cameras import Camera
from worker.vision.tracking.correspondences import (
    CONTOUR,
    TEXTURE,
    ContourGenerator,
    Correspondences,
    TextureMatches,
    contour_correspondences,
    outline_vertices,
)
from worker.vision.tracking.keypoint_rows import KeypointRows, keypoint_rows
from worker.vision.tracking.observations import ViewObservation
from worker.vision.tracking.settings import TrackingSettings

#: Times a step that raises the energy is halved before the optimisation stops.
MAX_STEP_HALVINGS = 2
#: Metres to millimetres, for energies reported in mm^2 (eq. (5)'s unit).
MM_PER_M = 1000.0
#: Relative energy increase tolerated as rounding when accepting a step (unitless).
ENERGY_RTOL = 1e-9


class LocalOptimisationError(ValueError):
    """Inconsistent inputs to the local optimisation."""


@dataclass(eq=False)
class LocalResult:
    """Outcome of the local optimisation of one person in one frame.

    theta: (D,) float64, the optimised pose.
    energies: contour energy, mm^2 (mean squared point-to-ray distance of the contour
        correspondences, each recomputed at that pose), at the initial pose and after every
        accepted iteration; non-increasing.
    objectives: the eq. (4) objective (unit contour weights, the iteration's texture weights,
        regulariser included, contour rows across the contour), metres^2, at the start of each
        iteration and at the end.
    correspondences: the correspondences at the final pose: contour ones recomputed there,
        plus the texture inliers at the final pose (for diagnostics).
    detection: the contour correspondences of eq. (5) at the final pose: every model outline
        vertex matched to its closest compatible image contour point within
        ``GlobalOptimisationSettings.misalignment_search_px`` (misalignment.py).
    detection_outline: per view the (K_c,) int64 model outline vertices at the final pose
        (``outline_vertices``), for the coverage test of misalignment.py.
    vertices: (V, 3) float64, metres, the surface posed at ``theta`` (DQS).
    iterations: Gauss-Newton iterations whose step was accepted.
    texture_inliers: texture correspondences within ``texture_outlier_px`` at the final pose.
    notes: why the iterations stopped early, if they did, and whether the first iteration was
        retried with ``alpha_after`` (``retry_first_with_alpha_after``).
    """

    theta: np.ndarray
    energies: list[float]
    objectives: list[float]
    correspondences: Correspondences
    vertices: np.ndarray
    iterations: int
    texture_inliers: int = 0
    notes: list[str] = field(default_factory=list)
    detection: Correspondences | None = None
    detection_outline: list[np.ndarray] | None = None


# ----------------------------------------------------------------------------- geometry
def chain_dof_mask(skeleton: Skeleton) -> np.ndarray:
    """(J, D - 6) bool: entry [m, k] is True when joint DoF k lies on the chain of bone m."""
    mask = np.zeros((skeleton.n_joints, skeleton.n_dof - ROOT_DOF), dtype=bool)
    for m in range(skeleton.n_joints):
        mask[m] = np.isin(skeleton.dof_joint, skeleton.chain(m))
    return mask


def point_to_ray_residuals(points: np.ndarray, D: np.ndarray, M: np.ndarray) -> np.ndarray:
    """e_i = X_i x D_i - M_i of eq. (3): (N, 3) float64, metres; |e_i| is the distance of
    point X_i (N, 3) metres to the line (D_i unit (N, 3), M_i (N, 3) metres)."""
    return np.cross(points, D) - M


def contour_directions(
    camera: Camera, pixels: np.ndarray, normals: np.ndarray, D: np.ndarray
) -> np.ndarray:
    """u_i = N_i x D_i (N, 3), unit: the direction of the residual X x D - M that moves the
    point across the image contour at x_i (normal (N, 2) unit, pixels (N, 2), D (N, 3) the
    rays' directions). N_i is the 3D direction perpendicular to the ray that projects along
    the image normal; u_i is parallel to D x D' with D' the ray through x_i + normal."""
    D2, _ = camera.plucker(pixels + normals, strict=False)
    u = np.cross(D, D2)
    return u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)


def project_residuals(e: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Residuals (N, 3) with rows of non-zero U (N, 3) replaced by their component along U:
    (u . e) u. Works on Jacobians (N, 3, K) too."""
    if e.ndim == 2:
        along = np.einsum("nd,nd->n", e, U)[:, None] * U
        return np.where(np.any(U != 0, axis=1)[:, None], along, e)
    along = np.einsum("ndk,nd->nk", e, U)[:, None, :] * U[:, :, None]
    return np.where(np.any(U != 0, axis=1)[:, None, None], along, e)


def point_jacobian(
    skeleton: Skeleton,
    theta: np.ndarray,
    points: np.ndarray,
    bones: np.ndarray,
    chain_mask: np.ndarray | None = None,
) -> np.ndarray:
    """dX_i/dTheta of points rigidly carried by their bones, linearised at ``theta``.

    points: (N, 3) float64, metres, posed at ``theta``; bones: (N,) int64 joint index m_i.
    Columns: the root (dv: identity, domega: -[X]x, i.e. domega x X), then joint DoF k:
    omega'_k x (X - q'_k) where k is on the chain of m_i, else 0.
    Returns (N, 3, D) float64.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise LocalOptimisationError(f"points: expected shape (N, 3), got {points.shape}")
    bones = np.asarray(bones, dtype=np.int64)
    if bones.shape != (len(points),):
        raise LocalOptimisationError(f"bones: expected shape ({len(points)},), got {bones.shape}")
    if chain_mask is None:
        chain_mask = chain_dof_mask(skeleton)
    lines = skeleton.posed_dof_lines(theta) if skeleton.n_dof > ROOT_DOF else None
    J = np.zeros((len(points), 3, skeleton.n_dof))
    for rows in _rows_by_bone(bones):
        cols = _bone_columns(chain_mask, int(bones[rows[0]]))
        J[np.ix_(rows, np.arange(3), cols)] = _bone_point_jacobian(points[rows], cols, lines)
    return J


def _rows_by_bone(bones: np.ndarray) -> list[np.ndarray]:
    """Row indices grouped by bone value (bones (N,) int64)."""
    order = np.argsort(bones, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(bones[order])) + 1) if len(order) else []


def _bone_columns(chain_mask: np.ndarray, bone: int) -> np.ndarray:
    """Columns of Theta that move points of ``bone``: the root's six, then its chain DoF."""
    return np.concatenate([np.arange(ROOT_DOF), ROOT_DOF + np.flatnonzero(chain_mask[bone])])


def _bone_point_jacobian(
    points: np.ndarray, cols: np.ndarray, lines: tuple[np.ndarray, np.ndarray] | None
) -> np.ndarray:
    """dX/dTheta (N, 3, len(cols)) of points of one bone on the columns ``cols`` (the root's
    six, then that bone's chain DoF), lines = Skeleton.posed_dof_lines at the pose."""
    n = len(points)
    J = np.zeros((n, 3, len(cols)))
    J[:, :, :3] = np.eye(3)
    J[:, 0, 4], J[:, 0, 5] = points[:, 2], -points[:, 1]  # domega x X, columns e_a x X
    J[:, 1, 3], J[:, 1, 5] = -points[:, 2], points[:, 0]
    J[:, 2, 3], J[:, 2, 4] = points[:, 1], -points[:, 0]
    if len(cols) > ROOT_DOF:
        k = cols[ROOT_DOF:] - ROOT_DOF
        assert lines is not None  # given for a bone with chain DoF
        axes, anchors = lines[0][k], lines[1][k]
        J[:, :, ROOT_DOF:] = np.cross(
            axes[None, :, :], points[:, None, :] - anchors[None, :, :]
        ).transpose(0, 2, 1)
    return J


def ray_jacobian(point_jac: np.ndarray, D: np.ndarray) -> np.ndarray:
    """d(X x D)/dTheta = (dX/dTheta) x D: (N, 3, D_pose) from point_jac (N, 3, D_pose) and
    unit directions D (N, 3)."""
    return np.cross(point_jac, D[:, :, None], axisa=1, axisb=1, axisc=1)


def compose_update(theta: np.ndarray, delta: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """New pose after a Gauss-Newton step: root T_0 <- exp(delta_0) T_0, joints theta + delta,
    clamped to the joint limits. theta, delta: (D,) float64."""
    out = theta + delta
    out[:ROOT_DOF] = log_twist(exp_twist(delta[:ROOT_DOF]) @ exp_twist(theta[:ROOT_DOF]))
    return skeleton.clamp(out)


def prediction_difference(theta: np.ndarray, prediction: np.ndarray) -> np.ndarray:
    """theta_hat - theta for the regulariser: joint angles entry by entry, the root as the
    world twist log(T_hat_0 T_0^-1) that the update composes on the left. (D,) float64."""
    diff = prediction - theta
    diff[:ROOT_DOF] = log_twist(
        exp_twist(prediction[:ROOT_DOF]) @ np.linalg.inv(exp_twist(theta[:ROOT_DOF]))
    )
    return diff


# ----------------------------------------------------------------------------- optimiser
class _Problem:
    """Everything fixed during one frame's optimisation, plus the per-pose evaluation."""

    def __init__(
        self,
        template: BodyTemplate,
        observations: Sequence[ViewObservation],
        prediction: np.ndarray,
        texture: TextureMatches | None,
        settings: TrackingSettings,
        surface: np.ndarray | None,
    ):
        self.template = template
        self.skeleton = template.skeleton
        self.observations = list(observations)
        self.prediction = prediction
        self.settings = settings
        self.surface = surface
        self.bones = template.dominant_bone
        self.chain_mask = chain_dof_mask(self.skeleton)
        self.generator = ContourGenerator(template.faces)
        self.tree_cache: dict = {}
        # outline vertices of the last surface asked for: (vertices, per-view indices)
        self._outline: tuple[np.ndarray, list[np.ndarray]] | None = None
        tex = (
            Correspondences.empty() if texture is None else texture.select(texture.kind == TEXTURE)
        )
        if len(tex) and (tex.camera.min() < 0 or tex.camera.max() >= len(self.observations)):
            raise LocalOptimisationError(
                f"texture: camera index out of range 0..{len(self.observations) - 1}"
            )
        if len(tex) and (tex.vertex.min() < 0 or tex.vertex.max() >= template.n_vertices):
            raise LocalOptimisationError("texture: vertex index out of range")
        self.texture = tex
        # Plücker lines of the texture pixels are fixed for the frame
        self.texture_lines = self._lines(tex)
        self.keypoints = self._keypoints()
        self.keypoint_lines = self._keypoint_lines(self.keypoints)

    def _keypoints(self) -> KeypointRows:
        from worker.vision.learned.joint_map import landmark_joints

        local = self.settings.local
        if local.keypoint_weight <= 0:
            return keypoint_rows([], {}, 1.0)
        joint_of = landmark_joints(self.skeleton.names)
        return keypoint_rows(self.observations, joint_of, local.keypoint_min_visibility)

    def _keypoint_lines(self, rows: KeypointRows) -> tuple[np.ndarray, np.ndarray]:
        """Plücker lines (D, M), each (N, 3), of the landmark pixels (fixed for the frame)."""
        D = np.zeros((len(rows), 3))
        M = np.zeros((len(rows), 3))
        for c in np.unique(rows.camera):
            at = np.flatnonzero(rows.camera == c)
            D[at], M[at] = self.observations[c].camera.plucker(rows.pixel[at], strict=False)
        return D, M

    def _lines(self, corr: Correspondences) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plücker lines (D, M) of the rows' pixels and their contour directions U (N, 3):
        unit u = N x D for contour rows with a normal (N the 3D direction of the image normal,
        see ``contour_directions``), zeros for the others."""
        D = np.zeros((len(corr), 3))
        M = np.zeros((len(corr), 3))
        U = np.zeros((len(corr), 3))
        assert corr.normal is not None  # __post_init__ fills it
        for c in np.unique(corr.camera):
            rows = np.flatnonzero(corr.camera == c)
            camera = self.observations[c].camera
            D[rows], M[rows] = camera.plucker(corr.pixel[rows], strict=False)
            slide = rows[(corr.kind[rows] == CONTOUR) & np.any(corr.normal[rows] != 0, axis=1)]
            if slide.size:
                U[slide] = contour_directions(
                    camera, corr.pixel[slide], corr.normal[slide], D[slide]
                )
        return D, M, U

    def pose(self, theta: np.ndarray) -> np.ndarray:
        return self.template.pose(
            theta, method=cast(SkinningMethod, self.settings.skinning), vertices=self.surface
        )

    def outline_of(self, vertices: np.ndarray) -> list[np.ndarray]:
        """Per view the model outline vertices of ``vertices`` (cached for the last pose)."""
        if self._outline is None or self._outline[0] is not vertices:
            cameras = [o.camera for o in self.observations]
            side = self.settings.local.contour_render_side_px
            self._outline = (vertices, outline_vertices(vertices, self.generator, cameras, side))
        return self._outline[1]

    def contours(self, vertices: np.ndarray, search_px: float | None = None) -> Correspondences:
        local = self.settings.local
        outline = self.outline_of(vertices)
        return contour_correspondences(
            vertices,
            self.generator,
            self.observations,
            search_px=local.contour_search_px if search_px is None else search_px,
            max_per_view=local.max_contour_points_per_view,
            tree_cache=self.tree_cache,
            outline=outline,
            render_side_px=local.contour_render_side_px,
        )

    def texture_inliers(self, vertices: np.ndarray, threshold_px: float) -> np.ndarray:
        """(N_T,) bool: texture matches whose reprojection error at ``vertices`` is within
        ``threshold_px`` pixels."""
        tex = self.texture
        keep = np.zeros(len(tex), dtype=bool)
        for c in np.unique(tex.camera):
            rows = np.flatnonzero(tex.camera == c)
            px, depth = self.observations[c].camera.project_with_depth(vertices[tex.vertex[rows]])
            err = np.linalg.norm(px - tex.pixel[rows], axis=1)
            keep[rows] = (depth > 0) & (err <= threshold_px)
        return keep

    def keypoint_inliers(self, joints: np.ndarray) -> np.ndarray:
        """(N_K,) bool: landmarks within ``keypoint_outlier_body`` x the person's projected
        size of their joint projected from ``joints`` (J, 3) m."""
        rows = self.keypoints
        keep = np.zeros(len(rows), dtype=bool)
        fraction = self.settings.local.keypoint_outlier_body
        for c in np.unique(rows.camera):
            at = np.flatnonzero(rows.camera == c)
            camera = self.observations[c].camera
            everyone, _ = camera.project_with_depth(joints)
            size = float(np.linalg.norm(everyone.max(axis=0) - everyone.min(axis=0)))
            px, depth = camera.project_with_depth(joints[rows.joint[at]])
            error = np.linalg.norm(px - rows.pixel[at], axis=1)
            keep[at] = (depth > 0) & (error <= fraction * size)
        return keep


@dataclass(eq=False)
class _State:
    """The pose being optimised with its surface and correspondences."""

    theta: np.ndarray
    vertices: np.ndarray
    contour: Correspondences
    lines: tuple[np.ndarray, np.ndarray, np.ndarray]
    contour_energy_mm2: float
    joints: np.ndarray  # (J, 3) m, the skeleton's joint centres at theta


def _state(problem: _Problem, theta: np.ndarray) -> _State:
    vertices = problem.pose(theta)
    joints = problem.skeleton.joint_positions(theta)
    contour = problem.contours(vertices)
    D, M, U = problem._lines(contour)
    if len(contour):
        e = point_to_ray_residuals(vertices[contour.vertex], D, M)
        energy = float(np.mean(np.einsum("nd,nd->n", e, e))) * MM_PER_M**2
    else:
        energy = float("inf")
    return _State(theta, vertices, contour, (D, M, U), energy, joints)


def _objective_terms(
    problem: _Problem, state: _State, inliers: np.ndarray, alpha: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stacked model points (N, 3) m, their bones (N,), lines D, M, contour directions U and
    weights of the iteration: contour, texture (vertices), then landmark rows (joints)."""
    tex = problem.texture.select(inliers)
    D_t, M_t, U_t = (a[inliers] for a in problem.texture_lines)
    n_c, n_t = len(state.contour), len(tex)
    w_t = alpha * (n_c if n_c else 1) / n_t if n_t else 0.0
    vertex = np.concatenate([state.contour.vertex, tex.vertex])
    keep = problem.keypoint_inliers(state.joints)
    kp = problem.keypoints.select(keep)
    D_k, M_k = (a[keep] for a in problem.keypoint_lines)
    share = problem.settings.local.keypoint_weight * (n_c if n_c else 1)
    total = float(kp.weight.sum())
    w_k = share * kp.weight / total if total > 0 else np.zeros(len(kp))
    points = np.concatenate([state.vertices[vertex], state.joints[kp.joint]])
    bones = np.concatenate([problem.bones[vertex], kp.joint])
    D = np.concatenate([state.lines[0], D_t, D_k])
    M = np.concatenate([state.lines[1], M_t, M_k])
    U = np.concatenate([state.lines[2], U_t, np.zeros((len(kp), 3))])
    w = np.concatenate([np.ones(n_c), np.full(n_t, w_t), w_k])
    return points, bones, D, M, U, w


def _objective(
    problem: _Problem, state: _State, inliers: np.ndarray, alpha: float, beta: float
) -> float:
    points, _, D, M, U, w = _objective_terms(problem, state, inliers, alpha)
    e = project_residuals(point_to_ray_residuals(points, D, M), U)
    reg = prediction_difference(state.theta, problem.prediction)
    return 0.5 * float(w @ np.einsum("nd,nd->n", e, e)) + 0.5 * beta**2 * float(reg @ reg)


def gauss_newton_step(
    skeleton: Skeleton,
    theta: np.ndarray,
    points: np.ndarray,
    bones: np.ndarray,
    D: np.ndarray,
    M: np.ndarray,
    weights: np.ndarray,
    prediction: np.ndarray,
    beta: float,
    chain_mask: np.ndarray | None = None,
    directions: np.ndarray | None = None,
) -> np.ndarray:
    """One regularised Gauss-Newton step of eq. (4) at ``theta`` (module docstring).

    points: (N, 3) metres, the model points X_i posed at theta; bones (N,) their m_i; D, M
    (N, 3) their Plücker lines; weights (N,) w_i; prediction (D,) theta_hat; beta (m/rad);
    directions: (N, 3) contour directions u_i (``contour_directions``) of rows whose image
    point slides along the contour, zeros (or None) for fixed image points.
    Returns delta (D,) float64, to be applied with ``compose_update``.
    """
    n_dof = skeleton.n_dof
    reg = prediction_difference(theta, prediction)
    H = beta**2 * np.eye(n_dof)
    g = beta**2 * reg
    if len(points):
        if chain_mask is None:
            chain_mask = chain_dof_mask(skeleton)
        lines = skeleton.posed_dof_lines(theta) if n_dof > ROOT_DOF else None
        U = np.zeros_like(points) if directions is None else directions
        e = project_residuals(point_to_ray_residuals(points, D, M), U)  # (N, 3)
        sw = np.sqrt(weights)
        # Rows of bone m only touch the root and the DoF on m's chain: accumulate J^T W J
        # per bone on those columns (a dense (3N, D) product is ~10x slower here).
        for rows in _rows_by_bone(bones):
            cols = _bone_columns(chain_mask, int(bones[rows[0]]))
            dX = _bone_point_jacobian(points[rows], cols, lines)
            A = project_residuals(ray_jacobian(dX, D[rows]), U[rows]) * sw[rows, None, None]
            A = A.reshape(-1, len(cols))
            b = (e[rows] * sw[rows, None]).reshape(-1)
            H[np.ix_(cols, cols)] += A.T @ A
            g[cols] -= A.T @ b
    return _bounded_solve(H, g, skeleton.lower_limits - theta, skeleton.upper_limits - theta)


def _bounded_solve(H: np.ndarray, g: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Minimise 1/2 d^T H d - g^T d subject to low <= d <= high (H positive definite).

    A small active-set loop (no library solver for a dense 39 x 39 box-constrained QP is in the
    stack; scipy.optimize.lsq_linear needs the rectangular J, costlier to pass around): solve
    with the free entries, fix every entry that leaves its box at the bound it crossed, solve
    again; a joint sitting at its limit (e.g. the straight knee of the reference pose) then
    stops steering the other DoF through a step that clamping would undo.
    """
    n = len(g)
    delta = np.zeros(n)
    free = np.ones(n, dtype=bool)
    for _ in range(n):
        fixed = ~free
        rhs = g[free] - H[np.ix_(free, fixed)] @ delta[fixed]
        delta[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        out = free & ((delta < low) | (delta > high))
        if not out.any():
            break
        delta[out] = np.clip(delta[out], low[out], high[out])
        free &= ~out
        if not free.any():
            break
    return delta


def _not_worse(new: float, old: float) -> bool:
    return new <= old * (1.0 + ENERGY_RTOL)


def _checked_poses(
    skeleton, theta_init: np.ndarray, theta_prediction: np.ndarray, observations
) -> tuple[np.ndarray, np.ndarray]:
    """theta_init (copied) and theta_prediction as (D,) float64, checked, with at least one
    view."""
    theta = np.asarray(theta_init, dtype=np.float64).copy()
    prediction = np.asarray(theta_prediction, dtype=np.float64)
    for name, value in (("theta_init", theta), ("theta_prediction", prediction)):
        if value.shape != (skeleton.n_dof,):
            raise LocalOptimisationError(
                f"{name}: expected shape ({skeleton.n_dof},), got {value.shape}"
            )
    if not observations:
        raise LocalOptimisationError("observations: at least one view is needed")
    return theta, prediction


def _gauss_newton_delta(
    problem: _Problem,
    state: _State,
    inliers: np.ndarray,
    alpha: float,
    beta: float,
    prediction: np.ndarray,
) -> np.ndarray:
    """The Gauss-Newton step (D,) of eq. (4) at ``state``: contour and texture point-to-ray
    terms weighted by alpha, the prediction theta_hat (D,) weighted by beta."""
    points, bones, D, M, U, w = _objective_terms(problem, state, inliers, alpha)
    return gauss_newton_step(
        problem.skeleton,
        state.theta,
        points,
        bones,
        D,
        M,
        w,
        prediction,
        beta,
        problem.chain_mask,
        U,
    )


def _line_search(
    problem: _Problem,
    state: _State,
    delta: np.ndarray,
    inliers: np.ndarray,
    alpha: float,
    beta: float,
    current: float,
) -> _State | None:
    """Step delta (D,), halved up to MAX_STEP_HALVINGS times, until neither the objective
    (``current`` at ``state``) nor the contour energy (mm^2) gets worse. Returns the state
    reached, or None when no step did."""
    skeleton = problem.skeleton
    step = 1.0
    for _ in range(MAX_STEP_HALVINGS + 1):
        trial = _state(problem, compose_update(state.theta, step * delta, skeleton))
        value = _objective(problem, trial, inliers, alpha, beta)
        if _not_worse(value, current) and _not_worse(
            trial.contour_energy_mm2, state.contour_energy_mm2
        ):
            return trial
        step *= 0.5
    return None


def local_optimisation(
    template: BodyTemplate,
    theta_init: np.ndarray,
    observations: Sequence[ViewObservation],
    *,
    theta_prediction: np.ndarray,
    texture: TextureMatches | None,
    settings: TrackingSettings | None = None,
    surface: np.ndarray | None = None,
) -> LocalResult:
    """Optimise one person's pose against frame t+1 (module docstring; paper eq. (4)).

    template: the person's body model. theta_init: (D,) float64 starting pose (usually the
        previous frame's pose or the prediction). observations: one ViewObservation per camera
        of frame t+1 (silhouette contours of this person). theta_prediction: (D,) theta_hat of
        the regulariser (prediction.predict_pose). texture: SIFT matches t -> t+1 tied to
        vertices (correspondences.texture_correspondences), camera indices into
        ``observations``; None for none. settings: TrackingSettings (``.local`` and
        ``.skinning`` are used); defaults when None. surface: (V, 3) reference-pose vertices
        to skin instead of the template's (the refined surface carried between frames).
    Returns a LocalResult.
    """
    settings = TrackingSettings() if settings is None else settings
    skeleton = template.skeleton
    theta, prediction = _checked_poses(skeleton, theta_init, theta_prediction, observations)
    local = settings.local
    problem = _Problem(template, observations, prediction, texture, settings, surface)
    beta = local.beta
    state = _state(problem, theta)
    energies = [state.contour_energy_mm2]
    objectives: list[float] = []
    notes: list[str] = []
    accepted = 0
    for it in range(local.iterations):
        alpha = local.alpha_first if it == 0 else local.alpha_after
        gate = local.contour_search_px if it == 0 else local.texture_outlier_px
        inliers = problem.texture_inliers(state.vertices, gate)
        if len(state.contour) == 0 and not inliers.any():
            notes.append(f"iteration {it}: no correspondences")
            break
        current, new_state = _step(problem, state, inliers, alpha, beta, prediction)
        if new_state is None and it == 0 and local.retry_first_with_alpha_after:
            alpha = local.alpha_after
            notes.append(
                f"iteration 0: no step lowered the energy with alpha {local.alpha_first:g}, "
                f"retried with alpha {alpha:g}"
            )
            current, new_state = _step(problem, state, inliers, alpha, beta, prediction)
        objectives.append(current)
        if new_state is None:
            notes.append(f"iteration {it}: no step lowered the energy, stopped")
            break
        state = new_state
        energies.append(state.contour_energy_mm2)
        accepted += 1
    return _result(problem, state, energies, objectives, notes, accepted, settings)


def _step(
    problem: _Problem,
    state: _State,
    inliers: np.ndarray,
    alpha: float,
    beta: float,
    prediction: np.ndarray,
) -> tuple[float, _State | None]:
    """One Gauss-Newton iteration at ``state`` with texture weight ``alpha``: the objective
    there and the state the line search accepts (None when no step lowers the energy)."""
    current = _objective(problem, state, inliers, alpha, beta)
    delta = _gauss_newton_delta(problem, state, inliers, alpha, beta, prediction)
    return current, _line_search(problem, state, delta, inliers, alpha, beta, current)


def _result(
    problem: _Problem,
    state: _State,
    energies: list[float],
    objectives: list[float],
    notes: list[str],
    accepted: int,
    settings: TrackingSettings,
) -> LocalResult:
    """The LocalResult at the last accepted state: the final objective and correspondences
    (contour and texture inliers), and the contour correspondences of the misalignment test
    (eq. (5)) searched at ``misalignment_search_px``."""
    local = settings.local
    beta = local.beta
    final_inliers = problem.texture_inliers(state.vertices, local.texture_outlier_px)
    alpha = local.alpha_after if accepted else local.alpha_first
    objectives.append(_objective(problem, state, final_inliers, alpha, beta))
    corr = Correspondences.concatenate([state.contour, problem.texture.select(final_inliers)])
    detection = problem.contours(state.vertices, settings.global_.misalignment_search_px)
    return LocalResult(
        theta=state.theta,
        energies=energies,
        objectives=objectives,
        correspondences=corr,
        vertices=state.vertices,
        iterations=accepted,
        texture_inliers=int(final_inliers.sum()),
        notes=notes,
        detection=detection,
        detection_outline=problem.outline_of(state.vertices),
    )


__all__ = [
    "LocalOptimisationError",
    "LocalResult",
    "chain_dof_mask",
    "compose_update",
    "contour_directions",
    "gauss_newton_step",
    "local_optimisation",
    "point_jacobian",
    "point_to_ray_residuals",
    "prediction_difference",
    "project_residuals",
    "ray_jacobian",
]
