"""Misalignment detection after the local optimisation (paper Sec. 4.1.2, eq. (5), Fig. 3).

Per limb m (the bone of joint m of the skeleton), over the contour correspondences i whose
vertex has m_i = m (dominant bone, as in eq. (3)):

    E_m(Theta) = 1/Z sum_{i: m_i = m} |X_i(Theta) x D_i - M_i|^2,   Z = |{i: m_i = m}|,

the mean squared point-to-ray distance, here in mm^2. The correspondences are those of the
paper, the closest (orientation-compatible) image contour point of every model outline vertex
at the local optimum (LocalResult.detection), searched within
``settings.global_.misalignment_search_px`` (1000 px, the whole image) rather than the local
optimisation's ``contour_search_px`` (40 px): with the narrow radius a limb that the local
optimisation lost keeps only its few vertices that still lie near some contour, and its E_m
stays small exactly when it should be large. A limb with E_m above E_bar
(``settings.global_.misalignment_threshold_mm2``, 400 mm^2 = 20 mm RMSE) is misaligned. The
kinematic chain is then walked towards the root: when the joint of a labelled limb has fewer
than three DoF (elbow, knee, wrist, ...), its parent limb is labelled too, and so on from the
parent (a wrong shank may come from a thigh rotated about its own axis; Fig. 3 (c, d)). The
root joint counts as having the six DoF of the global twist.

The projection P of eq. (6) keeps the DoF of the labelled joints (the global twist's six for
the root) and fixes all others; when more than ``whole_space_fraction`` (50 %) of the joints
are labelled, the whole space is searched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.body.skeleton import ROOT_DOF, Skeleton
from worker.body.template import BodyTemplate
from worker.tracking.correspondences import CONTOUR, Correspondences
from worker.tracking.local_optimisation import MM_PER_M, point_to_ray_residuals
from worker.tracking.observations import ViewObservation
from worker.tracking.settings import GlobalOptimisationSettings

#: A joint with fewer DoF than this passes the label on to its parent limb (paper: "less than
#: three degrees of freedom").
FULL_JOINT_DOF = 3


class MisalignmentError(ValueError):
    """Inconsistent inputs to the misalignment test."""


@dataclass(eq=False)
class Misalignment:
    """Outcome of the misalignment test of one person in one frame.

    energies_mm2: (J,) float64, E_m of eq. (5) per limb (joint index), mm^2; NaN where the
        limb has no contour correspondence.
    counts: (J,) int64, Z of eq. (5) per limb.
    misaligned: (J,) bool, E_m > E_bar.
    labelled: (J,) bool, misaligned limbs plus the parents reached through joints with < 3 DoF.
    dof: (h,) int64, indices into Theta kept by the projection P (sorted); all D when
        ``whole_space``; empty when nothing is labelled.
    whole_space: True when more than ``whole_space_fraction`` of the joints are labelled.
    """

    energies_mm2: np.ndarray
    counts: np.ndarray
    misaligned: np.ndarray
    labelled: np.ndarray
    dof: np.ndarray
    whole_space: bool

    @property
    def any(self) -> bool:
        """True when some limb is misaligned (Algorithm 1 then runs the global optimisation)."""
        return bool(self.misaligned.any())

    def labelled_joints(self, skeleton: Skeleton) -> list[str]:
        """Names of the labelled joints."""
        return [skeleton.names[j] for j in np.flatnonzero(self.labelled)]


def limb_energies(
    skeleton_joints: int,
    vertices: np.ndarray,
    bones: np.ndarray,
    correspondences: Correspondences,
    observations: Sequence[ViewObservation],
) -> tuple[np.ndarray, np.ndarray]:
    """E_m of eq. (5) per limb.

    skeleton_joints: J. vertices: (V, 3) float64, metres, the posed surface (DQS at Theta; the
    rigid T_{m_i}(Theta) V_i of eq. (5) at the linearisation point). bones: (V,) int64 m_i.
    correspondences: only the rows of kind CONTOUR are used; camera indices into
    ``observations``. Returns (energies (J,) float64 mm^2, NaN where Z = 0; counts (J,) int64).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MisalignmentError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    if np.shape(bones) != (len(vertices),):
        raise MisalignmentError(f"bones: expected shape ({len(vertices)},), got {np.shape(bones)}")
    contour = correspondences.select(correspondences.kind == CONTOUR)
    if len(contour) and (contour.camera.max() >= len(observations) or contour.camera.min() < 0):
        raise MisalignmentError(
            f"correspondences: camera index out of range 0..{len(observations) - 1}"
        )
    D = np.zeros((len(contour), 3))
    M = np.zeros((len(contour), 3))
    for c in np.unique(contour.camera):
        rows = contour.camera == c
        D[rows], M[rows] = observations[c].camera.plucker(contour.pixel[rows], strict=False)
    e = point_to_ray_residuals(vertices[contour.vertex], D, M)
    sq = np.einsum("nd,nd->n", e, e) * MM_PER_M**2
    limb = np.asarray(bones, dtype=np.int64)[contour.vertex]
    counts = np.bincount(limb, minlength=skeleton_joints).astype(np.int64)
    sums = np.bincount(limb, weights=sq, minlength=skeleton_joints)
    with np.errstate(invalid="ignore", divide="ignore"):
        energies = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return energies, counts


def label_limbs(skeleton: Skeleton, misaligned: np.ndarray) -> np.ndarray:
    """Misaligned limbs plus the parents reached through joints with < 3 DoF (module
    docstring). misaligned: (J,) bool. Returns (J,) bool."""
    misaligned = np.asarray(misaligned, dtype=bool)
    if misaligned.shape != (skeleton.n_joints,):
        raise MisalignmentError(
            f"misaligned: expected shape ({skeleton.n_joints},), got {misaligned.shape}"
        )
    labelled = misaligned.copy()
    for m in np.flatnonzero(misaligned):
        j = int(m)
        while j > 0 and skeleton.joints[j].n_dof < FULL_JOINT_DOF:
            j = int(skeleton.parents[j])
            labelled[j] = True
    return labelled


def projection_dof(skeleton: Skeleton, labelled: np.ndarray) -> np.ndarray:
    """Indices into Theta of the labelled joints' DoF (the root's six for joint 0): the
    sub-space kept by P in eq. (6). labelled: (J,) bool. Returns (h,) int64, sorted."""
    dof: list[int] = []
    for j in np.flatnonzero(labelled):
        if j == 0:
            dof.extend(range(ROOT_DOF))
        s = skeleton.dof_slices[j]
        dof.extend(range(s.start, s.stop))
    return np.array(sorted(set(dof)), dtype=np.int64)


def detect_misalignment(
    template: BodyTemplate,
    vertices: np.ndarray,
    correspondences: Correspondences,
    observations: Sequence[ViewObservation],
    settings: GlobalOptimisationSettings | None = None,
) -> Misalignment:
    """The misalignment test of Algorithm 1 after the local optimisation.

    template: the person's model (its skeleton and dominant bones). vertices: (V, 3) float64,
    metres, the surface posed at the local optimum (LocalResult.vertices). correspondences: the
    contour correspondences at that pose (LocalResult.correspondences; texture rows are
    ignored). observations: the views, in the order of the correspondences' camera indices.
    settings: ``TrackingSettings.global_`` (threshold and whole-space fraction); defaults when
    None. Returns a Misalignment.
    """
    settings = GlobalOptimisationSettings() if settings is None else settings
    skeleton = template.skeleton
    energies, counts = limb_energies(
        skeleton.n_joints, vertices, template.dominant_bone, correspondences, observations
    )
    misaligned = np.nan_to_num(energies, nan=0.0) > settings.misalignment_threshold_mm2
    labelled = label_limbs(skeleton, misaligned)
    whole = bool(labelled.mean() > settings.whole_space_fraction)
    if whole:
        dof = np.arange(skeleton.n_dof, dtype=np.int64)
    else:
        dof = projection_dof(skeleton, labelled)
    return Misalignment(
        energies_mm2=energies,
        counts=counts,
        misaligned=misaligned,
        labelled=labelled,
        dof=dof,
        whole_space=whole,
    )
