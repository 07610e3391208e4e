"""The pose a tracker optimises: the body's DoF, not every joint a rig carries.

Joints of the kinds in ``RigSettings.frozen`` (worker.vision.body.rig_joints: fingers, eyes,
toes, collars, buttocks by default) lose their rotational DoF: they stay at the template's
reference pose (for a bundle template, its frame-0 pose) relative to their parent and move
rigidly with it, and Theta of eq. (2) has only the remaining entries. Their positions are still
reported. A template without such joints (Troupe's built-in human) is returned unchanged.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.vision.body.rig_joints import joint_kind
from worker.vision.body.skeleton import Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.tracking.settings import RigSettings


def frozen_joints(template: BodyTemplate, settings: RigSettings) -> list[str]:
    """Names of the joints with DoF that ``settings`` freezes, in skeleton order."""
    kinds = set(settings.frozen)
    return [j.name for j in template.skeleton.joints if j.n_dof and joint_kind(j.name) in kinds]


def freeze_joints(template: BodyTemplate, settings: RigSettings) -> BodyTemplate:
    """``template`` with the joints of :func:`frozen_joints` at 0 DoF (module docstring); the
    same object when there are none. Surface, weights and bind data are shared, not copied;
    metadata["frozen_joints"] lists the names."""
    names = set(frozen_joints(template, settings))
    if not names:
        return template
    joints = [
        replace(j, axes=np.zeros((0, 3)), limits=None, reference_angles=None)
        if j.name in names
        else j
        for j in template.skeleton.joints
    ]
    out = replace(template, skeleton=Skeleton(joints), metadata=dict(template.metadata))
    out.metadata["frozen_joints"] = [n for n in template.skeleton.names if n in names]
    return out


def tracking_template(path, name: str, settings: RigSettings) -> BodyTemplate:
    """The template file ``path`` (worker.vision.body.gltf_template.load_template) as the
    tracker uses it: with :func:`freeze_joints` applied."""
    from worker.vision.body.gltf_template import load_template

    return freeze_joints(load_template(path, name=name), settings)


def limb_bones(template: BodyTemplate) -> np.ndarray:
    """The dominant bone m_i of every vertex with the frozen joints folded into their parents.

    A joint that :func:`freeze_joints` froze moves rigidly with its parent, so for the
    misalignment test of eq. (5) its vertices belong to the nearest ancestor that kept its DoF
    (a finger's to the hand): a frozen limb has no DoF of its own to correct, and tested alone
    its few thin contour correspondences (fingers at a few pixels wide) flag it in most frames.
    Returns (V,) int64 joint indices; ``template.dominant_bone`` itself when nothing is frozen.
    """
    frozen = set(template.metadata.get("frozen_joints") or ())
    bones = np.asarray(template.dominant_bone, dtype=np.int64)
    if not frozen:
        return bones
    skeleton = template.skeleton
    owner = np.arange(skeleton.n_joints, dtype=np.int64)
    for j in range(skeleton.n_joints):  # parents precede children
        p = int(skeleton.parents[j])
        if p >= 0 and skeleton.names[j] in frozen:
            owner[j] = owner[p]
    return owner[bones]
