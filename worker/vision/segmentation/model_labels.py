"""Foreground label maps from posed meshes: where there is no segmentation to go by yet.

Used for the first frame of the multi-person segmentation (worker.vision.segmentation.for_tracking)
and by the first-frame search of persons found automatically (worker.vision.initialisation.split).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from worker.vision.cameras import Camera
from worker.vision.render import RenderMesh
from worker.vision.render.raster import raster_layers


class ModelLabelError(ValueError):
    """Inconsistent views, masks or meshes."""


def label_foreground(
    cameras: Sequence[Camera],
    masks: Sequence[np.ndarray],
    meshes: Sequence[RenderMesh],
    *,
    distance_mask: int = cv2.DIST_MASK_PRECISE,
) -> list[np.ndarray]:
    """Split each view's foreground between ``meshes``: a foreground pixel goes to the
    front-most mesh that covers it (one joint z-buffer render), a foreground pixel no mesh
    covers to the mesh whose projection is nearest (Euclidean distance transform,
    full-resolution pixels; ``distance_mask`` is OpenCV's mask size, 3 for the fast
    approximation).

    cameras: C views; masks: C (H, W) bool foregrounds; meshes: K >= 1 posed meshes.
    Returns C (H, W) int16 maps: 0 background, k + 1 the pixels of meshes[k].
    """
    if len(masks) != len(cameras):
        raise ModelLabelError(f"masks: {len(masks)} for {len(cameras)} cameras")
    if not meshes:
        raise ModelLabelError("meshes: need at least one")
    for cam, mask in zip(cameras, masks, strict=True):
        if np.shape(mask) != (cam.height, cam.width):
            raise ModelLabelError(
                f"camera {cam.name!r}: mask is {np.shape(mask)}, expected {(cam.height, cam.width)}"
            )
    # z-buffer rasterised (worker.vision.render.raster): full-resolution ray casts held the GIL for
    # tens of seconds per call on large views, starving the job's lease heartbeat
    renders = raster_layers(cameras, list(meshes))
    out = []
    for mask, layers in zip(masks, renders, strict=True):
        mask = np.asarray(mask, dtype=bool)
        front = layers.mesh.astype(np.int16) + 1  # 0 where nothing is hit
        labels = np.where(mask, front, 0).astype(np.int16)
        loose = mask & (front == 0)
        if loose.any():
            distances = np.stack(
                [
                    cv2.distanceTransform(
                        np.ascontiguousarray(front != k + 1, dtype=np.uint8),
                        cv2.DIST_L2,
                        distance_mask,
                    )
                    for k in range(len(meshes))
                ]
            )
            labels[loose] = (np.argmin(distances[:, loose], axis=0) + 1).astype(np.int16)
        out.append(labels)
    return out
