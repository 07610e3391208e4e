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
from worker.vision.learned.landmarks import swapped_sides

#: A pairing whose median distance exceeds this fraction of the image diagonal is no pairing
#: (the stage found someone else, e.g. a bystander, and missed the tracked person).
MAX_PAIR_FRACTION = 0.25


def _median_distance(
    projected: np.ndarray,
    joint_of: Mapping[int, int],
    landmarks: np.ndarray,
    visibility: np.ndarray,
    min_visibility: float,
) -> float:
    """Median px distance over the visible mapped landmarks; inf when none is visible."""
    visible = [k for k in joint_of if visibility[k] >= min_visibility]
    if not visible:
        return float("inf")
    joints = [joint_of[k] for k in visible]
    return float(np.median(np.linalg.norm(projected[joints] - landmarks[visible], axis=1)))


def _pairs(
    cameras: Sequence[Camera],
    joints: Mapping[str, np.ndarray],
    joint_maps: Mapping[str, Mapping[int, int]],
    evidence: FrameEvidence,
    min_visibility: float,
    min_presence: float,
    mirrored: bool,
) -> dict[str, dict[str, tuple[PersonEvidence, bool, float]]]:
    """Person id -> camera -> (the found person paired with him, whether his labels are
    taken mirrored, the median distance px). ``mirrored``: also try each found person's
    mirrored labels and keep the closer labeling."""
    out: dict[str, dict[str, tuple[PersonEvidence, bool, float]]] = {pid: {} for pid in joints}
    pids = [pid for pid in joints if joint_maps.get(pid)]
    for cam in cameras:
        found = list(evidence.found(cam.name, min_presence).values())
        if not found or not pids:
            continue
        projected = {pid: cam.project(np.asarray(joints[pid], dtype=np.float64)) for pid in pids}
        cost = np.full((len(pids), len(found), 2), np.inf)
        for r, p in enumerate(pids):
            for c, f in enumerate(found):
                args = (projected[p], joint_maps[p])
                cost[r, c, 0] = _median_distance(*args, f.landmarks, f.visibility, min_visibility)
                if mirrored:
                    cost[r, c, 1] = _median_distance(
                        *args,
                        swapped_sides(f.landmarks),
                        swapped_sides(f.visibility),
                        min_visibility,
                    )
        best = cost.min(axis=2)
        limit = MAX_PAIR_FRACTION * float(np.hypot(*cam.size))
        rows, cols = linear_sum_assignment(np.where(np.isfinite(best), best, 1e12))
        for r, c in zip(rows, cols, strict=True):
            if best[r, c] <= limit:
                out[pids[r]][cam.name] = (found[c], bool(cost[r, c, 1] < cost[r, c, 0]), best[r, c])
    return out


def keypoint_errors(
    cameras: Sequence[Camera],
    joints: Mapping[str, np.ndarray],
    joint_maps: Mapping[str, Mapping[int, int]],
    evidence: FrameEvidence,
    *,
    min_visibility: float = 0.5,
    min_presence: float = 0.5,
) -> dict[str, dict[str, float]]:
    """Person id -> camera name -> median landmark reprojection error, px (module docstring),
    with BlazePose's labels as given (a track facing the wrong way shows).

    joints: person id -> (J, 3) world joint positions, m. joint_maps: person id -> landmark
    index -> joint index (``learned.joint_map.landmark_joints``). A view where the person was
    not paired with anyone the stage found has no entry.
    """
    pairs = _pairs(cameras, joints, joint_maps, evidence, min_visibility, min_presence, False)
    return {pid: {cam: err for cam, (_, _, err) in by_cam.items()} for pid, by_cam in pairs.items()}


def paired_landmarks(
    cameras: Sequence[Camera],
    joints: Mapping[str, np.ndarray],
    joint_maps: Mapping[str, Mapping[int, int]],
    evidence: FrameEvidence,
    *,
    min_visibility: float = 0.5,
    min_presence: float = 0.5,
) -> dict[str, dict[str, np.ndarray]]:
    """Person id -> camera name -> the landmarks of the found person paired with him there
    (``keypoint_errors``' pairing, labels as given): (33, 3) x px, y px, visibility."""
    pairs = _pairs(cameras, joints, joint_maps, evidence, min_visibility, min_presence, False)
    return {
        pid: {
            cam: np.column_stack([found.landmarks, found.visibility])
            for cam, (found, _, _) in by_cam.items()
        }
        for pid, by_cam in pairs.items()
    }


def assign_landmarks(
    cameras: Sequence[Camera],
    joints: Mapping[str, np.ndarray],
    joint_maps: Mapping[str, Mapping[int, int]],
    evidence: FrameEvidence,
    *,
    min_visibility: float = 0.5,
    min_presence: float = 0.5,
) -> dict[str, list[np.ndarray | None]]:
    """Each person's landmarks for tracking: person id -> per camera (calibration order)
    (33, 3) x, y px and visibility, or None where he was paired with nobody.

    joints: the persons' expected joints (J, 3) m (e.g. at the previous frame's pose); each
    found person's labels are taken as given or mirrored, whichever lies closer to them.
    """
    pairs = _pairs(cameras, joints, joint_maps, evidence, min_visibility, min_presence, True)
    out: dict[str, list[np.ndarray | None]] = {}
    for pid, by_cam in pairs.items():
        views: list[np.ndarray | None] = []
        for cam in cameras:
            if cam.name not in by_cam:
                views.append(None)
                continue
            found, mirrored, _ = by_cam[cam.name]
            marks = np.column_stack([found.landmarks, found.visibility])
            views.append(swapped_sides(marks) if mirrored else marks)
        out[pid] = views
    return out
