"""What the synthetic persons look like, per pixel: printed cloth pattern, skin, hair and a face.

The albedo is a function of the reference-pose position on the body, so it moves with the
surface. ``hit_points`` finds, for every pixel of a render, the point of the reference surface
it sees (the ray's hit on the posed triangle, carried to the reference triangle by its
barycentric coordinates); ``PersonLook.albedo`` colours it. Evaluated per pixel, the pattern
is as sharp as the camera resolves it. Colouring each triangle by its vertices' mean colour, as
the bundles did before, blurred the 6 cm pattern over ~1.5 cm triangles: SIFT found 30-70
keypoints on a person in a 1000 x 1000 view, 3-6 of them on the head.

The head gets hair and a face (eyes, brows, mouth) because a plain skin-coloured ellipsoid
turning about the neck changes neither the silhouette nor, with so few features, the SIFT
matches of Sec. 4.1.1. Real heads have faces (measurements: docs/notes/synth.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.vision.body.human_skeleton import BODY_PARTS
from worker.vision.body.template import BodyTemplate
from worker.vision.cameras import Camera
from worker.vision.render.layers import RenderLayers
from worker.vision.synth.scene import cloth_texture

HEAD_PART = BODY_PARTS.index("head")

#: Hair colours (linear RGB), one per person in turn: no random draw, so that adding the
#: face left every other random choice of a bundle as it was.
HAIR_COLOURS = np.array(
    [[0.10, 0.06, 0.035], [0.22, 0.14, 0.06], [0.05, 0.05, 0.05], [0.30, 0.20, 0.10]]
)
EYE_COLOUR = np.array([0.05, 0.04, 0.04])
EYE_WHITE_COLOUR = np.array([0.85, 0.85, 0.82])
MOUTH_COLOUR = np.array([0.55, 0.15, 0.15])

# The face on the head sphere around the head's bounding-box centre, in radians: azimuth 0
# looks forward (+y of the reference pose), elevation 0 is the horizontal through the centre.
HAIR_MIN_ELEVATION_RAD = 0.45
HAIR_BACK_AZIMUTH_RAD = 1.7  # behind this azimuth (either side), hair down to ...
HAIR_BACK_MIN_ELEVATION_RAD = -0.35
EYE_AZIMUTH_RAD = 0.38
EYE_ELEVATION_RAD = 0.12
EYE_RADIUS_RAD = 0.11
EYE_WHITE_RADIUS_RAD = 0.17
EYE_ELEVATION_STRETCH = 0.7  # eyes wider than tall
BROW_ELEVATION_RAD = 0.30
BROW_HALF_HEIGHT_RAD = 0.035
BROW_HALF_WIDTH_RAD = 0.20
MOUTH_ELEVATION_RAD = -0.38
MOUTH_HALF_HEIGHT_RAD = 0.05
MOUTH_HALF_WIDTH_RAD = 0.28


@dataclass(frozen=True)
class PersonLook:
    """The albedo of one synthetic person.

    vertex_base: (V, 3) linear RGB in [0, 1], the clothing palette colour of each vertex's
        part (clothing_palettes). phase: (3,) radians of the cloth pattern (cloth_texture).
    vertex_parts: (V,) part index per vertex (BODY_PARTS). head_centre: (3,) metres,
        reference pose. hair: (3,) linear RGB.
    """

    vertex_base: np.ndarray
    phase: np.ndarray
    vertex_parts: np.ndarray
    head_centre: np.ndarray
    hair: np.ndarray

    @classmethod
    def of(
        cls, template: BodyTemplate, vertex_base: np.ndarray, phase: np.ndarray, person: int
    ) -> PersonLook:
        """The look of ``template`` (reference pose) with its palette colours and pattern
        phase; ``person`` (0, 1, ...) picks the hair colour."""
        head = template.vertices[template.vertex_parts == HEAD_PART]
        centre = 0.5 * (head.min(axis=0) + head.max(axis=0))
        return cls(
            np.asarray(vertex_base, dtype=np.float64),
            np.asarray(phase, dtype=np.float64),
            np.asarray(template.vertex_parts),
            centre,
            HAIR_COLOURS[person % len(HAIR_COLOURS)],
        )

    def albedo(self, points: np.ndarray, vertex: np.ndarray) -> np.ndarray:
        """(N, 3) linear RGB in [0, 1] at reference-pose points (N, 3) metres; vertex (N,):
        a vertex of the triangle each point lies on (its part and palette colour)."""
        out = np.clip(self.vertex_base[vertex] * cloth_texture(points, self.phase)[:, None], 0, 1)
        head = self.vertex_parts[vertex] == HEAD_PART
        if head.any():
            out[head] = self._head(points[head], out[head])
        return out

    def _head(self, points: np.ndarray, skin: np.ndarray) -> np.ndarray:
        p = points - self.head_centre
        azimuth = np.arctan2(p[:, 0], p[:, 1])
        radius = np.maximum(np.linalg.norm(p, axis=1), 1e-9)
        elevation = np.arcsin(np.clip(p[:, 2] / radius, -1.0, 1.0))
        out = skin.copy()
        hair = (elevation > HAIR_MIN_ELEVATION_RAD) | (
            (np.abs(azimuth) > HAIR_BACK_AZIMUTH_RAD) & (elevation > HAIR_BACK_MIN_ELEVATION_RAD)
        )
        out[hair] = self.hair
        for side in (-1.0, 1.0):
            da = azimuth - side * EYE_AZIMUTH_RAD
            r2 = da**2 + ((elevation - EYE_ELEVATION_RAD) / EYE_ELEVATION_STRETCH) ** 2
            out[r2 < EYE_WHITE_RADIUS_RAD**2] = EYE_WHITE_COLOUR
            out[r2 < EYE_RADIUS_RAD**2] = EYE_COLOUR
            brow = (np.abs(elevation - BROW_ELEVATION_RAD) < BROW_HALF_HEIGHT_RAD) & (
                np.abs(da) < BROW_HALF_WIDTH_RAD
            )
            out[brow] = self.hair
        mouth = (np.abs(elevation - MOUTH_ELEVATION_RAD) < MOUTH_HALF_HEIGHT_RAD) & (
            np.abs(azimuth) < MOUTH_HALF_WIDTH_RAD
        )
        out[mouth] = MOUTH_COLOUR
        return out

    def vertex_colours(self, reference: np.ndarray) -> np.ndarray:
        """(V, 3) the albedo at the reference vertices (V, 3): the template's COLOR_0."""
        return self.albedo(reference, np.arange(len(reference)))


def hit_points(
    camera: Camera,
    layers: RenderLayers,
    pixels: np.ndarray,
    posed: np.ndarray,
    reference: np.ndarray,
    faces: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The reference-surface points seen at ``pixels`` of a full-resolution render.

    pixels: (N, 2) int64 (row, column) where ``layers`` hit the mesh with vertices posed
    (V, 3) and reference (V, 3), metres, and faces (F, 3). Returns (points (N, 3) metres,
    reference pose; a vertex (N,) of each hit triangle).
    """
    rows, cols = pixels[:, 0], pixels[:, 1]
    face = faces[layers.face[rows, cols]]  # (N, 3)
    normalised = camera.pixels_to_normalized(np.stack([cols, rows], axis=1).astype(np.float64))
    depth = layers.depth[rows, cols].astype(np.float64)
    hit = camera.camera_to_world(np.column_stack([normalised * depth[:, None], depth]))
    # Barycentric coordinates of the hit in its posed triangle (least squares in the plane).
    a, e1, e2 = posed[face[:, 0]], posed[face[:, 1]] - posed[face[:, 0]], posed[face[:, 2]]
    e2 = e2 - a
    r = hit - a
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    r1, r2 = (r * e1).sum(1), (r * e2).sum(1)
    det = np.maximum(d11 * d22 - d12 * d12, 1e-24)
    u = np.clip((d22 * r1 - d12 * r2) / det, 0.0, 1.0)
    v = np.clip((d11 * r2 - d12 * r1) / det, 0.0, 1.0)
    ra = reference[face[:, 0]]
    points = (
        ra + u[:, None] * (reference[face[:, 1]] - ra) + v[:, None] * (reference[face[:, 2]] - ra)
    )
    return points, face[:, 0]
