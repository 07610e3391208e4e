"""A triangle mesh as the renderer sees it: geometry, owning person, body part per face."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.vision.render.errors import RenderError, expect_shape

MAX_PERSONS = 255
"""Largest person id; person maps are uint8 with 0 kept for the background."""

MAX_PART_ID = int(np.iinfo(np.int16).max)
"""Largest body-part id; part maps are int16 with -1 kept for the background."""


@dataclass(eq=False)
class RenderMesh:
    """One person's (or one piece of a person's) surface, ready to be ray-cast.

    vertices: (V, 3) float64, metres, world frame.
    faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside (the outward
        normal is ``(v1 - v0) x (v2 - v0)``); front/back faces are decided by it.
    person_id: int in 1..MAX_PERSONS (0 is the background in person maps).
    face_parts: (F,) int16 body-part id per face in 0..MAX_PART_ID, or None (every face then
        renders as part 0).

    Arrays are converted and checked on construction; bad shapes raise RenderShapeError,
    bad values RenderError.
    """

    vertices: np.ndarray
    faces: np.ndarray
    person_id: int
    face_parts: np.ndarray | None = None

    def __post_init__(self) -> None:
        vertices = np.asarray(self.vertices, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise expect_shape("RenderMesh.vertices", vertices.shape, "(V, 3)")
        if not np.all(np.isfinite(vertices)):
            raise RenderError("RenderMesh.vertices: contains NaN or inf")
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise expect_shape("RenderMesh.faces", faces.shape, "(F, 3)")
        if faces.size and not np.issubdtype(faces.dtype, np.integer):
            raise RenderError(f"RenderMesh.faces: expected an integer dtype, got {faces.dtype}")
        faces = faces.astype(np.int64, copy=False)
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise RenderError(
                f"RenderMesh.faces: vertex index out of range 0..{len(vertices) - 1} "
                f"(min {faces.min()}, max {faces.max()})"
            )
        person_id = int(self.person_id)
        if person_id != self.person_id or not 1 <= person_id <= MAX_PERSONS:
            raise RenderError(
                f"RenderMesh.person_id: expected an int in 1..{MAX_PERSONS}, got {self.person_id!r}"
            )
        parts = self.face_parts
        if parts is not None:
            parts = np.asarray(parts)
            if parts.shape != (len(faces),):
                raise expect_shape("RenderMesh.face_parts", parts.shape, f"({len(faces)},)")
            if parts.size and (parts.min() < 0 or parts.max() > MAX_PART_ID):
                raise RenderError(
                    f"RenderMesh.face_parts: part ids must be in 0..{MAX_PART_ID} "
                    f"(min {parts.min()}, max {parts.max()})"
                )
            parts = parts.astype(np.int16)
        self.vertices = vertices
        self.faces = faces
        self.person_id = person_id
        self.face_parts = parts

    @property
    def n_faces(self) -> int:
        """Number of triangles F."""
        return int(self.faces.shape[0])

    def parts_or_zero(self) -> np.ndarray:
        """(F,) int16 body-part id per face; zeros when the mesh has no part labels."""
        if self.face_parts is None:
            return np.zeros(self.n_faces, dtype=np.int16)
        return self.face_parts

    def with_vertices(self, vertices: np.ndarray) -> RenderMesh:
        """Same topology, person and parts with new vertex positions (V, 3) float64, metres."""
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.shape != self.vertices.shape:
            raise expect_shape("RenderMesh.with_vertices", vertices.shape, str(self.vertices.shape))
        return RenderMesh(vertices, self.faces, self.person_id, self.face_parts)
