"""Foreground split between persons for the first-frame search (issue 8).

At the first frame there is no segmentation yet (the Sec. 5 segmenter needs posed templates),
so the foreground F of every view is split by the persons' current meshes: each person's
posed mesh once known, else a proxy (its template in the reference A-pose at its ground
position). A foreground pixel goes to the front-most mesh that covers it (depth order from one
joint render), and a foreground pixel no mesh covers to the mesh whose projection is nearest
(Euclidean distance transform, full-resolution pixels). Person k's silhouette is then its
label, and the foreground of the others is occluded for it (paper Sec. 4.1.2: a model pixel
there is no error).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.body.template import BodyTemplate
from worker.cameras import Camera
from worker.render import RenderMesh
from worker.segmentation.model_labels import ModelLabelError, label_foreground

#: Person id that marks the person being initialised in the joint render (others keep theirs).
SELF_PERSON_ID = 255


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
    ``centre_xy``) and ``others``. Returns (C (H, W) bool silhouettes, C (H, W) bool occluded)."""
    me = proxy_mesh(template, centre_xy, SELF_PERSON_ID, theta)
    labels = label_foreground(cameras, masks, [me, *others])
    sils = [lab == 1 for lab in labels]
    occluded = [lab > 1 for lab in labels]
    return sils, occluded
