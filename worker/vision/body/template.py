"""A person's body model: surface mesh + skeleton + skinning weights (paper Sec. 4, Fig. 1a).

Everything is stored in the reference pose (Theta = 0), which for a template loaded from a
bundle is its first-frame pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from worker.vision.body.skeleton import Skeleton


class TemplateError(ValueError):
    """A template's arrays are inconsistent."""


@dataclass
class BodyTemplate:
    """Surface S with vertices V_i, the skeleton and the weights alpha_{i,m} of eq. (1).

    vertices: (V, 3) float64, metres, world frame, reference pose.
    faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
    weights: (V, J) float64 skinning weights per joint bone, rows sum to 1.
    vertex_parts: (V,) int64 index into ``part_names`` (appearance models, Sec. 5.2).
    colors: (V, 3) float64 in [0, 1] or None (synthetic clothing colours).
    bind_vertices, bind_transforms: optional (V, 3) and (J, 4, 4) from a rigged glTF: the bind
        pose mesh and the skin matrices S_m = G_m^ref @ IBM_m that carry it to the reference
        pose. Where present, posing skins the bind mesh with T_m(Theta) @ S_m (exactly what
        glTF skinning does) instead of re-skinning the already blended reference mesh.
    """

    name: str
    skeleton: Skeleton
    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    part_names: tuple[str, ...]
    vertex_parts: np.ndarray
    colors: np.ndarray | None = None
    bind_vertices: np.ndarray | None = None
    bind_transforms: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        self.vertex_parts = np.asarray(self.vertex_parts, dtype=np.int64)
        V = len(self.vertices)
        if self.vertices.shape != (V, 3):
            raise TemplateError(f"vertices: expected (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise TemplateError(f"faces: expected (F, 3), got {self.faces.shape}")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= V):
            raise TemplateError("faces index vertices out of range")
        if self.weights.shape != (V, self.skeleton.n_joints):
            raise TemplateError(
                f"weights: expected ({V}, {self.skeleton.n_joints}), got {self.weights.shape}"
            )
        if self.vertex_parts.shape != (V,):
            raise TemplateError(f"vertex_parts: expected ({V},), got {self.vertex_parts.shape}")
        if V and (self.vertex_parts.min() < 0 or self.vertex_parts.max() >= len(self.part_names)):
            raise TemplateError("vertex_parts index part_names out of range")

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def face_parts(self) -> np.ndarray:
        """(F,) body part of each face: the part of its first vertex."""
        return self.vertex_parts[self.faces[:, 0]]

    @property
    def dominant_bone(self) -> np.ndarray:
        """(V,) bone with the highest skinning weight, m_i = argmax_m alpha_{i,m} (eq. (3))."""
        return np.argmax(self.weights, axis=1)

    def pose(
        self,
        theta: np.ndarray,
        method: Literal["dqs", "lbs"] = "dqs",
        vertices: np.ndarray | None = None,
    ) -> np.ndarray:
        """Posed surface T_i(Theta) V_i of eq. (1): (V, 3) metres, world frame.

        vertices: (V, 3) surface to deform instead of the reference mesh (e.g. the refined
        surface of the previous frame, Algorithm 1); defaults to ``self.vertices``.
        """
        from worker.vision.body.skinning import skin

        T = self.skeleton.forward_kinematics(theta)
        if vertices is None and self.bind_vertices is not None and self.bind_transforms is not None:
            return skin(self.bind_vertices, self.weights, T @ self.bind_transforms, method=method)
        base = self.vertices if vertices is None else np.asarray(vertices, dtype=np.float64)
        return skin(base, self.weights, T, method=method)


def rereference(template: BodyTemplate, theta: np.ndarray, name: str | None = None) -> BodyTemplate:
    """The same body with the pose ``theta`` as its new reference pose (Theta' = 0 there).

    Used to write templates "posed at frame 0" (docs/ARCHITECTURE.md, "Bundle layout").
    Joint positions, orientations and tips are carried by T_m(theta); the DoF axes keep their
    joint-frame coordinates. Each joint's angles at ``theta`` (added to any it already had) become its
    ``reference_angles``, so the new skeleton moves exactly like the old one,
    T'_m(theta') = T_m(theta^0 + theta') T_m(theta^0)^-1 for the joints (the root twist composes
    on the left), and the joint limits stay those of the old parametrisation, evaluated on the
    composed angles (Joint, worker.vision.body.skeleton). Surface: the skinned mesh (DQS) at
    ``theta``; bind data is dropped.
    """
    from dataclasses import replace

    from worker.vision.body.skeleton import ROOT_DOF, Skeleton

    skel = template.skeleton
    T = skel.forward_kinematics(theta)
    theta_joints = np.asarray(theta, dtype=np.float64)[ROOT_DOF:]
    joints = []
    for j, joint in enumerate(skel.joints):
        R, p = T[j, :3, :3], T[j, :3, 3]
        sl = slice(skel.dof_slices[j].start - ROOT_DOF, skel.dof_slices[j].stop - ROOT_DOF)
        joints.append(
            replace(
                joint,
                position=R @ joint.position + p,
                orientation=R @ joint.orientation,
                tip=None if joint.tip is None else R @ joint.tip + p,
                reference_angles=theta_joints[sl] + skel.reference_angles[sl],
            )
        )
    return BodyTemplate(
        name=name or template.name,
        skeleton=Skeleton(joints),
        vertices=template.pose(theta),
        faces=template.faces.copy(),
        weights=template.weights.copy(),
        part_names=template.part_names,
        vertex_parts=template.vertex_parts.copy(),
        colors=None if template.colors is None else template.colors.copy(),
        metadata=dict(template.metadata),
    )
