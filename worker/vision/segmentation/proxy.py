"""Low-resolution render proxy of a body model, and batched linear blend skinning.

The shape prior renders n = 300 pose samples of every person into every view per frame (paper
Sec. 5.2.1) on a reduced grid. Building the ray-casting BVH dominates the cost of one sample for
a full 12k-triangle body, so the samples render a decimated copy of the surface: Open3D's quadric
decimation (Garland & Heckbert) of the template's reference mesh, each proxy vertex then snapped
to its nearest template vertex so that it is *that* vertex (same index into any surface of the
template, same skinning weights, same body part). Faces whose corners snap together are dropped.

Batched LBS (all samples at once) is written here: ``worker.vision.body.skinning`` poses one Theta
per call, and 300 calls cost more than the vectorised product below.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from worker.vision.body.template import BodyTemplate
from worker.vision.segmentation.state import SegmentationError, expect_shape

#: Bones kept per proxy vertex (the largest weights, renormalised).
PROXY_MAX_INFLUENCES = 4


@dataclass(frozen=True, eq=False)
class ProxyMesh:
    """A decimated body surface whose vertices are a subset of the template's.

    vertex_index: (V',) int64 index of each proxy vertex into the template's vertices.
    faces: (F', 3) int64 proxy vertex indices, counter-clockwise seen from outside.
    face_parts: (F',) int16 body part of each face (the part of its first vertex, as
        ``BodyTemplate.face_parts``).
    bones: (V', B) int64 bone indices, bone_weights: (V', B) float64, rows sum to 1.
    """

    vertex_index: np.ndarray
    faces: np.ndarray
    face_parts: np.ndarray
    bones: np.ndarray
    bone_weights: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.vertex_index.shape[0])

    def vertices_of(self, surface: np.ndarray) -> np.ndarray:
        """Proxy vertices (V', 3) of a full surface (V, 3) of the template."""
        return np.asarray(surface, dtype=np.float64)[self.vertex_index]


def _compact_weights(weights: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k largest weights per row (bone indices, renormalised weights)."""
    k = min(k, weights.shape[1])
    bones = np.argsort(-weights, axis=1)[:, :k]
    w = np.take_along_axis(weights, bones, axis=1)
    w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    return bones.astype(np.int64), w


def build_proxy(template: BodyTemplate, target_faces: int) -> ProxyMesh:
    """Decimate ``template`` to about ``target_faces`` triangles (0 or more than the template
    has: no decimation) with vertices snapped to template vertices (module docstring)."""
    vertices, faces = template.vertices, template.faces
    if 0 < target_faces < len(faces):
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces.astype(np.int32))
        )
        low = mesh.simplify_quadric_decimation(int(target_faces))
        _, snap = cKDTree(vertices).query(np.asarray(low.vertices))
        tri = snap[np.asarray(low.triangles, dtype=np.int64)]
        keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
        tri = tri[keep]
        index, inverse = np.unique(tri, return_inverse=True)
        proxy_faces = inverse.reshape(-1, 3).astype(np.int64)
    else:
        index = np.arange(len(vertices), dtype=np.int64)
        proxy_faces = faces.astype(np.int64)
    if len(proxy_faces) == 0:
        raise SegmentationError(f"template {template.name!r}: the render proxy has no faces")
    bones, weights = _compact_weights(template.weights[index], PROXY_MAX_INFLUENCES)
    parts = template.vertex_parts[index][proxy_faces[:, 0]].astype(np.int16)
    return ProxyMesh(index.astype(np.int64), proxy_faces, parts, bones, weights)


_CACHE: dict[tuple[int, int], tuple[weakref.ref, ProxyMesh]] = {}


def proxy_mesh(template: BodyTemplate, target_faces: int) -> ProxyMesh:
    """``build_proxy``, built once per live template object and face count."""
    key = (id(template), int(target_faces))
    found = _CACHE.get(key)
    if found is not None and found[0]() is template:
        return found[1]
    for stale in [k for k, (ref, _) in _CACHE.items() if ref() is None]:
        del _CACHE[stale]
    built = build_proxy(template, target_faces)
    _CACHE[key] = (weakref.ref(template), built)
    return built


def skin_lbs_batch(
    vertices: np.ndarray, bones: np.ndarray, bone_weights: np.ndarray, transforms: np.ndarray
) -> np.ndarray:
    """Linear blend skinning (eq. (1) with linear blending) of one mesh under N poses.

    vertices: (V, 3) float64, metres, the pose the transforms start from.
    bones, bone_weights: (V, B) bone indices and weights (rows sum to 1).
    transforms: (N, J, 4, 4) float64 rigid transforms per pose and bone.
    Returns (N, V, 3) float64, metres: sum_m alpha_{i,m} T_m V_i.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    transforms = np.asarray(transforms, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise expect_shape("skin_lbs_batch vertices", vertices.shape, "(V, 3)")
    if transforms.ndim != 4 or transforms.shape[2:] != (4, 4):
        raise expect_shape("skin_lbs_batch transforms", transforms.shape, "(N, J, 4, 4)")
    if bones.shape != bone_weights.shape or bones.shape[0] != vertices.shape[0]:
        raise expect_shape("skin_lbs_batch bones", bones.shape, f"({len(vertices)}, B)")
    n, j = transforms.shape[:2]
    if bones.size and (bones.min() < 0 or bones.max() >= j):
        raise SegmentationError(f"skin_lbs_batch: bone indices outside 0..{j - 1}")
    # Blend the transforms per vertex first, M_nv = sum_m alpha_vm T_nm: one (V, J) x (J, 12N)
    # matrix product (a quarter of the cost of gathering each vertex's bones per pose).
    dense = np.zeros((vertices.shape[0], j))
    np.add.at(dense, (np.arange(vertices.shape[0])[:, None], bones), bone_weights)
    rows = np.ascontiguousarray(np.moveaxis(transforms[:, :, :3, :], 1, 0)).reshape(j, -1)
    blended = (dense @ rows).reshape(vertices.shape[0], n, 3, 4)
    return np.einsum("vnab,vb->nva", blended[..., :3], vertices) + np.moveaxis(
        blended[..., 3], 0, 1
    )
