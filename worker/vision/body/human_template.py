"""Troupe's parametric human template (foundation issue, "Templates (b)"): the 39-DoF
skeleton of ``human_skeleton`` (6 root + 33 joint DoF, like the paper's model, Sec. 6), the
closed surface of ``human_mesh``, bone-heat skinning weights (Baran & Popovic [51], as the paper
does after eq. (2)) cut continuously to four bones per vertex and a body-part label per vertex for the per-part appearance models
(Sec. 5.2, eq. (16)).

Part labels. Labelling every vertex by its nearest bone segment alone would give the sides of
the chest to the upper arms (in the A-pose the arm bone is nearer to them than the spine is) and
the lower neck to the head, so labels are assigned in two steps:

1. the body region (trunk + head, either arm, either leg) is that of the body solid nearest the
   vertex (``human_mesh.vertex_regions``), which puts the armpit and crotch creases where the
   limbs meet the trunk;
2. inside a limb, the part is that of the nearest bone segment of that limb (mapped through
   PART_OF_JOINT), with the foot below FOOT_BOUNDARY_REL above the ankle joint; inside the
   trunk, head above the neck joint, pelvis below the spine joint, torso between.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np

from worker.vision.body.bone_heat import bone_heat_weights
from worker.vision.body.human_mesh import (
    DEFAULT_TARGET_VERTICES,
    REGIONS,
    BodyShape,
    BodyShapeError,
    human_mesh,
)
from worker.vision.body.human_skeleton import BODY_PARTS, PART_OF_JOINT, human_skeleton
from worker.vision.body.skeleton import Skeleton
from worker.vision.body.template import BodyTemplate, TemplateError

__all__ = [
    "BodyShape",
    "BodyShapeError",
    "DEFAULT_PART_COLOR",
    "FOOT_BOUNDARY_REL",
    "MAX_INFLUENCES",
    "MIN_WEIGHT",
    "human_template",
    "label_parts",
    "limit_influences",
]

#: Bones kept per vertex in the skinning weights.
MAX_INFLUENCES = 4
#: Bone-heat weights up to this are dropped (``limit_influences``): diffusion leaves traces of
#: about 1e-5 on far bones (the left ankle's on the right foot), which would move a body part
#: by micrometres when an unrelated joint turns (dimensionless).
MIN_WEIGHT = 0.01
#: Height of the foot / shank boundary above the ankle joint centre, fraction of the stature
#: (1.75 m -> 17.5 mm: the top of the malleoli).
FOOT_BOUNDARY_REL = 0.01
#: Colour, RGB in [0, 1], of parts not named in ``colors``.
DEFAULT_PART_COLOR = (0.6, 0.6, 0.6)

_LIMB_JOINTS = {
    "arm_l": ("shoulder_l", "elbow_l", "wrist_l"),
    "arm_r": ("shoulder_r", "elbow_r", "wrist_r"),
    "leg_l": ("hip_l", "knee_l"),
    "leg_r": ("hip_r", "knee_r"),
}


def _nearest_segment(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(N,) index of the segment (M, 2, 3) nearest each point (N, 3), metres."""
    start, axis = segments[:, 0], segments[:, 1] - segments[:, 0]
    length_sq = np.einsum("md,md->m", axis, axis)
    rel = points[:, None, :] - start[None]
    t = np.einsum("nmd,md->nm", rel, axis) / np.where(length_sq > 0.0, length_sq, 1.0)
    t = np.clip(t, 0.0, 1.0)
    gap = rel - t[..., None] * axis[None]
    return np.argmin(np.einsum("nmd,nmd->nm", gap, gap), axis=1)


def label_parts(skeleton: Skeleton, vertices: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """Body part (index into BODY_PARTS) of every vertex; see the module docstring.

    skeleton: ``human_skeleton`` of the person (reference pose); vertices: (V, 3) float64
    metres, reference pose; regions: (V,) int64 index into human_mesh.REGIONS.
    Returns (V,) int64.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    regions = np.asarray(regions, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise TemplateError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    if regions.shape != (len(vertices),):
        raise TemplateError(f"regions: expected shape ({len(vertices)},), got {regions.shape}")
    part = {name: BODY_PARTS.index(name) for name in BODY_PARTS}
    z = vertices[:, 2]
    neck_tip = skeleton.joints[skeleton.index["neck"]].tip
    assert neck_tip is not None  # human_skeleton gives the neck a tip
    height = float(neck_tip[2])
    joint_z = {n: skeleton.positions[skeleton.index[n]][2] for n in ("neck", "spine")}
    out = np.full(len(vertices), part["torso"], dtype=np.int64)

    core = (regions == REGIONS.index("trunk")) | (regions == REGIONS.index("head"))
    out[core & (z >= joint_z["neck"])] = part["head"]
    out[core & (z < joint_z["spine"])] = part["pelvis"]

    segments = skeleton.bone_segments()
    for region, joints in _LIMB_JOINTS.items():
        mask = regions == REGIONS.index(region)
        index = [skeleton.index[j] for j in joints]
        nearest = _nearest_segment(vertices[mask], segments[index])
        out[mask] = np.array([part[PART_OF_JOINT[j]] for j in joints])[nearest]
        if region.startswith("leg"):
            side = region[-1]
            ankle_z = skeleton.positions[skeleton.index[f"ankle_{side}"]][2]
            foot = mask & (z < ankle_z + FOOT_BOUNDARY_REL * height)
            out[foot] = part[f"foot_{side}"]
    return out


def limit_influences(weights: np.ndarray, max_influences: int, min_weight: float) -> np.ndarray:
    """Continuous truncation of skinning weights to at most ``max_influences`` bones per row.

    weights: (V, M) float64, rows summing to 1. Each row is lowered by its threshold
    t = max(w_(k+1), min_weight), w_(k+1) the (max_influences + 1)-th largest weight, clipped
    at 0 and renormalised: w' = max(w - t, 0) / sum. Unlike keeping the k largest weights
    as they are, this is continuous over the surface (where the k-th and (k+1)-th bones swap
    rank both weights are 0), so posing leaves no crease along such swaps. A row left empty
    (k + 1 equal largest weights) keeps its first largest bone. Returns a new (V, M) array.
    """
    weights = np.asarray(weights, dtype=np.float64)
    if weights.ndim != 2:
        raise TemplateError(f"weights: expected shape (V, M), got {weights.shape}")
    threshold = np.full(len(weights), float(min_weight))
    if max_influences < weights.shape[1]:
        kth = np.partition(weights, -(max_influences + 1), axis=1)[:, -(max_influences + 1)]
        threshold = np.maximum(threshold, kth)
    out = np.maximum(weights - threshold[:, None], 0.0)
    empty = out.sum(axis=1) == 0.0
    out[empty, np.argmax(weights[empty], axis=1)] = 1.0
    return out / out.sum(axis=1, keepdims=True)


def _part_colors(vertex_parts: np.ndarray, colors: Mapping[str, Sequence[float] | np.ndarray]) -> np.ndarray:
    """(V, 3) float64 RGB in [0, 1] from a part -> colour mapping."""
    unknown = sorted(set(colors) - set(BODY_PARTS))
    if unknown:
        raise TemplateError(f"colors: unknown body parts {unknown}; expected among {BODY_PARTS}")
    table = np.tile(np.asarray(DEFAULT_PART_COLOR, dtype=np.float64), (len(BODY_PARTS), 1))
    for name, rgb_given in colors.items():
        rgb = np.asarray(rgb_given, dtype=np.float64)
        if rgb.shape != (3,) or not np.all((rgb >= 0.0) & (rgb <= 1.0)):
            raise TemplateError(
                f"colors[{name!r}]: expected 3 values in [0, 1], got {np.asarray(rgb).tolist()}"
            )
        table[BODY_PARTS.index(name)] = rgb
    return table[vertex_parts]


@functools.lru_cache(maxsize=16)
def _cached_parts(shape: BodyShape, target_vertices: int):
    """(vertices, faces, weights, vertex_parts), read-only, for one shape."""
    skeleton = human_skeleton(shape.height_m)
    mesh = human_mesh(shape, target_vertices)
    # All bones from the heat solve, then a continuous cut to MAX_INFLUENCES.
    weights = bone_heat_weights(
        mesh.vertices,
        mesh.faces,
        skeleton.bone_segments(),
        max_influences=skeleton.n_joints,
        as_dense=True,
    )
    weights = limit_influences(np.asarray(weights, dtype=np.float64), MAX_INFLUENCES, MIN_WEIGHT)
    parts = label_parts(skeleton, mesh.vertices, mesh.regions)
    arrays = (mesh.vertices, mesh.faces, weights, parts)
    for a in arrays:
        a.setflags(write=False)
    return arrays


def human_template(
    shape: BodyShape | None = None,
    name: str = "person",
    colors: Mapping[str, Sequence[float] | np.ndarray] | None = None,
    *,
    target_vertices: int = DEFAULT_TARGET_VERTICES,
) -> BodyTemplate:
    """The parametric human as a BodyTemplate, reference (A-) pose, feet on z = 0, facing +y.

    shape: size parameters (default BodyShape(): 1.75 m, average girth).
    name: template name. colors: optional part name -> RGB in [0, 1] (parts not named get
    DEFAULT_PART_COLOR); gives per-vertex ``colors`` (V, 3). target_vertices: approximate
    vertex count, 3000..10000.

    Returns a template with vertices (V, 3) metres, faces (F, 3) outward, weights (V, 18)
    bone heat with at most MAX_INFLUENCES non-zeros per row (``limit_influences``),
    vertex_parts into BODY_PARTS.
    Deterministic; built once per (shape, target_vertices) and copied.
    """
    shape = BodyShape() if shape is None else shape
    if not isinstance(shape, BodyShape):
        raise BodyShapeError(f"shape: expected a BodyShape, got {type(shape).__name__}")
    vertices, faces, weights, parts = _cached_parts(shape, int(target_vertices))
    return BodyTemplate(
        name=name,
        skeleton=human_skeleton(shape.height_m),
        vertices=vertices.copy(),
        faces=faces.copy(),
        weights=weights.copy(),
        part_names=BODY_PARTS,
        vertex_parts=parts.copy(),
        colors=None if colors is None else _part_colors(parts, colors),
        metadata={
            "generator": "troupe.human_template",
            "shape": {
                "height_m": shape.height_m,
                "girth": shape.girth,
                "torso_girth": shape.torso_girth,
                "arm_girth": shape.arm_girth,
                "leg_girth": shape.leg_girth,
            },
        },
    )
