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
root joint counts as having the six DoF of the global twist. A rig gives the elbow, knee, wrist
and ankle 3-DoF ball joints where the body has 1 or 2 axes; with
``settings.global_.label_through_body_hinges`` (default; not the paper profile) the walk counts
them with the body's DoF (``labelling_dof``), so that a rig's lost hand labels its arm as the
built-in human's does.

Coverage test (an addition to the paper, off by default: ``settings.global_.
coverage_threshold_mm2``, None; it ran the global optimisation more often without lowering the
errors, docs/notes/tracking.md). Eq. (5) pairs every model outline vertex with its closest
image contour point, so it only sees model parts that lie off the silhouette; a limb that swings
across the person's own body or onto another person keeps E_m small. The reverse pairing
catches it: every image contour pixel (those next to another person's pixels
excluded: there the visible contour is the occluder's edge, not this person's) is matched to
its closest compatible projected outline vertex, and

    C_m = 1/Z' sum_{i: m_i = m} |X_i(Theta) x D_i - M_i|^2

over the pixels matched to vertices of limb m, the same point-to-ray distance as eq. (5). A
limb with C_m above the threshold is misaligned as well.

Joints the rig settings froze (``worker.vision.tracking.rig_dof``) are no limbs of their own
here: their vertices count for the nearest ancestor that kept its DoF (``limb_bones``).

With several persons, outline vertices within ``local.occlusion_margin_px`` of another
person's pixels have no correspondence (``contour_correspondences``; docs/notes/profiles.md).

The projection P of eq. (6) keeps the DoF of the labelled joints (the global twist's six for
the root) and fixes all others; when more than ``whole_space_fraction`` (50 %) of the joints
are labelled, the whole space is searched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from worker.vision.body.rig_joints import body_dof
from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.tracking.correspondences import (
    CONTOUR,
    Correspondences,
    contour_normals,
    contour_point_near,
    match_contour,
    projected_normals,
    vertex_normals,
)
from worker.vision.tracking.local_optimisation import MM_PER_M, point_to_ray_residuals
from worker.vision.tracking.observations import ViewObservation
from worker.vision.tracking.rig_dof import limb_bones
from worker.vision.tracking.settings import GlobalOptimisationSettings

#: A joint with fewer DoF than this passes the label on to its parent limb (paper: "less than
#: three degrees of freedom").
FULL_JOINT_DOF = 3

#: Image contour pixels within this distance of another person's pixels are left out of the
#: coverage test (the occluder's edge), pixels.
COVERAGE_OCCLUSION_MARGIN_PX = 3
#: Image contour pixels per view in the coverage test at most (evenly spread), for speed.
COVERAGE_MAX_PIXELS_PER_VIEW = 600
#: Margin of the box the coverage test filters, around the image contour, pixels.
COVERAGE_CROP_PX = 8


class MisalignmentError(ValueError):
    """Inconsistent inputs to the misalignment test."""


@dataclass(eq=False)
class Misalignment:
    """Outcome of the misalignment test of one person in one frame.

    energies_mm2: (J,) float64, E_m of eq. (5) per limb (joint index), mm^2; NaN where the
        limb has no contour correspondence.
    counts: (J,) int64, Z of eq. (5) per limb.
    misaligned: (J,) bool, E_m > E_bar (or C_m above the coverage threshold, or flagged by
        the learned landmarks' keypoint test).
    labelled: (J,) bool, misaligned limbs plus the parents reached through joints with < 3 DoF.
    dof: (h,) int64, indices into Theta kept by the projection P (sorted); all D when
        ``whole_space``; empty when nothing is labelled.
    whole_space: True when more than ``whole_space_fraction`` of the joints are labelled.
    coverage_mm2: (J,) float64, C_m of the coverage test (module docstring), mm^2, NaN where
        no image contour pixel was matched to the limb; None when the test is off.
    """

    energies_mm2: np.ndarray
    counts: np.ndarray
    misaligned: np.ndarray
    labelled: np.ndarray
    dof: np.ndarray
    whole_space: bool
    coverage_mm2: np.ndarray | None = None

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


def coverage_energies(
    skeleton_joints: int,
    vertices: np.ndarray,
    faces: np.ndarray,
    bones: np.ndarray,
    outline: Sequence[np.ndarray],
    observations: Sequence[ViewObservation],
    search_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """C_m of the coverage test (module docstring) per limb.

    vertices: (V, 3) float64, metres, the posed surface. faces: (F, 3) int64. bones: (V,)
    int64 m_i. outline: per view the (K_c,) model outline vertex indices (``outline_vertices``).
    search_px: largest pixel distance of a match. Returns (energies (J,) float64 mm^2, NaN
    where no pixel was matched to the limb; counts (J,) int64).
    """
    normals3d = vertex_normals(vertices, faces)
    sums = np.zeros(skeleton_joints)
    counts = np.zeros(skeleton_joints, dtype=np.int64)
    margin = cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * COVERAGE_OCCLUSION_MARGIN_PX + 1,) * 2
    )
    for obs, idx in zip(observations, outline, strict=True):
        if idx.size == 0 or len(obs.contour) == 0:
            continue
        contour = obs.contour
        # the contour's box (with room for the blur and the margin): the full-image filters
        # would cost several times the rest
        h, w = obs.silhouette.shape
        x0, y0 = np.maximum(contour.min(axis=0).astype(np.int64) - COVERAGE_CROP_PX, 0)
        x1, y1 = np.minimum(contour.max(axis=0).astype(np.int64) + COVERAGE_CROP_PX + 1, (w, h))
        crop = (slice(y0, y1), slice(x0, x1))
        if obs.occluded is not None and obs.occluded[crop].any():
            near = cv2.dilate(obs.occluded[crop].astype(np.uint8), margin).astype(bool)
            ix = (contour - (x0, y0)).astype(np.int64)
            contour = contour[~near[ix[:, 1], ix[:, 0]]]
        if len(contour) == 0:
            continue
        if len(contour) > COVERAGE_MAX_PIXELS_PER_VIEW:
            pick = np.linspace(0, len(contour) - 1, COVERAGE_MAX_PIXELS_PER_VIEW)
            contour = contour[pick.round().astype(np.int64)]
        camera = obs.camera
        pixels = camera.project(vertices[idx])
        normals = projected_normals(camera, vertices[idx], normals3d[idx])
        outward = contour_normals(obs.silhouette[crop], contour - (x0, y0))
        nearest = match_contour(contour, outward, cKDTree(pixels), normals, search_px)
        hit = nearest >= 0
        if not hit.any():
            continue
        # as for eq. (5)'s correspondences (the outline vertices are sparser than the contour
        # pixels, so the along-contour gap is not an error)
        point = contour_point_near(contour[hit], outward[hit], pixels[nearest[hit]])
        D, M = camera.plucker(point, strict=False)
        vertex = idx[nearest[hit]]
        e = point_to_ray_residuals(vertices[vertex], D, M)
        limb = np.asarray(bones, dtype=np.int64)[vertex]
        sums += np.bincount(limb, weights=np.einsum("nd,nd->n", e, e), minlength=skeleton_joints)
        counts += np.bincount(limb, minlength=skeleton_joints)
    with np.errstate(invalid="ignore", divide="ignore"):
        energies = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan) * MM_PER_M**2
    return energies, counts


def labelling_dof(skeleton: Skeleton, body: bool = False) -> np.ndarray:
    """The DoF count per joint that the labelling walk of Fig. 3 tests against three.

    body False: each joint's own DoF (the paper). body True: a rig joint that the body moves
    with fewer axes (worker.vision.body.rig_joints.BODY_DOF: elbow, knee, wrist, ankle) counts
    with those, although the rig gives it a 3-DoF ball joint: a rig's misaligned hand then
    labels its forearm and upper arm as the built-in human's does (its wrist and elbow have 2
    and 1 DoF), since the hand's own rotation cannot move the wrist back. Joints with no DoF
    of their own (frozen) count as 0 either way. Returns (J,) int64.
    """
    own = np.array([j.n_dof for j in skeleton.joints], dtype=np.int64)
    if not body:
        return own
    anatomical = [body_dof(j.name) for j in skeleton.joints]
    return np.array(
        [n if a is None else min(n, a) for n, a in zip(own, anatomical, strict=True)],
        dtype=np.int64,
    )


def label_limbs(
    skeleton: Skeleton, misaligned: np.ndarray, dof: np.ndarray | None = None
) -> np.ndarray:
    """Misaligned limbs plus the parents reached through joints with < 3 DoF (module
    docstring). misaligned: (J,) bool. dof: (J,) int64, the DoF per joint the walk tests
    (``labelling_dof``); None: each joint's own. Returns (J,) bool."""
    misaligned = np.asarray(misaligned, dtype=bool)
    if misaligned.shape != (skeleton.n_joints,):
        raise MisalignmentError(
            f"misaligned: expected shape ({skeleton.n_joints},), got {misaligned.shape}"
        )
    dof = labelling_dof(skeleton) if dof is None else np.asarray(dof, dtype=np.int64)
    labelled = misaligned.copy()
    for m in np.flatnonzero(misaligned):
        j = int(m)
        while j > 0 and dof[j] < FULL_JOINT_DOF:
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
    outline: Sequence[np.ndarray] | None = None,
    keypoint_misaligned: np.ndarray | None = None,
    contour_test: bool = True,
) -> Misalignment:
    """The misalignment test of Algorithm 1 after the local optimisation.

    template: the person's model (its skeleton and dominant bones). vertices: (V, 3) float64,
    metres, the surface posed at the local optimum (LocalResult.vertices). correspondences: the
    contour correspondences at that pose (LocalResult.correspondences; texture rows are
    ignored). observations: the views, in the order of the correspondences' camera indices.
    settings: ``TrackingSettings.global_`` (threshold and whole-space fraction); defaults when
    None. outline: per view the model outline vertices at that pose (LocalResult.
    detection_outline), for the coverage test; None skips it. keypoint_misaligned: (J,) bool,
    limbs the learned landmarks flag (``keypoint_energy.KeypointEnergy.misaligned_joints``),
    misaligned too; None: none. contour_test: False leaves eq. (5)'s threshold and the coverage
    test out (the energies are still computed), so only ``keypoint_misaligned`` labels.
    Returns a Misalignment.
    """
    settings = GlobalOptimisationSettings() if settings is None else settings
    skeleton = template.skeleton
    bones = limb_bones(template)
    energies, counts = limb_energies(
        skeleton.n_joints, vertices, bones, correspondences, observations
    )
    misaligned = np.nan_to_num(energies, nan=0.0) > settings.misalignment_threshold_mm2
    if not contour_test:
        misaligned[:] = False
    coverage = None
    if contour_test and outline is not None and settings.coverage_threshold_mm2 is not None:
        coverage, _ = coverage_energies(
            skeleton.n_joints,
            np.asarray(vertices, dtype=np.float64),
            template.faces,
            bones,
            outline,
            observations,
            settings.misalignment_search_px,
        )
        misaligned |= np.nan_to_num(coverage, nan=0.0) > settings.coverage_threshold_mm2
    if keypoint_misaligned is not None:
        misaligned |= np.asarray(keypoint_misaligned, dtype=bool)
    labelled = label_limbs(
        skeleton, misaligned, labelling_dof(skeleton, settings.label_through_body_hinges)
    )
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
        coverage_mm2=coverage,
    )
