"""The persons of one frame from the learned landmarks of its views: where they stand, how tall.

1. Association of the views' persons by their torsos (``association.py``), left/right labels
   decided per member.
2. Re-acquisition of every group in the views it misses (``reacquisition.py``), and the
   33 landmarks triangulated again; a second round where the first added someone (the
   projection of three views frames a person better than that of two).
3. A group of two views is kept only when no other view contradicts it: in every other view
   where its hip centre projects into the image, at least :data:`MIN_SUPPORTED_TORSO` of its
   projected torso landmarks fall on some person's learned mask (> 0.5; a person hidden behind
   another falls on the other's). Two views' torsos can agree by chance (a performer in one
   view, a bystander in the other); the third view then shows floor.
4. Per person: the ground position is the hip centre's (x, y) (the pelvis, where the
   template is placed), the stature :func:`stature`.

Stature from one frame (:func:`stature`): the path from the eyes down to the ankles through
the hip, from segment lengths that a lunge, bent knees or a lateral bend change little: the
longer of the two eye-to-hip distances (left eye to left hip, right to right; a sideways bend
shortens one side) plus the shorter leg (hip to knee to ankle; triangulation noise lengthens
segments, never shortens them), times :data:`STATURE_PER_PATH`. The path leaves out the head
above the eyes and the foot below the ankles: with Drillis and Contini's proportions (eye level
0.936 H, ankle 0.039 H; Winter, *Biomechanics and Motor Control of Human Movement*, Fig. 4.1)
the factor would be 1 / 0.897 = 1.115; fitted on Pose2Sim's two performers in frame 0
(1.72 m, 1.40 m) it is 1.151 and 1.149, since BlazePose's eye and hip landmarks do not sit on
those anatomical points. Measured on other frames in docs/notes/learned.md.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.initialisation.association import TORSO, Association, Group
from worker.vision.initialisation.reacquisition import is_reacquired, reacquire
from worker.vision.learned import FrameEvidence, LearnedEvidence, PersonEvidence

#: Stature over the eye-hip-ankle path (module docstring), dimensionless.
STATURE_PER_PATH = 1.15
#: A two-view group needs at least this many of its 4 projected torso landmarks on a person's
#: mask in every other view that sees its hip centre.
MIN_SUPPORTED_TORSO = 2
MASK_THRESHOLD = 0.5
#: Rounds of re-acquisition at most (module docstring).
REACQUISITION_ROUNDS = 2


@dataclass
class LandmarkPerson:
    """One person of a frame from his triangulated landmarks.

    centre_xy: (2,) float64, hip centre on the floor, metres. height_m: stature, metres.
    landmarks: (33, 3) float64, world metres (NaN: not triangulated). errors: (V, 33) px,
    reprojection errors in the V cameras (NaN where unused). views: the cameras of his group.
    reacquired: the cameras where the landmark model found him again from the projection.
    flipped: the cameras whose left/right labels were swapped (``association.FLIP``), and
    limbs: camera -> the limb pairs (``association.LIMBS``) swapped once more there.
    evidence: camera -> his evidence in that view (landmarks and mask as the model gave them).
    """

    centre_xy: np.ndarray
    height_m: float
    landmarks: np.ndarray
    errors: np.ndarray
    views: tuple[str, ...]
    reacquired: tuple[str, ...] = ()
    flipped: tuple[str, ...] = ()
    limbs: dict[str, frozenset[str]] = field(default_factory=dict)
    evidence: dict[str, PersonEvidence] = field(default_factory=dict, repr=False)


def stature(points: np.ndarray) -> float:
    """Stature, metres, from 33 triangulated landmarks (33, 3) m (module docstring); NaN when
    a needed landmark is missing."""

    def length(a: int, b: int) -> float:
        return float(np.linalg.norm(points[a] - points[b]))

    trunks = np.array([length(2, 23), length(5, 24)])  # eye to hip, left and right
    legs = np.array([length(23, 25) + length(25, 27), length(24, 26) + length(26, 28)])
    trunks, legs = trunks[np.isfinite(trunks)], legs[np.isfinite(legs)]
    if not len(trunks) or not len(legs):
        return float("nan")
    return STATURE_PER_PATH * float(trunks.max() + legs.min())


def _supported(association: Association, group: Group, masks: Sequence[np.ndarray | None]) -> bool:
    """Step 3 of the module docstring for a group (any number of views)."""
    torso = group.points[list(TORSO)]
    if not np.all(np.isfinite(torso)):
        return False
    for view, camera in enumerate(association.cameras):
        if view in group.views:
            continue
        uv, depth = camera.project_with_depth(np.vstack([torso[2:].mean(0, keepdims=True), torso]))
        hx, hy = uv[0]
        if depth[0] <= 0 or not (0 <= hx < camera.width and 0 <= hy < camera.height):
            continue
        mask = masks[view]
        if mask is None:
            return False
        px = np.round(uv[1:]).astype(int)
        inside = (px[:, 0] >= 0) & (px[:, 0] < camera.width) & (px[:, 1] >= 0)
        inside &= px[:, 1] < camera.height
        on = mask[px[inside, 1], px[inside, 0]] > MASK_THRESHOLD
        if np.count_nonzero(on) < MIN_SUPPORTED_TORSO:
            return False
    return True


def _union(persons: Mapping[Hashable, PersonEvidence]) -> np.ndarray | None:
    out = None
    for person in persons.values():
        out = person.mask.copy() if out is None else np.maximum(out, person.mask)
    return out


def landmark_persons(
    cameras: Sequence[Camera],
    images: Mapping[str, np.ndarray],
    evidence: FrameEvidence,
    stage: LearnedEvidence,
    min_presence: float = 0.5,
) -> list[LandmarkPerson]:
    """The persons of a frame (module docstring), most views first.

    cameras: the calibrated views. images: camera name -> RGB uint8 (H, W, 3), the images
    ``evidence`` was computed on (by ``stage``, key ``evidence.frame``). Persons of pose
    presence below ``min_presence`` are left out.
    """
    names = [c.name for c in cameras]
    association = Association(cameras, [evidence.found(cam, min_presence) for cam in names])
    groups = association.associate()
    for _ in range(REACQUISITION_ROUNDS):
        before = [g.members for g in groups]
        groups, _ = reacquire(association, groups, stage, evidence.frame, images)
        if [g.members for g in groups] == before:
            break
    masks = [_union(association.persons[v]) for v in range(len(names))]
    persons = []
    for group in groups:
        if len(group.views) < 3 and not _supported(association, group, masks):
            continue
        points = group.points
        hips = points[[23, 24]].mean(0)
        height = stature(points)
        if not np.all(np.isfinite(hips)) or not np.isfinite(height):
            continue
        persons.append(
            LandmarkPerson(
                centre_xy=hips[:2].copy(),
                height_m=height,
                landmarks=points,
                errors=np.where(group.landmarks.used, group.landmarks.errors, np.nan),
                views=tuple(names[v] for v in group.views),
                reacquired=tuple(names[m.view] for m in group.members if is_reacquired(m.key)),
                flipped=tuple(names[m.view] for m in group.members if m.flipped),
                limbs={names[m.view]: m.limbs for m in group.members if m.limbs},
                evidence={names[m.view]: association.evidence(m) for m in group.members},
            )
        )
    return persons
