"""Re-acquisition: a person found in some views, looked for with the landmark model in the others.

A group's triangulated landmarks (``association.Group``) are projected into a view where it
has no member; where the projected hip centre lies in the image, in front of the camera, the
box of the projected landmarks grown by :data:`BOX_GROWTH` per side gives an upright ROI
(``Roi.from_box``, the side 1.25 x the box's longer side, as MediaPipe's alignment box), and
the landmark model runs there (``LearnedEvidence.frame`` with ROIs: no detector). The new
evidence joins the group when its pose presence is at least ``min_presence``
(:data:`MIN_PRESENCE`, lower than the detector's 0.5: the geometry is the test here) and the
group's torso cost with it, under the better of its two labelings, stays within
``association.MAX_TORSO_COST``; a person who is hidden, or a ROI that holds someone else, is
left out by that test. On Pose2Sim frame 50 the man, arms up, has a pose presence of 0.26 in
cam01 and his torso fits the other two views (docs/notes/learned.md).
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence

import numpy as np

from worker.vision.initialisation.association import MAX_TORSO_COST, Association, Group, Member
from worker.vision.learned import LearnedEvidence, PersonEvidence, Roi

#: The projected landmarks' box grows by this fraction of its size on every side.
BOX_GROWTH = 0.10
#: Least pose presence of a re-acquired person.
MIN_PRESENCE = 0.2
#: Key prefix of re-acquired persons in a view (the detector's are 0, 1, ...).
REACQUIRED = "reacquired"


def projected_roi(association: Association, group: Group, view: int) -> Roi | None:
    """The upright ROI of ``group`` in camera ``view`` (module docstring), or None where its
    hip centre falls outside the image or behind the camera."""
    camera = association.cameras[view]
    points = group.points[np.all(np.isfinite(group.points), axis=1)]
    hips = group.points[[23, 24]].mean(0)
    if len(points) < 4 or not np.all(np.isfinite(hips)):
        return None
    uv, depth = camera.project_with_depth(np.vstack([hips, points]))
    if np.any(depth <= 0):
        return None
    (hx, hy), uv = uv[0], uv[1:]
    if not (0 <= hx < camera.width and 0 <= hy < camera.height):
        return None
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    grow = BOX_GROWTH * (hi - lo)
    return Roi.from_box((*(lo - grow), *(hi + grow)))


def is_reacquired(key: Hashable) -> bool:
    """Whether a person key is one :func:`reacquire` gave."""
    return isinstance(key, tuple) and len(key) == 2 and key[0] == REACQUIRED


def reacquire(
    association: Association,
    groups: Sequence[Group],
    stage: LearnedEvidence,
    frame: Hashable,
    images: Mapping[str, np.ndarray],
    min_presence: float = MIN_PRESENCE,
) -> tuple[list[Group], dict[tuple[int, Hashable], PersonEvidence]]:
    """Every group looked for in the views it misses (module docstring).

    association: the views' cameras and persons (the re-acquired are added to it). images:
    camera name -> RGB uint8 (H, W, 3) of the association's cameras. frame: the stage's key
    for these images. The persons accepted are added to ``association`` under the key
    ``(REACQUIRED, group index)``. Returns the groups (re-triangulated where they gained a member) and the
    evidence found, (view, key) -> evidence, accepted or not.
    """
    names = [c.name for c in association.cameras]
    rois: dict[str, dict[Hashable, Roi]] = {}
    for g, group in enumerate(groups):
        for view in set(range(len(names))) - set(group.views):
            roi = projected_roi(association, group, view)
            if roi is not None:
                rois.setdefault(names[view], {})[(REACQUIRED, g)] = roi
    if not rois:
        return list(groups), {}
    evidence = stage.frame(frame, {cam: images[cam] for cam in rois}, rois)
    found: dict[tuple[int, Hashable], PersonEvidence] = {}
    out = []
    for g, group in enumerate(groups):
        members = group.members
        for cam, by_key in evidence.persons.items():
            person = by_key.get((REACQUIRED, g))
            if person is None:
                continue
            view = names.index(cam)
            found[(view, (REACQUIRED, g))] = person
            if person.score < min_presence:
                continue
            association.add(view, (REACQUIRED, g), person)
            trials = [(*members, Member(view, (REACQUIRED, g), f)) for f in (False, True)]
            costs = [association.cost(t) for t in trials]
            best = int(np.argmin(costs))
            if costs[best] <= MAX_TORSO_COST:
                members = trials[best]
            else:
                association.remove(view, (REACQUIRED, g))
        out.append(group if members == group.members else association.group(members))
    return out, found
