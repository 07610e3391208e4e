"""What the segmentation knows of one person at the previous frame t: body model, pose, surface.

The shape prior (paper Sec. 5.2.1) draws poses Theta^n around Theta^t and deforms the surface
S^t of frame t to them by linear blend skinning ("we take the shapes from the previous frame and
rely only on linear blend skinning"): a vertex bound to bones m with weights alpha_m moves by

    V_i(Theta^n) = sum_m alpha_{i,m} T_m(Theta^n) T_m(Theta^t)^-1 V_i(Theta^t),

T_m of eq. (2), so that Theta^n = Theta^t returns S^t exactly whatever the reference pose of
the template.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.vision.body.template import BodyTemplate


class SegmentationError(ValueError):
    """Bad input handed to the segmentation (shape, dtype, value or consistency)."""


class SegmentationShapeError(SegmentationError):
    """An array handed to the segmentation has the wrong shape."""


def expect_shape(name: str, actual: tuple[int, ...], expected: str) -> SegmentationShapeError:
    """The shape error for ``name`` naming the actual and expected shapes."""
    return SegmentationShapeError(f"{name}: expected shape {expected}, got {tuple(actual)}")


@dataclass(eq=False)
class PersonState:
    """One person at the previous frame t.

    person_id: label of the person in label maps, 1..255 (0 is the background).
    template: the person's body model (skeleton, skinning weights, body parts, faces).
    theta: (D,) float64 pose Theta^t in the template's parameters (D = template.skeleton.n_dof;
        root twist in metres / radians, joint angles in radians).
    vertices: (V, 3) float64, metres, world frame: the surface S^t, or None for the template
        posed at theta (dual-quaternion skinning, eq. (1)).
    """

    person_id: int
    template: BodyTemplate
    theta: np.ndarray
    vertices: np.ndarray | None = None

    def __post_init__(self) -> None:
        pid = int(self.person_id)
        if pid != self.person_id or not 1 <= pid <= 255:
            raise SegmentationError(f"person_id: expected an int in 1..255, got {self.person_id!r}")
        self.person_id = pid
        theta = np.asarray(self.theta, dtype=np.float64)
        if theta.shape != (self.template.skeleton.n_dof,):
            raise expect_shape(
                "PersonState.theta", theta.shape, f"({self.template.skeleton.n_dof},)"
            )
        self.theta = theta
        if self.vertices is not None:
            vertices = np.asarray(self.vertices, dtype=np.float64)
            if vertices.shape != self.template.vertices.shape:
                raise expect_shape(
                    "PersonState.vertices", vertices.shape, str(self.template.vertices.shape)
                )
            self.vertices = vertices

    @property
    def n_parts(self) -> int:
        """Number of body parts B^j of the person (appearance models, eq. (16))."""
        return len(self.template.part_names)

    def surface(self) -> np.ndarray:
        """S^t: (V, 3) float64, metres, world frame."""
        if self.vertices is None:
            self.vertices = self.template.pose(self.theta)
        return self.vertices

    def relative_transforms(self, thetas: np.ndarray) -> np.ndarray:
        """T_m(Theta^n) T_m(Theta^t)^-1 for every joint m and pose n.

        thetas: (N, D) float64 poses. Returns (N, J, 4, 4) float64 rigid transforms that carry
        world points of S^t bound to bone m to the pose Theta^n.
        """
        thetas = np.asarray(thetas, dtype=np.float64)
        if thetas.ndim != 2 or thetas.shape[1] != self.theta.shape[0]:
            raise expect_shape(
                "relative_transforms thetas", thetas.shape, f"(N, {len(self.theta)})"
            )
        skeleton = self.template.skeleton
        inverse = np.linalg.inv(skeleton.forward_kinematics(self.theta))
        return skeleton.forward_kinematics(thetas) @ inverse[None]


def check_persons(persons: list[PersonState]) -> list[PersonState]:
    """Validate a list of persons: at least one, distinct person ids."""
    persons = list(persons)
    if not persons:
        raise SegmentationError("persons: expected at least one PersonState")
    for i, p in enumerate(persons):
        if not isinstance(p, PersonState):
            raise SegmentationError(f"persons[{i}]: expected a PersonState, got {type(p).__name__}")
    ids = [p.person_id for p in persons]
    if len(set(ids)) != len(ids):
        raise SegmentationError(f"persons: person ids must be distinct, got {ids}")
    return persons
