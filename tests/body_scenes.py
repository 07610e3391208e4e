"""Shared set-up of the tracking tests: the camera ring around a standing body and the DoF
indices of named joints."""

from __future__ import annotations

import numpy as np

from worker.vision.calibration.ring import synthetic_ring
from worker.vision.cameras import Camera


def body_ring(n_cameras: int, size_px: int) -> list[Camera]:
    """n_cameras square cameras of size_px pixels on a 4.2 m ring at 1.0-2.2 m height, aimed at
    the template's waist (0, 0, 0.95) m with a 52 degree field of view: the whole body fills
    most of each image."""
    return list(
        synthetic_ring(
            n_cameras,
            size_px,
            size_px,
            radius=4.2,
            heights=(1.0, 2.2),
            look_at=(0, 0, 0.95),
            fov_deg=52,
            seed=0,
        ).cameras
    )


def joint_dofs(skeleton, *joints: str) -> np.ndarray:
    """(D,) int64 pose-vector indices of the named joints' degrees of freedom, in order."""
    out: list[int] = []
    for name in joints:
        s = skeleton.dof_slices[skeleton.index[name]]
        out.extend(range(s.start, s.stop))
    return np.array(out, dtype=np.int64)


def posed(skeleton, changes) -> np.ndarray:
    """(D,) the zero pose with the given changes: (joint name, axis, degrees) each."""
    theta = skeleton.zero_pose()
    for joint, axis, degrees in changes:
        theta[skeleton.dof_slices[skeleton.index[joint]].start + axis] = np.deg2rad(degrees)
    return theta
