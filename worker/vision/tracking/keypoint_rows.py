"""Learned 2D landmarks as correspondences of the local optimisation (eq. (3), joint form).

Each visible limb landmark of a view (``ViewObservation.landmarks``, BlazePose order) becomes
one row: the joint ``learned.joint_map`` names for it, the camera, the landmark's pixel and a
weight equal to its visibility. The model point X_i of eq. (3) is the joint centre itself,
which moves rigidly with its own bone (its own DoF rotate about it), so the rows share the
point-to-ray residual and Jacobian of the vertex rows.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from worker.vision.tracking.observations import ViewObservation


@dataclass(eq=False)
class KeypointRows:
    """joint (N,) int64 joint index; camera (N,) int64 view index; pixel (N, 2) px;
    weight (N,) float64 visibility in [0, 1]; landmark (N,) int64 BlazePose landmark index."""

    joint: np.ndarray
    camera: np.ndarray
    pixel: np.ndarray
    weight: np.ndarray
    landmark: np.ndarray

    def __len__(self) -> int:
        return len(self.joint)

    def select(self, rows: np.ndarray) -> KeypointRows:
        return KeypointRows(
            self.joint[rows],
            self.camera[rows],
            self.pixel[rows],
            self.weight[rows],
            self.landmark[rows],
        )


def keypoint_rows(
    observations: Sequence[ViewObservation], joint_of: Mapping[int, int], min_visibility: float
) -> KeypointRows:
    """The rows of every view's landmarks (module docstring); landmarks less visible than
    ``min_visibility`` and views without landmarks give none."""
    joint, camera, pixel, weight, landmark = [], [], [], [], []
    for c, obs in enumerate(observations):
        if obs.landmarks is None:
            continue
        for k, j in joint_of.items():
            x, y, visibility = obs.landmarks[k]
            if visibility >= min_visibility and np.isfinite(x) and np.isfinite(y):
                joint.append(j)
                camera.append(c)
                pixel.append((x, y))
                weight.append(visibility)
                landmark.append(k)
    return KeypointRows(
        np.asarray(joint, dtype=np.int64),
        np.asarray(camera, dtype=np.int64),
        np.asarray(pixel, dtype=np.float64).reshape(-1, 2),
        np.asarray(weight, dtype=np.float64),
        np.asarray(landmark, dtype=np.int64),
    )
