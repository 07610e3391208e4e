"""Canonical poses that seed the first-frame search (``first_pose.py``).

A small set of everyday poses of the human skeleton (``worker.vision.body.human_skeleton``: x = the
person's right, y = forward, z = up; reference pose = A-pose, arms 45 degrees below the
horizontal), each to be turned to every heading and placed at the person's ground position by
``worker.vision.initialisation.first_pose``. Angles are degrees of the skeleton's DoF (``dof_names``:
``<joint>.<axis index>``), relative to the reference pose; unnamed DoF stay at 0. Signs follow
the joint-limit data of human_skeleton: ``shoulder_l.1`` < 0 lowers the left arm (> 0 raises
it), ``shoulder_r.1`` the other way round; ``shoulder_*.0`` > 0 swings the arm forward;
``hip_*.0`` > 0 flexes the hip (thigh forward); knee and elbow flexion are >= 0.
"""

from __future__ import annotations

import numpy as np

from worker.vision.body.skeleton import Skeleton

_ARMS_DOWN = {"shoulder_l.1": -33.0, "shoulder_r.1": 33.0, "elbow_l.0": 20.0, "elbow_r.0": 20.0}
_KNEES_SOFT = {
    "hip_l.0": 10.0,
    "hip_r.0": 10.0,
    "knee_l.0": 20.0,
    "knee_r.0": 20.0,
    "ankle_l.0": 10.0,
    "ankle_r.0": 10.0,
}

CANONICAL_POSES_DEG: dict[str, dict[str, float]] = {
    "a_pose": {},
    "standing": _ARMS_DOWN | _KNEES_SOFT,
    "t_pose": {"shoulder_l.1": 45.0, "shoulder_r.1": -45.0} | _KNEES_SOFT,
    "step_left": _ARMS_DOWN
    | {
        "hip_l.0": 25.0,
        "knee_l.0": 50.0,
        "ankle_l.0": 25.0,
        "hip_r.0": 0.0,
        "knee_r.0": 20.0,
        "ankle_r.0": 10.0,
    },
    "step_right": _ARMS_DOWN
    | {
        "hip_r.0": 25.0,
        "knee_r.0": 50.0,
        "ankle_r.0": 25.0,
        "hip_l.0": 0.0,
        "knee_l.0": 20.0,
        "ankle_l.0": 10.0,
    },
    "arms_forward": {
        "shoulder_l.0": 50.0,
        "shoulder_r.0": 50.0,
        "shoulder_l.1": -20.0,
        "shoulder_r.1": 20.0,
        "elbow_l.0": 60.0,
        "elbow_r.0": 60.0,
    }
    | _KNEES_SOFT,
}
"""Name -> {DoF name: angle, degrees}: the seeds of the first-frame search."""


class CanonicalPoseError(ValueError):
    """A canonical pose names a DoF the skeleton does not have."""


def canonical_joint_angles(
    skeleton: Skeleton, names: tuple[str, ...] | None = None
) -> tuple[list[str], np.ndarray]:
    """Joint parts of the canonical poses for ``skeleton``.

    names: which poses (default: all of CANONICAL_POSES_DEG, in its order).
    Returns (pose names, (P, D) float64 Theta with the root twist zero and the joint angles in
    radians, clamped to the skeleton's joint limits).
    Raises CanonicalPoseError when a pose names a DoF that ``skeleton`` lacks.
    """
    names = tuple(CANONICAL_POSES_DEG) if names is None else tuple(names)
    index = {n: i for i, n in enumerate(skeleton.dof_names)}
    out = np.zeros((len(names), skeleton.n_dof))
    for p, name in enumerate(names):
        for dof, deg in CANONICAL_POSES_DEG[name].items():
            if dof not in index:
                raise CanonicalPoseError(
                    f"canonical pose {name!r}: DoF {dof!r} not in the skeleton "
                    f"(it has {skeleton.dof_names[6:9]}...)"
                )
            out[p, index[dof]] = np.deg2rad(deg)
    return list(names), skeleton.clamp(out)
