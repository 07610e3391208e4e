"""How far the tracked joints project from the learned 2D landmarks: px per person and view.

For each view, the tracked persons' limb joints (``learned.joint_map``: shoulders, elbows,
wrists, hips, knees, ankles) are projected with the camera (distortion included) and compared
with the BlazePose landmarks of the persons the learned stage found there. Tracked persons and
found persons are paired one-to-one by the Hungarian method on that cost (scipy's
``linear_sum_assignment``), since the stage's person keys are its own. A person's error in a
view is the median, over his landmarks with visibility at least ``min_visibility``, of the
image distance between landmark and projected joint, px.

What it measures is agreement with an independent 2D model, not ground truth: BlazePose's hip
landmark lies a few cm off the hip joint centre, so a perfect track still shows an error of a
few px at the hips.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from worker.vision.cameras import Camera
from worker.vision.learned import FrameEvidence, PersonEvidence

#: A pairing whose median distance exceeds this fraction of the image diagonal is no pairing
#: (the stage found someone else, e.g. a bystander, and missed the tracked person).
MAX_PAIR_FRACTION = 0.25


def _median_distance(
    projected: np.ndarray, joint_of: Mapping[int, int], found: PersonEvidence, min_visibility: float
) -> float:
    """Median px distance over the visible mapped landmarks; inf when none is visible."""
    landmarks = [k for k in joint_of if found.visibility[k] >= min_visibility]
    if not landmarks:
        return float("inf")
    joints = [joint_of[k] for k in landmarks]
    return float(np.median(np.linalg.norm(projected[joints] - found.landmarks[landmarks], axis=1)))


def keypoint_errors(
    cameras: Sequence[Camera],
    joints: Mapping[str, np.ndarray],
    joint_maps: Mapping[str, Mapping[int, int]],
    evidence: FrameEvidence,
    *,
    min_visibility: float = 0.5,
    min_presence: float = 0.5,
) -> dict[str, dict[str, float]]:
    """Person id -> camera name -> median landmark reprojection error, px (module docstring).

    joints: person id -> (J, 3) world joint positions, m. joint_maps: person id -> landmark
    index -> joint index (``learned.joint_map.landmark_joints``). A view where the person was
    not paired with anyone the stage found has no entry.
    """
    out: dict[str, dict[str, float]] = {pid: {} for pid in joints}
    pids = [pid for pid in joints if joint_maps.get(pid)]
    for cam in cameras:
        found = list(evidence.found(cam.name, min_presence).values())
        if not found or not pids:
            continue
        projected = {pid: cam.project(np.asarray(joints[pid], dtype=np.float64)) for pid in pids}
        cost = np.array(
            [
                [_median_distance(projected[p], joint_maps[p], f, min_visibility) for f in found]
                for p in pids
            ]
        )
        limit = MAX_PAIR_FRACTION * float(np.hypot(*cam.size))
        finite = np.where(np.isfinite(cost), cost, 1e12)
        rows, cols = linear_sum_assignment(finite)
        for r, c in zip(rows, cols, strict=True):
            if cost[r, c] <= limit:
                out[pids[r]][cam.name] = float(cost[r, c])
    return out
