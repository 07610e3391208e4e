"""What the tracker sees of one person in one camera at one frame.

Built once per frame and view and shared by the local optimisation (contours, eq. (3)-(4)),
the misalignment test (eq. (5)), the silhouette energy (eq. (7)-(8)) and the surface
refinement (eq. (10)-(11)).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from worker.vision.cameras import Camera


@dataclass(eq=False)
class ViewObservation:
    """One camera's data for one person.

    camera: the calibrated camera.
    image: (H, W, 3) uint8 RGB frame, or None where only silhouettes are used.
    silhouette: (H, W) bool, F_c: the pixels of this person (single person: the foreground).
    contour: (N, 2) float64 pixel coordinates (x, y) of the silhouette's boundary pixels.
    distance: (H, W) float32, pixels: distance of every pixel to the nearest silhouette pixel
        (0 inside), d(f) of g_B in eq. (8).
    occluded: (H, W) bool or None: pixels covered by other persons (or unknown), where a model
        pixel outside F_c is not an error (paper Sec. 4.1.2, "explicit handling of occlusions").
    contour_hidden: (H, W) bool or None: ``occluded`` grown by the occlusion margin; a model
        outline vertex projecting here gets no contour correspondence (its own contour may be
        hidden under the occluder's edge). None where ``occluded`` is None.
    landmarks: (33, 3) float64 or None: the person's learned 2D landmarks in this view
        (BlazePose order; x, y px and visibility in [0, 1]), None where there are none.
    """

    camera: Camera
    image: np.ndarray | None
    silhouette: np.ndarray
    contour: np.ndarray
    distance: np.ndarray
    occluded: np.ndarray | None = None
    contour_hidden: np.ndarray | None = None
    landmarks: np.ndarray | None = None

    @property
    def silhouette_area(self) -> int:
        """Z_F of eq. (8): number of silhouette pixels."""
        return int(self.silhouette.sum())


def silhouette_contour(silhouette: np.ndarray) -> np.ndarray:
    """Boundary pixels (x, y) of a binary mask, outer and inner boundaries: (N, 2) float64."""
    mask = np.ascontiguousarray(silhouette, dtype=np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    return np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)


def observe(
    camera: Camera,
    silhouette: np.ndarray,
    image: np.ndarray | None = None,
    occluded: np.ndarray | None = None,
    occlusion_margin_px: int = 0,
    landmarks: np.ndarray | None = None,
) -> ViewObservation:
    """Build a ViewObservation from a mask (H, W) bool matching the camera's image size.

    occluded: (H, W) bool, other persons' pixels, or None. occlusion_margin_px: how far
    ``contour_hidden`` reaches beyond ``occluded``, pixels
    (``LocalOptimisationSettings.occlusion_margin_px``). landmarks: (33, 3) x, y px and
    visibility, or None.
    """
    silhouette = np.asarray(silhouette, dtype=bool)
    if silhouette.shape != (camera.height, camera.width):
        raise ValueError(
            f"camera {camera.name!r}: silhouette is {silhouette.shape[1]}x{silhouette.shape[0]},"
            f" calibration says {camera.width}x{camera.height}"
        )
    outside = np.ascontiguousarray(~silhouette, dtype=np.uint8)
    distance = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    hidden = None
    if occluded is not None:
        occluded = np.asarray(occluded, dtype=bool)
        hidden = occluded
        if occlusion_margin_px > 0 and occluded.any():
            r = int(occlusion_margin_px)
            disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            hidden = cv2.dilate(occluded.view(np.uint8), disk).astype(bool)
    return ViewObservation(
        camera=camera,
        image=image,
        silhouette=silhouette,
        contour=silhouette_contour(silhouette),
        distance=distance.astype(np.float32),
        occluded=occluded,
        contour_hidden=hidden,
        landmarks=None if landmarks is None else np.asarray(landmarks, dtype=np.float64),
    )
