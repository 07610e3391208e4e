"""Foreground split between persons for the first-frame search.

At the first frame there is no segmentation yet (the Sec. 5 segmenter needs posed templates),
so the foreground F of every view is split by the persons' current meshes: each person's
posed mesh once known, else a proxy (its template in the reference A-pose at its ground
position). A foreground pixel goes to the front-most mesh that covers it (depth order from one
joint render), and a foreground pixel no mesh covers to the mesh whose projection is nearest
(Euclidean distance transform, full-resolution pixels). Person k's silhouette is then its
label, and the foreground of the others is occluded for it (paper Sec. 4.1.2: a model pixel
there is no error).

A person's silhouette is also cut to his reach: the projected outline of a vertical cylinder
of radius ``REACH_M`` about his ground position, from the floor to ``REACH_TOP_FACTOR`` times
his stature. Foreground beyond it is no part of him whatever the pose. On real footage with
plates shot at another time (cables and curtains moved, a board on the floor that is gone),
such clutter spread over the whole image: the silhouette's bounding box, hence the region of
interest of E_S and its automatic render scale, became the whole frame (a person of 350 px
rendered 17 px tall) and the clutter's area weighed down the term of uncovered silhouette.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from worker.vision.body.template import BodyTemplate
from worker.vision.cameras import Camera
from worker.vision.render import RenderMesh
from worker.vision.segmentation.model_labels import ModelLabelError, label_foreground

#: Person id that marks the person being initialised in the joint render (others keep theirs).
SELF_PERSON_ID = 255
#: A person's silhouette lies within this floor distance of his ground position, metres
#: (A-pose hands: 0.72 m; arms stretched out sideways: ~0.9 m).
REACH_M = 1.0
#: ... and below this multiple of his stature (fingertips of an arm raised: ~1.25).
REACH_TOP_FACTOR = 1.3
#: Points of the reach cylinder projected for its outline: (around, up).
REACH_SAMPLES = (48, 12)


class SplitError(ModelLabelError):
    """Inconsistent views, masks or meshes for the foreground split."""


def proxy_mesh(
    template: BodyTemplate,
    centre_xy,
    person_id: int,
    theta: np.ndarray | None = None,
) -> RenderMesh:
    """The template posed at ``theta``, or (None) in its reference pose moved so that its
    pelvis stands at ``centre_xy`` (2,) metres: the stand-in of a person not yet posed."""
    if theta is None:
        theta = template.skeleton.zero_pose()
        theta[:3] = [*(np.asarray(centre_xy, float) - template.skeleton.positions[0][:2]), 0.0]
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape != (template.skeleton.n_dof,):
        raise SplitError(f"theta: expected shape ({template.skeleton.n_dof},), got {theta.shape}")
    return RenderMesh(
        template.pose(theta), template.faces, person_id, template.face_parts.astype(np.int16)
    )


def reach_mask(camera: Camera, centre_xy, stature_m: float) -> np.ndarray:
    """Pixels a person standing at ``centre_xy`` (2,) m, ``stature_m`` tall, can cover (module
    docstring): (H, W) bool, the convex outline of his projected reach cylinder (lens
    distortion included); the whole image when the cylinder reaches behind the camera."""
    around, up = REACH_SAMPLES
    a = np.linspace(0.0, 2.0 * np.pi, around, endpoint=False)
    ring = np.asarray(centre_xy, np.float64) + REACH_M * np.stack([np.cos(a), np.sin(a)], 1)
    heights = np.linspace(0.0, REACH_TOP_FACTOR * stature_m, up)
    points = np.concatenate([np.column_stack([ring, np.full(around, z)]) for z in heights])
    pixels, depth = camera.project_with_depth(points)
    out = np.zeros((camera.height, camera.width), np.uint8)
    if np.any(depth <= 0):
        out[:] = 1
        return out.astype(bool)
    cv2.fillConvexPoly(out, cv2.convexHull(np.round(pixels).astype(np.int32)), 1)
    return out.astype(bool)


def person_views(
    template: BodyTemplate,
    cameras: Sequence[Camera],
    masks: Sequence[np.ndarray],
    centre_xy,
    others: Sequence[RenderMesh],
    *,
    theta: np.ndarray | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """This person's silhouettes and occluded pixels, per view: the foreground ``masks``
    split (``label_foreground``) between this person (posed at ``theta``, or its proxy at
    ``centre_xy``) and ``others``, the silhouettes cut to his reach (``reach_mask``).
    Returns (C (H, W) bool silhouettes, C (H, W) bool occluded)."""
    me = proxy_mesh(template, centre_xy, SELF_PERSON_ID, theta)
    labels = label_foreground(cameras, masks, [me, *others])
    stature = float(template.vertices[:, 2].max() - template.vertices[:, 2].min())
    sils = [
        (lab == 1) & reach_mask(cam, centre_xy, stature)
        for cam, lab in zip(cameras, labels, strict=True)
    ]
    occluded = [lab > 1 for lab in labels]
    return sils, occluded
