"""Which model pixels the I_B term of eq. (8) leaves free because another person hides them.

The pose of each person is estimated on his own (Sec. 4.1.2), so a model pixel that lands on
another person's pixels must not always count as an error: "the explicit handling of
occlusions is necessary since the pose of each person is estimated individually". The paper
handles it through the projection: B_c(Theta) "encodes the body parts of all persons"
(Fig. 4(b)), so at a pixel where another person's model lies in front, the front-most part is
not this person's and I_B is 0 there; where this person's posed part lies in front, it is his
and counts. Three rules (``GlobalOptimisationSettings.occlusion``):

* ``labels``: a model pixel on the pixels labelled as another person (the set O of
  ``ViewObservation.occluded``) is free, whatever the depth;
* ``depth``: such a pixel is free only where another person's model is in front of the posed
  model there; where the posed surface would be in front, it costs g_B as background does;
* ``render``: every pixel where another person's model is in front is free, labelled or not,
  and none other (the paper's joint projection).

With the others' depth z_o (the nearest of their models along the pixel's ray, metres along
the optical axis; inf where none covers the pixel) and the depth z of this person's posed
front-most surface, a pixel not in the silhouette F that a visible part covers costs

    c_front = g_B        where z_o - margin >= z (this person in front, or no one there)
    c_behind             where z_o - margin <  z (another person in front)

with g_B = d(f) / Z_B, and c_behind = g_B off O (``depth``), 0 (``render``); ``labels`` has
c_front = c_behind = g_B off O. The others' models are their surfaces at frame t (the meshes
the tracker holds in ``PersonTracker.others``), rasterised once per frame on the energy's grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.render import RenderMesh
from worker.vision.render.raster import raster_layers

OcclusionRule = Literal["labels", "depth", "render"]
OCCLUSION_RULES: tuple[OcclusionRule, ...] = ("labels", "depth", "render")


class OcclusionError(ValueError):
    """Unknown rule or mismatched grids."""


def occluder_depth(
    cameras: Sequence[Camera],
    occluders: Sequence[RenderMesh],
    scale: float,
    rois: Sequence[tuple[int, int, int, int]],
    shapes: Sequence[tuple[int, int]],
    margin_m: float = 0.0,
) -> list[np.ndarray]:
    """The others' depth z_o - margin on every view's grid (z-buffer of ``raster_layers``).

    cameras: one per view; occluders: the other persons' RenderMeshes (vertices (V, 3) metres,
    world); scale, rois: the grid of each view (``Camera.pixel_grid(scale, roi)``), whose
    shape (H', W') must be ``shapes[c]``; margin_m: metres subtracted from the depth.
    Returns per view (H', W') float64 metres along the optical axis, inf where no occluder
    covers the grid pixel's centre.
    """
    if not occluders:
        return [np.full(shape, np.inf) for shape in shapes]
    layers = raster_layers(cameras, list(occluders), scale, list(rois))
    out = []
    for c, (lay, shape) in enumerate(zip(layers, shapes, strict=True)):
        if lay.shape != tuple(shape):
            raise OcclusionError(f"view {c}: occluder grid {lay.shape}, energy grid {shape}")
        out.append(lay.depth.astype(np.float64) - float(margin_m))
    return out


def covered_costs(
    rule: str,
    inside: np.ndarray,
    occluded: np.ndarray,
    g_b: np.ndarray,
    other_depth: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Cost of a grid pixel that a visible part covers, in front of and behind the others.

    rule: "labels", "depth" or "render" (module docstring). inside: (H', W') bool, F;
    occluded: (H', W') bool, O; g_b: (H', W') float64, d / Z_B (eq. (8)); other_depth:
    (H', W') float64 metres, ``occluder_depth`` (inf: no occluder).
    Returns (c_front, c_behind), (H', W') float64 each; they differ only where an occluder
    covers the pixel (elsewhere the posed model is always in front).
    """
    if rule not in OCCLUSION_RULES:
        raise OcclusionError(f"occlusion: expected one of {list(OCCLUSION_RULES)}, got {rule!r}")
    labelled = np.where(~inside & ~occluded, g_b, 0.0)
    if rule == "labels":
        return labelled, labelled
    front = np.where(~inside, g_b, 0.0)
    behind = labelled if rule == "depth" else np.zeros_like(front)
    return front, np.where(np.isfinite(other_depth), behind, front)
