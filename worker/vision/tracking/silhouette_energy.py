"""Silhouette consistency energy E_S of paper eq. (7)-(8), evaluated for many poses at once.

For a pose Theta the body is skinned (eq. (1)) and ray-cast into every view c on a reduced
pixel grid (``Camera.pixel_grid(scale, roi)``) inside the person's region of interest
(``roi_margin_fraction``; None: the whole image, as the paper). With F
the person's silhouette, O the pixels occluded by others, d(f) the distance transform of F
(full-resolution pixels) and B(Theta) the projected body parts, every grid pixel i costs

    d_ci = I_F g_F + I_B g_B                                                    (eq. (8))
    I_F = [i in F and no body part of the person covers i],   g_F = lambda / Z_F
    I_B = [the front-most part at i was visible in the previous frame, i not in F, i not in O],
    g_B = d(f_i) / Z_B

(O: ``occlusion`` "labels", the pixels labelled as another person; with "depth" or "render"
a pixel counts as occluded only where another person's model, ``occluders``, lies in front of
the posed model: ``worker.vision.tracking.occlusion``.)

Z_F is the silhouette area and Z_B the area of the visible parts (both counted on the grid, so
E_S does not depend on the render scale); E_S = (1 / |C|) sum_c sum_i d_ci      (eq. (7)).
Z_B is measured once per frame, on the render of the reference pose, so that the energies of
all particles share one normaliser.

Speed (the particle optimiser asks for up to 300 poses x 15 iterations x 8 views per frame):

* a low-resolution copy of the template (``energy_mesh``: quadric decimation, ~1000 vertices,
  every vertex snapped to a template vertex so that it keeps that vertex's weights and part;
  ``mesh_vertices`` None renders the full template, as the paper);
* only the DoF being optimised move: the faces that no moving bone touches are rendered once
  per frame (the *static* layer, SceneRenderer) and each pose renders only its *moving* faces;
  E_S of a pose is the static energy plus the change its moving faces make;
* in a view where every part counts as visible (always for a single person) a pixel's cost
  depends only on whether the body covers it, so the moving faces' coverage of the grid is
  scan-converted for all poses at once (winding number of the outline of the camera-facing
  triangles, ``_raster_delta``): no ray is cast, except at the pixels whose cost depends on
  the depth of the posed surface against the others' (occlusion "depth" / "render");
* elsewhere (parts hidden in the previous frame need the front-most part, i.e. depth) rays are
  cast, only at grid pixels inside the projected boxes of small face clusters and only where a
  moving face can change the cost; all poses of a batch go into ONE Embree scene, each copy
  shifted to its own cell of a lattice wide enough that a ray cast from a shifted camera meets
  no other copy before its own (hits on another copy are rejected).

Batched dual-quaternion skinning (all poses at once) is written here by hand:
``worker.vision.body.skinning`` poses one Theta per call, which costs more than the rest of E_S for
300 poses of a low-resolution mesh.
"""

from __future__ import annotations

import weakref
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from worker.vision.body.dual_quaternion import matrices_to_dual_quaternions
from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.cameras import Camera, distort_normalized
from worker.vision.render import (
    RayCache,
    RenderLayers,
    RenderMesh,
    SceneRenderer,
    region_of_interest,
)
from worker.vision.tracking.observations import ViewObservation
from worker.vision.tracking.occlusion import covered_costs, occluder_depth
from worker.vision.tracking.settings import GlobalOptimisationSettings

DEFAULT_LAMBDA_F = GlobalOptimisationSettings().lambda_f
"""lambda of g_F = lambda / Z_F, eq. (8), dimensionless (paper: 80)."""

DEFAULT_RENDER_SCALE = GlobalOptimisationSettings().render_scale
"""Resolution of the E_S renders, fraction of full resolution."""

DEFAULT_ENERGY_MESH_VERTICES = GlobalOptimisationSettings().energy_mesh_vertices
"""Vertices of the low-resolution energy mesh (``energy_mesh``; setting
``global.energy_mesh_vertices``, 1000); None there keeps the template.
At 1000 vertices the decimated silhouette differs from the full one along a band of about one
full-resolution pixel at 1000 x 1000 (see tests/test_global_optimisation.py)."""

ROI_MARGIN_FRACTION = GlobalOptimisationSettings().roi_margin_fraction
"""Margin of the region of interest around the silhouette and the projected reference and
predicted bodies, fraction of that box's larger side (setting ``global.roi_margin_fraction``,
0.25; moving parts outside the region are not seen by E_S, so it must hold every pose the
optimiser tries); None: the whole image."""

ROI_MIN_MARGIN_PX = 8
"""Smallest region-of-interest margin, full-resolution pixels."""

BOX_PAD_PX = 0.05
"""Grid pixels added on every side of the box of a face cluster's projected vertices: covers
float32 rounding of the rays at the box border and lens distortion bowing the short edges of
a low-resolution triangle (both far below 0.05 grid pixels)."""

FACES_PER_CLUSTER = 24
"""Faces per cluster whose projected box bounds the rays cast (``face_clusters``): smaller
clusters hug the body more tightly (fewer rays) but cost more boxes per pose and view."""

GRID_COVER_FRACTION = 0.5
"""A grid pixel is in the silhouette (or occluded) when at least this fraction of the
full-resolution pixels it covers are (area resampling, cv2.INTER_AREA)."""

SKIN_CHUNK_ELEMENTS = 2**23
"""Poses skinned per batch are bounded so that the dense signed weights (poses x V x J
float64) stay below this many entries (64 MB)."""

RAYS_PER_CAST = 2**20
"""Largest number of rays in one Open3D ``cast_rays`` call (bounds the memory per call)."""

LATTICE_MARGIN_M = 1.0
"""Extra spacing between two pose copies in the batch scene, metres."""

VISIBLE_PART_MIN_PIXELS = 1
"""Front-most pixels a part needs in a render to count as visible (``visible_parts_from_layers``)."""

_INVALID_ID = int(o3d.t.geometry.RaycastingScene.INVALID_ID)


class SilhouetteEnergyError(ValueError):
    """Bad shape or value handed to the silhouette energy."""


def _shape_error(name: str, actual: tuple[int, ...], expected: str) -> SilhouetteEnergyError:
    return SilhouetteEnergyError(f"{name}: expected shape {expected}, got {tuple(actual)}")


# --------------------------------------------------------------------------- energy mesh
@dataclass(frozen=True, eq=False)
class EnergyMesh:
    """The (low-resolution) surface E_S renders.

    vertices: (V', 3) float64, metres, world frame, reference pose.
    faces: (F', 3) int64, counter-clockwise seen from outside.
    source: (V',) int64 template vertex each vertex sits on (so a refined template surface
        ``surface[source]`` carries over).
    bones: (V', K) int64 bone indices per vertex, largest weight first.
    bone_weights: (V', K) float64 matching weights (rows sum to 1, zero padded).
    face_parts: (F',) int16 body part (index into the template's part_names) of every face.
    """

    vertices: np.ndarray
    faces: np.ndarray
    source: np.ndarray
    bones: np.ndarray
    bone_weights: np.ndarray
    face_parts: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])


def _compact_weights(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V, J) dense weights -> (V, K) bone indices (largest first) and weights, K = max nnz."""
    k = max(1, int(np.count_nonzero(weights > 0.0, axis=1).max(initial=1)))
    order = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    values = np.take_along_axis(weights, order, axis=1)
    return order.astype(np.int64), values


def build_energy_mesh(
    template: BodyTemplate, target_vertices: int | None = DEFAULT_ENERGY_MESH_VERTICES
) -> EnergyMesh:
    """Decimate the template for E_S (Open3D quadric decimation, Garland & Heckbert).

    target_vertices: about this many vertices (2x as many triangles); None or more than the
    template has: the template mesh itself. Decimated vertices are snapped to their nearest
    template vertex and take its weights and part; faces that snapping collapses are dropped.
    """
    weights = np.asarray(template.weights, dtype=np.float64)
    vertex_parts = np.asarray(template.vertex_parts, dtype=np.int64)
    if target_vertices is None or target_vertices >= template.n_vertices:
        source = np.arange(template.n_vertices)
        faces = template.faces.copy()
    else:
        if target_vertices < 4:
            raise SilhouetteEnergyError(f"target_vertices: need >= 4, got {target_vertices}")
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(template.vertices),
            o3d.utility.Vector3iVector(template.faces.astype(np.int32)),
        )
        low = mesh.simplify_quadric_decimation(target_number_of_triangles=2 * int(target_vertices))
        low_vertices = np.asarray(low.vertices)
        low_faces = np.asarray(low.triangles, dtype=np.int64)
        _, nearest = cKDTree(template.vertices).query(low_vertices)
        snapped = np.asarray(nearest, dtype=np.int64)[low_faces]
        keep = (
            (snapped[:, 0] != snapped[:, 1])
            & (snapped[:, 1] != snapped[:, 2])
            & (snapped[:, 0] != snapped[:, 2])
        )
        source, faces = np.unique(snapped[keep], return_inverse=True)
        faces = faces.reshape(-1, 3).astype(np.int64)
    bones, bone_weights = _compact_weights(weights[source])
    face_parts = vertex_parts[source][faces[:, 0]].astype(np.int16)
    return EnergyMesh(
        vertices=template.vertices[source].copy(),
        faces=faces,
        source=source.astype(np.int64),
        bones=bones,
        bone_weights=bone_weights,
        face_parts=face_parts,
    )


_MESH_CACHE: dict[tuple[int, int | None], tuple[weakref.ref, EnergyMesh]] = {}


def energy_mesh(
    template: BodyTemplate, target_vertices: int | None = DEFAULT_ENERGY_MESH_VERTICES
) -> EnergyMesh:
    """``build_energy_mesh``, built once per live template object and vertex count."""
    key = (id(template), target_vertices)
    found = _MESH_CACHE.get(key)
    if found is not None and found[0]() is template:
        return found[1]
    for stale in [k for k, (ref, _) in _MESH_CACHE.items() if ref() is None]:
        del _MESH_CACHE[stale]
    built = build_energy_mesh(template, target_vertices)
    _MESH_CACHE[key] = (weakref.ref(template), built)
    return built


# --------------------------------------------------------------------------- batched skinning
def skin_batch(
    vertices: np.ndarray,
    bones: np.ndarray,
    bone_weights: np.ndarray,
    transforms: np.ndarray,
    method: str = "dqs",
) -> np.ndarray:
    """Blend skinning (eq. (1)) of one mesh under N poses at once.

    vertices: (V, 3) float64, metres, rest pose. bones, bone_weights: (V, K) bone indices,
    distinct within a row, and weights (``_compact_weights``; bone 0 of a row is its largest,
    padding has weight 0). transforms: (N, J, 4, 4)
    float64 skinning matrices. method: "dqs" (Kavan et al. [50] DLB, signs relative to each
    vertex's largest bone, as ``worker.vision.body.skinning.dual_quaternion_skinning``) or "lbs".
    Returns (N, V, 3) float64, metres.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    transforms = np.asarray(transforms, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise _shape_error("skin_batch vertices", vertices.shape, "(V, 3)")
    if transforms.ndim != 4 or transforms.shape[2:] != (4, 4):
        raise _shape_error("skin_batch transforms", transforms.shape, "(N, J, 4, 4)")
    if bones.shape != bone_weights.shape or bones.shape[:1] != vertices.shape[:1]:
        raise _shape_error("skin_batch bones", bones.shape, f"({len(vertices)}, K)")
    n, j = transforms.shape[:2]
    if method == "lbs":
        blended = np.einsum("vk,nvkab->nvab", bone_weights, transforms[:, bones, :3, :])
        return np.einsum("nvab,vb->nva", blended[..., :3], vertices) + blended[..., 3]
    if method != "dqs":
        raise SilhouetteEnergyError(f"method: expected 'dqs' or 'lbs', got {method!r}")
    if n * len(vertices) * j > SKIN_CHUNK_ELEMENTS and n > 1:  # bound the dense weights
        step = max(1, SKIN_CHUNK_ELEMENTS // (len(vertices) * j))
        return np.concatenate(
            [
                skin_batch(vertices, bones, bone_weights, transforms[k : k + step], method)
                for k in range(0, n, step)
            ]
        )
    dq = matrices_to_dual_quaternions(transforms.reshape(-1, 4, 4)).reshape(n, j, 8)
    # Hemisphere signs s_{i,m} = sign <q0_m, q0_{m*(i)}> from the (N, J, J) Gram matrices of
    # the rotation parts, then the blend as one batched product with signed dense weights.
    gram = np.einsum("njc,nkc->njk", dq[..., :4], dq[..., :4])
    sign = np.where(gram[:, bones[:, :1], bones] >= 0.0, 1.0, -1.0)  # (N, V, K)
    signed = np.zeros((n, len(vertices), j))
    rows = np.broadcast_to(np.arange(len(vertices))[:, None], bones.shape)
    signed[:, rows, bones] = sign * bone_weights  # the K bones of a row are distinct
    blend = np.moveaxis(np.matmul(signed, dq), -1, 0)  # (8, N, V)
    w0, x0, y0, z0, we, xe, ye, ze = np.ascontiguousarray(blend)
    inv = 1.0 / np.sqrt(w0 * w0 + x0 * x0 + y0 * y0 + z0 * z0)
    w0, x0, y0, z0, we, xe, ye, ze = (a * inv for a in (w0, x0, y0, z0, we, xe, ye, ze))
    # Translation t = 2 vec(q_eps q0*) = 2 (w0 v_eps - w_eps v0 + v0 x v_eps); the vertex is
    # rotated by p' = p + 2 w0 (v0 x p) + 2 v0 x (v0 x p). Written per component: np.cross on
    # (N, V, 3) arrays costs several times more.
    px, py, pz = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    cx, cy, cz = y0 * pz - z0 * py, z0 * px - x0 * pz, x0 * py - y0 * px
    out = np.empty((n, len(vertices), 3))
    out[..., 0] = px + 2.0 * (w0 * cx + y0 * cz - z0 * cy + w0 * xe - we * x0 + y0 * ze - z0 * ye)
    out[..., 1] = py + 2.0 * (w0 * cy + z0 * cx - x0 * cz + w0 * ye - we * y0 + z0 * xe - x0 * ze)
    out[..., 2] = pz + 2.0 * (w0 * cz + x0 * cy - y0 * cx + w0 * ze - we * z0 + x0 * ye - y0 * xe)
    return out


def face_clusters(
    faces: np.ndarray, vertices: np.ndarray, face_bone: np.ndarray, per_cluster: int
) -> np.ndarray:
    """Group faces into compact clusters that move nearly rigidly: per bone, slabs of at most
    ``per_cluster`` faces along the principal axis of the bone's face centroids.

    faces: (F, 3) int vertex indices; vertices: (V, 3) metres (reference pose); face_bone:
    (F,) bone of each face. Returns (G, L) int64: the vertex indices of each cluster, rows
    padded by repeating their first index.
    """
    groups = []
    centroids = vertices[faces].mean(axis=1)
    for bone in np.unique(face_bone):
        members = np.flatnonzero(face_bone == bone)
        centred = centroids[members] - centroids[members].mean(axis=0)
        axis = (
            np.linalg.svd(centred, full_matrices=False)[2][0] if members.size > 1 else np.zeros(3)
        )
        order = members[np.argsort(centred @ axis, kind="stable")]
        for chunk in np.array_split(order, int(np.ceil(members.size / per_cluster))):
            groups.append(np.unique(faces[chunk]))
    width = max(len(v) for v in groups)
    out = np.empty((len(groups), width), dtype=np.int64)
    for row, ids in zip(out, groups, strict=True):
        row[:] = ids[0]
        row[: len(ids)] = ids
    return out


def paired_half_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges of a triangle list, split into opposite pairs and the rest.

    faces: (F, 3) int. Half-edge 3 f + k runs from faces[f, k] to faces[f, (k + 1) % 3].
    Returns (pairs (P, 2) int64: half-edges h, h' with h' = reverse of h, each edge shared by
    exactly these two faces; solos (S,) int64: every other half-edge, e.g. on the border of
    a sub-mesh or at a non-manifold edge).
    """
    faces = np.asarray(faces, dtype=np.int64)
    n_vertices = int(faces.max(initial=-1)) + 1
    src = faces.reshape(-1)
    dst = np.roll(faces, -1, axis=1).reshape(-1)
    forward = src * n_vertices + dst
    reverse = dst * n_vertices + src
    keys, counts = np.unique(forward, return_counts=True)
    single = keys[counts == 1]
    pos = np.searchsorted(keys, reverse)
    pos = np.minimum(pos, keys.size - 1)
    has_twin = (keys[pos] == reverse) & np.isin(forward, single) & np.isin(reverse, single)
    order = np.argsort(forward)
    # clipped: a border half-edge's reverse may sort past every key (has_twin is False there)
    twin = order[np.minimum(np.searchsorted(forward[order], reverse), src.size - 1)]
    first = np.flatnonzero(has_twin & (np.arange(src.size) < twin))
    pairs = np.stack([first, twin[first]], axis=1)
    solos = np.flatnonzero(~has_twin)
    return pairs, solos


# --------------------------------------------------------------------------- visibility
def visible_parts_from_layers(
    layers: RenderLayers,
    person_id: int,
    n_parts: int,
    alone: RenderLayers | None = None,
    min_pixels: int = VISIBLE_PART_MIN_PIXELS,
) -> frozenset[int]:
    """The "visible in the previous frame" part set of eq. (8) for one view.

    layers: render of all persons at the previous frame's poses. person_id: the person.
    n_parts: number of body parts of the person's template (part ids 0..n_parts-1).
    alone: optional render of this person alone at the same pose and grid. Without it, the
    parts front-most in at least ``min_pixels`` pixels of ``layers``; with it, every part
    except those that other persons hide (front-most somewhere when alone, nowhere in
    ``layers``), so that a part the person hides behind itself still counts as visible
    (the paper's rule is there for occlusions between persons, Sec. 4.1.2).
    Returns frozenset of part ids.
    """

    def front_parts(render: RenderLayers) -> set[int]:
        mine = render.part[render.person == person_id]
        ids, counts = np.unique(mine[mine >= 0], return_counts=True)
        return {int(i) for i in ids[counts >= min_pixels]}

    seen = front_parts(layers)
    if alone is None:
        return frozenset(seen)
    if alone.shape != layers.shape:
        raise _shape_error("visible_parts_from_layers alone", alone.shape, str(layers.shape))
    hidden = front_parts(alone) - seen
    return frozenset(set(range(int(n_parts))) - hidden)


def moving_joints(skeleton: Skeleton, dof_indices: np.ndarray) -> np.ndarray:
    """(J,) bool: joints whose transform T_m(Theta) depends on any DoF of ``dof_indices``
    (the owner of each DoF and all its descendants; the root twist moves every joint)."""
    dof_indices = np.asarray(dof_indices, dtype=np.int64).reshape(-1)
    moving = np.zeros(skeleton.n_joints, dtype=bool)
    if np.any(dof_indices < ROOT_DOF):
        moving[:] = True
        return moving
    owners = set(int(j) for j in skeleton.dof_joint[dof_indices - ROOT_DOF])
    for joint in range(skeleton.n_joints):
        if owners.intersection(skeleton.chain(joint)):
            moving[joint] = True
    return moving


# --------------------------------------------------------------------------- the energy
def _grid_average(image: np.ndarray, roi: tuple[int, int, int, int], shape: tuple[int, int]):
    """Area average of a full-resolution map over the reduced grid of ``roi`` (the blocks of
    ``Camera.pixel_grid``): (H', W') float32."""
    x0, y0, x1, y1 = roi
    crop = np.ascontiguousarray(image[y0:y1, x0:x1], dtype=np.float32)
    if crop.shape == shape:
        return crop
    return cv2.resize(crop, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)


def _grid_coordinates(view: _View, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous grid coordinates of world points in one view: grid pixel (i, j) is centred
    at (j, i) (``Camera.pixel_grid``: centre of column j at x0 - 0.5 + (j + 0.5) sx).

    points: (M, 3) float64, metres, world. Returns (gx (M,), gy (M,), depth (M,) metres).
    Same projection as ``Camera.project_with_depth`` (and the same ``distort_normalized``), but
    the rotation is written out per component: numpy's BLAS product of a tall (M, 3) by a
    (3, 3) matrix, which ``Camera.world_to_camera`` does, was measured at 6-126 ms for 300k
    points here (OpenBLAS threads competing with Open3D's on 2 cores), the components at a
    steady 4 ms.
    """
    camera = view.camera
    R, t = camera.R, camera.t
    px, py, pz = points[:, 0], points[:, 1], points[:, 2]
    depth = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
    (fx, skew, cx), (_, fy, cy) = camera.K[0], camera.K[1]
    x0, y0, _, _ = view.roi
    sx, sy = view.cell
    # Points at depth 0 give inf / NaN coordinates, which callers treat as "behind".
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / depth
        x = (R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]) * inv
        y = (R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]) * inv
        if np.any(camera.dist != 0.0):
            xy = distort_normalized(np.stack([x, y], axis=1), camera.dist)
            x, y = xy[:, 0], xy[:, 1]
        gx = (fx * x + skew * y + cx - x0 + 0.5) / sx - 0.5
        gy = (fy * y + cy - y0 + 0.5) / sy - 0.5
    return gx, gy, depth


def _grow_box(box, other):
    if box is None:
        return other
    if other is None:
        return box
    return (
        min(box[0], other[0]),
        min(box[1], other[1]),
        max(box[2], other[2]),
        max(box[3], other[3]),
    )


def _check_views(
    observations: list[ViewObservation], visible_parts: Sequence[Collection[int]] | None
) -> int:
    """At least one view, and one visible-part set per view when given. Returns C."""
    if not observations:
        raise SilhouetteEnergyError("observations: need at least one view")
    n_views = len(observations)
    if visible_parts is not None and len(visible_parts) != n_views:
        raise SilhouetteEnergyError(f"visible_parts: {len(visible_parts)} sets for {n_views} views")
    return n_views


def _regions_of_interest(
    observations: list[ViewObservation],
    bodies: list[np.ndarray],
    faces: np.ndarray,
    roi_margin_fraction: float | None,
) -> list[tuple[int, int, int, int]]:
    """Per-view region of interest (x0, y0, x1, y1), full-resolution pixels: the box of the
    silhouette and the projected bodies (the reference pose, and the prediction when given;
    each (V', 3) metres, world) grown by ``roi_margin_fraction`` of its larger side (at least
    ROI_MIN_MARGIN_PX) and clipped to the image; None: the whole image, as the paper."""
    boxes: list[tuple[int, int, int, int]] = [(0, 0, 0, 0)] * len(observations)  # all set below
    for c, obs in enumerate(observations):
        cam = obs.camera
        if obs.silhouette.shape != (cam.height, cam.width):
            raise _shape_error(
                f"observations[{c}].silhouette",
                obs.silhouette.shape,
                f"({cam.height}, {cam.width})",
            )
        box = None
        for vertices in bodies:
            box = _grow_box(box, region_of_interest(cam, [RenderMesh(vertices, faces, 1)], 0))
        ys, xs = np.nonzero(obs.silhouette)
        if ys.size:
            box = _grow_box(
                box, (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
            )
        if box is None or roi_margin_fraction is None:  # None: the whole image
            boxes[c] = (0, 0, cam.width, cam.height)
            continue
        margin = max(ROI_MIN_MARGIN_PX, roi_margin_fraction * max(box[2] - box[0], box[3] - box[1]))
        m = int(np.ceil(margin))
        boxes[c] = (
            max(0, box[0] - m),
            max(0, box[1] - m),
            min(cam.width, box[2] + m),
            min(cam.height, box[3] + m),
        )
    return boxes


def _visible_table(
    visible_parts: Sequence[Collection[int]] | None, n_views: int, n_parts: int
) -> np.ndarray:
    """(C, n_parts) bool: part p counts as visible in view c (eq. (8)'s "visible in the
    previous frame"); None: every part in every view."""
    visible = np.ones((n_views, n_parts), dtype=bool)
    if visible_parts is not None:
        visible[:] = False
        for c, parts in enumerate(visible_parts):
            ids = np.asarray(sorted(int(p) for p in parts), dtype=np.int64)
            if ids.size and (ids.min() < 0 or ids.max() >= n_parts):
                raise SilhouetteEnergyError(
                    f"visible_parts[{c}]: part ids must be in 0..{n_parts - 1}, got {ids}"
                )
            visible[c, ids] = True
    return visible


def _grid_observation(
    c: int, obs: ViewObservation, box: tuple[int, int, int, int], shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observation of view c on its reduced grid (area resampling of the region of
    interest ``box``): inside F (H', W') bool, occluded O (H', W') bool, and the distance
    transform d of F (H', W') float64, full-resolution pixels (eq. (8))."""
    inside = _grid_average(obs.silhouette, box, shape) >= GRID_COVER_FRACTION
    if obs.occluded is not None:
        if obs.occluded.shape != obs.silhouette.shape:
            raise _shape_error(
                f"observations[{c}].occluded", obs.occluded.shape, str(obs.silhouette.shape)
            )
        occluded = _grid_average(obs.occluded, box, shape) >= GRID_COVER_FRACTION
    else:
        occluded = np.zeros(shape, dtype=bool)
    distance = _grid_average(obs.distance, box, shape).astype(np.float64)
    return inside, occluded, distance


def _face_planes(
    posed: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Face normals n = (X1 - X0) x (X2 - X0) and n . X0 of every pose's moving faces.

    posed: (N, Vm, 3) metres; faces: (Fm, 3) int64. Returns (nx, ny, nz, offset), (N, Fm)
    each (m^2 and m^3), written per component.
    """
    x, y, z = (np.ascontiguousarray(posed[..., k]) for k in range(3))
    (ax, ay, az), (bx, by, bz) = (
        (
            x[:, faces[:, i]] - x[:, faces[:, 0]],
            y[:, faces[:, i]] - y[:, faces[:, 0]],
            z[:, faces[:, i]] - z[:, faces[:, 0]],
        )
        for i in (1, 2)
    )
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    offset = nx * x[:, faces[:, 0]] + ny * y[:, faces[:, 0]] + nz * z[:, faces[:, 0]]
    return nx, ny, nz, offset


def _winding_coverage(
    gx: np.ndarray,
    gy: np.ndarray,
    good: np.ndarray,
    pose_k: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    shape: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Grid pixel centres inside the outline (non-zero winding number), one canvas per pose.

    gx, gy: (N, Vm) grid coordinates of the moving vertices; good: (K,) the poses rasterised;
    pose_k: (E,) index into good of each outline half-edge, running from vertex src (E,) to
    dst (E,); shape: the grid (H', W'). Returns (covered (K, ch, cw) bool on each pose's
    canvas, whose top-left grid pixel is (oi (K,), oj (K,))), or None when no edge crosses a
    row centre.
    """
    h, w = shape
    row_of = good[pose_k]
    xa, ya = gx[row_of, src], gy[row_of, src]
    xb, yb = gx[row_of, dst], gy[row_of, dst]
    # Per pose a canvas over the box of its projected vertices (clipped to the grid).
    oi = np.clip(np.ceil(gy[good].min(axis=1)), 0, h).astype(np.int64)
    oj = np.clip(np.floor(gx[good].min(axis=1)), 0, w).astype(np.int64)
    top = np.clip(np.ceil(gy[good].max(axis=1)), 0, h).astype(np.int64)
    right = np.clip(np.floor(gx[good].max(axis=1)) + 1, 0, w).astype(np.int64)
    ch = max(int((top - oi).max()), 1)
    cw = max(int((right - oj).max()), 1)
    # Rows r (grid row centres) crossed by the edge: min(ya, yb) <= r < max(ya, yb).
    r_lo = np.clip(np.ceil(np.minimum(ya, yb)), oi[pose_k], oi[pose_k] + ch).astype(np.int64)
    r_hi = np.clip(np.ceil(np.maximum(ya, yb)), oi[pose_k], oi[pose_k] + ch).astype(np.int64)
    count = r_hi - r_lo
    live = np.flatnonzero(count > 0)
    if live.size == 0:
        return None
    reps = count[live]
    edge = np.repeat(live, reps)
    r = r_lo[edge] + (np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps))
    t = (r - ya[edge]) / (yb[edge] - ya[edge])
    x = xa[edge] + t * (xb[edge] - xa[edge])
    # Pixel centres j > x lie right of the crossing: the crossing adds at floor(x) + 1.
    col = np.clip(np.floor(x) + 1 - oj[pose_k[edge]], 0, cw).astype(np.int64)
    sign = np.where(yb[edge] > ya[edge], 1, -1).astype(np.int16)
    k = pose_k[edge]
    canvas = np.zeros((good.size, ch, cw + 1), dtype=np.int16)
    np.add.at(canvas, (k, r - oi[k], col), sign)
    covered = canvas.cumsum(axis=2, dtype=np.int16)[:, :, :cw] != 0
    return covered, oi, oj


def _covered_sum(
    delta_map: np.ndarray, covered: np.ndarray, oi: np.ndarray, oj: np.ndarray
) -> np.ndarray:
    """Sum of the per-pixel cost change delta_map (H', W') over each pose's covered pixels
    (covered (K, ch, cw) bool at grid offset (oi (K,), oj (K,))). Returns (K,) float64."""
    h, w = delta_map.shape
    ch, cw = covered.shape[1:]
    padded = np.zeros((h + ch, w + cw))
    padded[:h, :w] = delta_map
    blocks = np.lib.stride_tricks.sliding_window_view(padded, (ch, cw))[oi, oj]
    return np.einsum("kij,kij->k", covered, blocks)


@dataclass(eq=False)
class _View:
    """Per-view grid data, flattened row-major; ``offset`` into the concatenated arrays."""

    camera: Camera
    roi: tuple[int, int, int, int]
    shape: tuple[int, int]
    offset: int
    cell: tuple[float, float]  # full-res pixels per grid pixel (x, y)
    z_f: int
    z_b: int

    @property
    def size(self) -> int:
        """Grid pixels of the view, H' W'."""
        return self.shape[0] * self.shape[1]


class SilhouetteEnergy:
    """E_S of eq. (7)-(8) of one person in one frame, for batches of poses.

    template: the person's BodyTemplate (its skeleton poses the energy mesh).
    observations: one ViewObservation per camera (silhouette F_c, distance d, occluded).
    visible_parts: per view, the part ids (into ``template.part_names``) visible in the
        previous frame (``visible_parts_from_layers``); None: every part visible in every view
        (a single person).
    theta_reference: (D,) the pose whose non-moving DoF all evaluated poses share (the local
        optimum); it also gives the region of interest and Z_B.
    moving_dofs: (h,) indices into Theta that vary between poses; None: all of them.
    theta_prediction: (D,) optional second pose the region of interest must hold.
    lambda_f: lambda of g_F. render_scale: grid resolution, fraction of full.
    roi_margin_fraction: margin of the per-view region of interest, fraction of the larger
        side of the box of silhouette and projected bodies; None: the whole image.
    mesh: the surface to render (default ``energy_mesh(template, mesh_vertices)``;
        mesh_vertices None: the full template); surface: (V, 3) metres,
        an optional reference-pose template surface to use instead of template.vertices
        (e.g. the refined surface carried from the previous frame).
    method: "dqs" or "lbs" skinning. nthreads: Open3D ray-casting threads (0 = all cores).
    rasterise: scan-convert coverage where every part is visible (False: always ray cast;
        both give the same energy up to pixel centres lying on a projected edge).
    occluders: the other persons' RenderMeshes (their surfaces at frame t, metres, world),
        rasterised once here; used by occlusion "depth" and "render".
    occlusion: which model pixels I_B leaves free as occluded, "labels" (O), "depth" or
        "render" (``worker.vision.tracking.occlusion``). occlusion_depth_margin_m: metres
        another person's model may lie behind the posed model and still count as in front.

    Call with thetas (N, D) -> (N,) float64 energies; ``per_view`` gives (N, C).
    ``rays_cast`` and ``cells_rasterised`` count the work done so far (for benchmarks).
    ``rois`` are the per-view regions of interest (x0, y0, x1, y1), full-resolution pixels.
    """

    def __init__(
        self,
        template: BodyTemplate,
        observations: Sequence[ViewObservation],
        visible_parts: Sequence[Collection[int]] | None = None,
        *,
        theta_reference: np.ndarray,
        moving_dofs: np.ndarray | Sequence[int] | None = None,
        theta_prediction: np.ndarray | None = None,
        lambda_f: float = DEFAULT_LAMBDA_F,
        render_scale: float = DEFAULT_RENDER_SCALE,
        roi_margin_fraction: float | None = ROI_MARGIN_FRACTION,
        mesh: EnergyMesh | None = None,
        mesh_vertices: int | None = DEFAULT_ENERGY_MESH_VERTICES,
        surface: np.ndarray | None = None,
        method: str = "dqs",
        nthreads: int = 0,
        rasterise: bool = True,
        occluders: Sequence[RenderMesh] = (),
        occlusion: str = "labels",
        occlusion_depth_margin_m: float = 0.0,
    ) -> None:
        skeleton = template.skeleton
        self.skeleton = skeleton
        self.method = method
        self.nthreads = int(nthreads)
        self.lambda_f = float(lambda_f)
        self.render_scale = float(render_scale)
        self.rays_cast = 0
        self.cells_rasterised = 0
        observations = list(observations)
        n_views = _check_views(observations, visible_parts)
        theta_reference = self._check_theta(theta_reference, "theta_reference").reshape(-1)
        self.theta_reference = theta_reference.copy()
        self._set_moving_dofs(moving_dofs)
        n_parts = self._set_mesh(template, mesh, mesh_vertices, surface)
        static_faces, static_parts = self._split_static_moving()
        mesh = self._mesh

        posed_reference = self._pose(theta_reference[None], np.arange(mesh.n_vertices))[0]
        bodies = [posed_reference]
        if theta_prediction is not None:
            theta_prediction = self._check_theta(theta_prediction, "theta_prediction")
            bodies.append(
                self._pose(theta_prediction.reshape(1, -1), np.arange(mesh.n_vertices))[0]
            )
        boxes = _regions_of_interest(observations, bodies, mesh.faces, roi_margin_fraction)
        cameras = [obs.camera for obs in observations]
        self.rois = boxes
        self._ray_cache = RayCache()
        full_layers, static_layers = self._render_reference(
            cameras, boxes, posed_reference, static_faces, static_parts
        )
        self._visible = _visible_table(visible_parts, n_views, n_parts)
        self.occlusion = occlusion
        other_depth = (
            occluder_depth(
                cameras,
                occluders,
                self.render_scale,
                boxes,
                [lay.shape for lay in full_layers],
                occlusion_depth_margin_m,
            )
            if occlusion != "labels"
            else [np.full(lay.shape, np.inf) for lay in full_layers]
        )
        self._build_grids(observations, full_layers, static_layers, boxes, other_depth)
        # Views where every part counts as visible: there the cost of a pixel depends only on
        # whether the body covers it, so moving coverage is rasterised instead of ray cast
        # (but for the pixels whose cost depends on depth, ``_ambiguous``: rays there).
        self._raster_view = np.full(n_views, bool(rasterise)) & np.all(self._visible, axis=1)
        self._pairs, self._solos = paired_half_edges(self._moving_faces)
        delta = np.where(self._ambiguous, 0.0, self._cost_front - self._static_cost)
        self._delta_maps = [
            delta[v.offset : v.offset + v.size].reshape(v.shape) for v in self.views
        ]
        depth_dependent = self._ambiguous & self._need
        self._view_ambiguous = np.array(
            [bool(np.any(depth_dependent[v.offset : v.offset + v.size])) for v in self.views]
        )

    # ------------------------------------------------------------------ set-up steps
    def _set_moving_dofs(self, moving_dofs: np.ndarray | Sequence[int] | None) -> None:
        """The DoF that vary between evaluated poses (``moving_dofs``, (h,) sorted indices into
        Theta; None: all D) and the fixed rest (``_fixed``), which every pose shares with
        theta_reference."""
        skeleton = self.skeleton
        if moving_dofs is None:
            moving_dofs = np.arange(skeleton.n_dof)
        moving_dofs = np.unique(np.asarray(moving_dofs, dtype=np.int64).reshape(-1))
        if moving_dofs.size and (moving_dofs.min() < 0 or moving_dofs.max() >= skeleton.n_dof):
            raise SilhouetteEnergyError(
                f"moving_dofs: indices must be in 0..{skeleton.n_dof - 1}, got {moving_dofs}"
            )
        self.moving_dofs = moving_dofs
        self._fixed = np.setdiff1d(np.arange(skeleton.n_dof), moving_dofs)

    def _set_mesh(
        self,
        template: BodyTemplate,
        mesh: EnergyMesh | None,
        mesh_vertices: int | None,
        surface: np.ndarray | None,
    ) -> int:
        """The surface E_S renders: the energy mesh (``_mesh``) and its reference-pose rest
        vertices (``_rest``, (V', 3) metres; taken from ``surface``, (V, 3) metres, when given).
        Returns the number of body parts (part ids 0..n-1 of B(Theta), eq. (8))."""
        mesh = energy_mesh(template, mesh_vertices) if mesh is None else mesh
        rest = mesh.vertices
        if surface is not None:
            surface = np.asarray(surface, dtype=np.float64)
            if surface.shape != template.vertices.shape:
                raise _shape_error("surface", surface.shape, str(template.vertices.shape))
            rest = surface[mesh.source]
        self._rest = rest
        self._mesh = mesh
        return max(len(template.part_names), int(mesh.face_parts.max(initial=0)) + 1)

    def _split_static_moving(self) -> tuple[np.ndarray, np.ndarray]:
        """Static / moving split of the energy mesh (module docstring): the faces that a bone
        moved by ``moving_dofs`` touches are the *moving* faces (``_moving_faces`` (Fm, 3)
        uint32 into ``_moving_vertex_ids``, their parts, and their clusters for the ray boxes).
        Returns the static faces (Fs, 3) int64 and their parts (Fs,) int16, rendered once."""
        mesh, rest = self._mesh, self._rest
        joint_moves = moving_joints(self.skeleton, self.moving_dofs)
        vertex_moves = np.any(joint_moves[mesh.bones] & (mesh.bone_weights > 0.0), axis=1)
        face_moves = np.any(vertex_moves[mesh.faces], axis=1)
        moving_faces = mesh.faces[face_moves]
        self._moving_vertex_ids, moving_local = np.unique(moving_faces, return_inverse=True)
        self._moving_faces = moving_local.reshape(-1, 3).astype(np.uint32)
        self._moving_parts = mesh.face_parts[face_moves].astype(np.int64)
        self._cluster_vertices = (
            face_clusters(
                self._moving_faces.astype(np.int64),
                rest[self._moving_vertex_ids],
                mesh.bones[moving_faces[:, 0], 0],
                FACES_PER_CLUSTER,
            )
            if moving_faces.size
            else np.zeros((0, 1), dtype=np.int64)
        )
        return mesh.faces[~face_moves], mesh.face_parts[~face_moves]

    def _render_reference(
        self,
        cameras: list,
        boxes: list[tuple[int, int, int, int]],
        posed_reference: np.ndarray,
        static_faces: np.ndarray,
        static_parts: np.ndarray,
    ) -> tuple[list[RenderLayers], list[RenderLayers]]:
        """Render the reference pose on every view's grid: the whole energy mesh (its visible
        parts give Z_B of eq. (8)) and the static layer alone (the cost without moving faces).

        posed_reference: (V', 3) metres, world. Returns (full, static) RenderLayers per view.
        """
        full_layers = SceneRenderer(
            [RenderMesh(posed_reference, self._mesh.faces, 1, self._mesh.face_parts)],
            nthreads=self.nthreads,
            ray_cache=self._ray_cache,
        ).render_many(cameras, scale=self.render_scale, rois=boxes)
        static_layers = SceneRenderer(
            [RenderMesh(posed_reference, static_faces, 1, static_parts)],
            nthreads=self.nthreads,
            ray_cache=self._ray_cache,
        ).render_many(cameras, scale=self.render_scale, rois=boxes)
        return full_layers, static_layers

    def _build_grids(
        self,
        observations: list[ViewObservation],
        full_layers: list[RenderLayers],
        static_layers: list[RenderLayers],
        boxes: list[tuple[int, int, int, int]],
        other_depth: list[np.ndarray],
    ) -> None:
        """Per-view grids of eq. (8), concatenated over the views (``views`` gives each view's
        offset): ray directions, depth factors, the static layer's depth (metres), the others'
        depth (``_other_depth``, metres, inf where none; ``occluder_depth``), the cost of a
        pixel covered by a visible part in front of the others (``_cost_front``) and behind
        them (``_cost_behind``; ``covered_costs``), the pixels where the two differ
        (``_ambiguous``), the cost without the moving faces (``_static_cost``), the pixels a
        moving face can change (``_need``) and the static energy per view
        (``_static_energy``, (C,))."""
        views, dirs, depth_factor, static_depth = [], [], [], []
        cost_front, cost_behind, static_cost, need = [], [], [], []
        offset = 0
        for c, (obs, full, static) in enumerate(
            zip(observations, full_layers, static_layers, strict=True)
        ):
            cam = obs.camera
            shape = full.shape
            grid = self._ray_cache.get(cam, self.render_scale, boxes[c])
            inside, occluded, distance = _grid_observation(c, obs, boxes[c], shape)
            z_f, z_b, c_front, c_behind, s_cost, needed = self._grid_costs(
                c, inside, occluded, distance, full, static, other_depth[c]
            )
            views.append(
                _View(
                    camera=cam,
                    roi=boxes[c],
                    shape=shape,
                    offset=offset,
                    cell=(
                        (boxes[c][2] - boxes[c][0]) / shape[1],
                        (boxes[c][3] - boxes[c][1]) / shape[0],
                    ),
                    z_f=z_f,
                    z_b=z_b,
                )
            )
            dirs.append(grid.rays[:, 3:])
            depth_factor.append(grid.depth_factor)
            static_depth.append(static.depth.reshape(-1).astype(np.float64))
            cost_front.append(c_front.reshape(-1))
            cost_behind.append(c_behind.reshape(-1))
            static_cost.append(s_cost.reshape(-1))
            need.append(needed.reshape(-1))
            offset += shape[0] * shape[1]
        self.views = views
        self._dirs = np.concatenate(dirs).astype(np.float32)
        self._depth_factor = np.concatenate(depth_factor)
        self._static_depth = np.concatenate(static_depth)
        self._other_depth = np.concatenate([d.reshape(-1) for d in other_depth])
        self._cost_front = np.concatenate(cost_front)
        self._cost_behind = np.concatenate(cost_behind)
        self._ambiguous = self._cost_front != self._cost_behind
        self._static_cost = np.concatenate(static_cost)
        self._need = np.concatenate(need)
        self._static_energy = np.array([s.sum() for s in static_cost])  # (C,)
        self._centers = np.array([v.camera.center for v in views])  # (C, 3)

    def _grid_costs(
        self,
        c: int,
        inside: np.ndarray,
        occluded: np.ndarray,
        distance: np.ndarray,
        full: RenderLayers,
        static: RenderLayers,
        other_depth: np.ndarray,
    ) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Costs of eq. (8) on the grid of view c: g_F = lambda / Z_F on F, g_B = d / Z_B off
        F and off the occluded pixels, with Z_F the silhouette's and Z_B the reference pose's
        visible grid area.

        inside, occluded: (H', W') bool; distance: (H', W') float64, full-resolution pixels;
        other_depth: (H', W') float64 metres, the others' depth (``occluder_depth``).
        Returns (z_f, z_b, c_front and c_behind (H', W') the cost where a visible part covers a
        pixel in front of / behind the others (``covered_costs``), s_cost (H', W') the cost of
        the static layer alone, needed (H', W') bool: pixels whose cost a moving face can
        change).
        """
        visible = self._visible
        shape = inside.shape
        z_f = int(np.count_nonzero(inside))
        front = full.part
        z_b = int(np.count_nonzero((front >= 0) & visible[c][np.maximum(front, 0)]))
        c_u = np.where(inside, self.lambda_f / z_f, 0.0) if z_f else np.zeros(shape)
        g_b = distance / z_b if z_b else np.zeros(shape)
        c_front, c_behind = covered_costs(self.occlusion, inside, occluded, g_b, other_depth)
        s_part = static.part
        covered = s_part >= 0
        s_visible = covered & visible[c][np.maximum(s_part, 0)]
        s_covered = np.where(static.depth > other_depth, c_behind, c_front)
        s_cost = np.where(covered, np.where(s_visible, s_covered, 0.0), c_u)
        hidden_possible = bool(np.any(~visible[c][self._moving_parts]))
        needed = (c_front != s_cost) | (c_behind != s_cost) | (hidden_possible & (s_cost != 0.0))
        return z_f, z_b, c_front, c_behind, s_cost, needed

    # ------------------------------------------------------------------ helpers
    def _check_theta(self, theta: np.ndarray, name: str) -> np.ndarray:
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape[-1:] != (self.skeleton.n_dof,) or theta.ndim > 2:
            raise _shape_error(
                name, theta.shape, f"(N, {self.skeleton.n_dof}) or ({self.skeleton.n_dof},)"
            )
        return theta

    def _pose(self, thetas: np.ndarray, vertex_ids: np.ndarray) -> np.ndarray:
        """(N, len(vertex_ids), 3) posed energy-mesh vertices, metres."""
        transforms = self.skeleton.forward_kinematics(thetas)
        return skin_batch(
            self._rest[vertex_ids],
            self._mesh.bones[vertex_ids],
            self._mesh.bone_weights[vertex_ids],
            transforms,
            self.method,
        )

    @property
    def n_views(self) -> int:
        return len(self.views)

    @property
    def mesh(self) -> EnergyMesh:
        return self._mesh

    # ------------------------------------------------------------------ evaluation
    def __call__(self, thetas: np.ndarray) -> Any:  # (N,) array, or a float for (D,)
        """E_S (eq. (7)) of every pose: thetas (N, D) or (D,) -> (N,) float64 (or a float)."""
        thetas = self._check_theta(thetas, "thetas")
        single = thetas.ndim == 1
        out = self.per_view(thetas.reshape(-1, self.skeleton.n_dof)).mean(axis=1)
        return float(out[0]) if single else out

    def per_view(self, thetas: np.ndarray) -> np.ndarray:
        """sum_i d_ci of eq. (8) per pose and view: thetas (N, D) -> (N, C) float64."""
        thetas = self._check_theta(thetas, "thetas").reshape(-1, self.skeleton.n_dof)
        n, n_views = thetas.shape[0], self.n_views
        if self._fixed.size:
            drift = np.abs(thetas[:, self._fixed] - self.theta_reference[self._fixed])
            if np.any(drift > 1e-12):
                raise SilhouetteEnergyError(
                    "thetas: DoF outside moving_dofs differ from theta_reference "
                    f"(largest difference {drift.max():.3g})"
                )
        energy = np.tile(self._static_energy, (n, 1))
        if n == 0 or self._moving_faces.size == 0:
            return energy
        posed = self._pose(thetas, self._moving_vertex_ids)  # (N, Vm, 3)
        by_rays = np.zeros((n, n_views), dtype=bool)
        by_rays[:, ~self._raster_view] = True
        if np.any(self._raster_view):
            delta, failed = self._raster_delta(posed)
            energy += delta
            by_rays |= failed
        # Rasterised views with pixels whose cost depends on depth: rays at those pixels only.
        depth_only = np.zeros((n, n_views), dtype=bool)
        depth_only[:, self._raster_view & self._view_ambiguous] = True
        depth_only &= ~by_rays
        if np.any(by_rays | depth_only):
            energy += self._ray_delta(posed, by_rays, depth_only)
        return energy

    def _ray_delta(
        self, posed: np.ndarray, owners_mask: np.ndarray, ambiguous_mask: np.ndarray | None = None
    ) -> np.ndarray:
        """Change of sum_i d_ci that the moving faces make, by ray casting.

        posed: (N, Vm, 3) moving vertices; owners_mask: (N, C) bool, the (pose, view) pairs
        to evaluate; ambiguous_mask: (N, C) bool, further pairs evaluated only at the pixels
        whose cost depends on depth (``_ambiguous``; the rest of them rasterised), or None.
        Returns (N, C) float64 (zero outside the masks).
        """
        n, n_views = posed.shape[0], self.n_views
        pixels, owners = self._candidate_pixels(posed, owners_mask, ambiguous_mask)
        if pixels.size == 0:
            return np.zeros((n, n_views))
        # Lattice of copies: cells wider than (camera distance + 2 body radii), module docstring.
        centre = posed.reshape(-1, 3).mean(axis=0)
        body_radius = float(np.linalg.norm(posed - centre, axis=2).max())
        camera_reach = float(np.linalg.norm(self._centers - centre, axis=1).max())
        spacing = camera_reach + 2.0 * body_radius + LATTICE_MARGIN_M
        side = int(np.ceil(n ** (1.0 / 3.0) - 1e-9))
        cells = np.stack(np.unravel_index(np.arange(n), (side, side, side)), axis=1)
        offsets = (cells - (side - 1) / 2.0) * spacing  # (N, 3), metres
        n_faces = self._moving_faces.shape[0]
        if n * n_faces >= _INVALID_ID:  # primitive ids must stay below Open3D's "no hit"
            raise SilhouetteEnergyError(f"too many poses for one scene: {n} x {n_faces} faces")
        scene = o3d.t.geometry.RaycastingScene()
        n_moving_vertices = posed.shape[1]
        copies = (posed + (offsets - centre)[:, None, :]).astype(np.float32).reshape(-1, 3)
        faces = (
            self._moving_faces[None]
            + (np.arange(n, dtype=np.uint32) * n_moving_vertices)[:, None, None]
        ).reshape(-1, 3)
        scene.add_triangles(o3d.core.Tensor(copies), o3d.core.Tensor(faces))  # type: ignore[call-overload]  # open3d stub incomplete
        # Ray origin of every (pose, view) owner: that view's camera centre in the pose's cell.
        origins = (
            ((offsets - centre)[:, None, :] + self._centers[None, :, :])
            .astype(np.float32)
            .reshape(-1, 3)
        )

        delta_sum = np.zeros(n * n_views)
        for start in range(0, pixels.size, RAYS_PER_CAST):
            p = pixels[start : start + RAYS_PER_CAST]
            o = owners[start : start + RAYS_PER_CAST]
            rays = np.empty((p.size, 6), dtype=np.float32)
            rays[:, :3] = origins[o]
            rays[:, 3:] = self._dirs[p]
            hits = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
            self.rays_cast += p.size
            # A miss has primitive id INVALID_ID, whose copy index (>= N) matches no pose, so
            # one test rejects misses and hits on another pose's copy.
            primitive = hits["primitive_ids"].numpy()
            mine = np.flatnonzero(primitive // n_faces == o // n_views)
            depth = hits["t_hit"].numpy()[mine] * self._depth_factor[p[mine]]
            in_front = depth < self._static_depth[p[mine]]
            front = mine[in_front]
            if front.size == 0:
                continue
            pf, of = p[front], o[front]
            part = self._moving_parts[primitive[front] % n_faces]
            vis = self._visible[of % n_views, part]
            behind = depth[in_front] > self._other_depth[pf]  # another person hides the hit
            cost = np.where(behind, self._cost_behind[pf], self._cost_front[pf])
            delta = np.where(vis, cost, 0.0) - self._static_cost[pf]
            delta_sum += np.bincount(of, weights=delta, minlength=n * n_views)
        return delta_sum.reshape(n, n_views)

    def _raster_delta(self, posed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Change of sum_i d_ci that the moving faces make, in the views where only coverage
        matters (every part visible), by scan conversion instead of ray casting.

        A grid pixel centre is covered by the moving faces iff the winding number of the
        outline of their camera-facing triangles around it is non-zero (each camera-facing
        triangle adds one turn; edges shared by two camera-facing triangles cancel, so only
        the edges between a camera-facing and a turned-away triangle, and border edges of a
        camera-facing triangle, are walked). Per grid row the outline crossings go into a
        difference array whose running sum along the row is the winding number: no library
        scan-converts N x C meshes as one vectorised call (OpenCV fills one polygon list per
        call and has no non-zero winding rule), which is why this is written here.
        Straight projected edges: exact for pinhole cameras, within the edges' bow under lens
        distortion.

        posed: (N, Vm, 3) moving vertices. Returns (delta (N, C) float64, zero in ray-cast
        views; failed (N, C) bool: (pose, view) pairs left to the ray caster, where a moving
        vertex is behind the camera).
        """
        n, n_views = posed.shape[0], self.n_views
        delta = np.zeros((n, n_views))
        failed = np.zeros((n, n_views), dtype=bool)
        faces = self._moving_faces.astype(np.int64)
        nx, ny, nz, offset = _face_planes(posed, faces)
        src = faces.reshape(-1)
        dst = np.roll(faces, -1, axis=1).reshape(-1)
        for c in np.flatnonzero(self._raster_view):
            view = self.views[c]
            h, w = view.shape
            gx, gy, depth = _grid_coordinates(view, posed.reshape(-1, 3))
            gx, gy = gx.reshape(n, -1), gy.reshape(n, -1)
            bad = np.any(depth.reshape(n, -1) <= 0.0, axis=1) | ~np.all(
                np.isfinite(gx) & np.isfinite(gy), axis=1
            )
            failed[:, c] = bad
            good = np.flatnonzero(~bad)
            if good.size == 0:
                continue
            # The triangle faces the camera iff n . (X0 - C) < 0.
            cx, cy, cz = self._centers[c]
            facing = nx * cx + ny * cy + nz * cz > offset  # (N, Fm)
            if good.size < n:
                facing = facing[good]
            pose_k, half = self._outline_half_edges(facing)
            if half.size == 0:
                continue
            found = _winding_coverage(gx, gy, good, pose_k, src[half], dst[half], (h, w))
            if found is None:
                continue
            covered, oi, oj = found
            self.cells_rasterised += covered.size
            delta[good, c] = _covered_sum(self._delta_maps[c], covered, oi, oj)
        return delta, failed

    def _outline_half_edges(self, facing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outline of the camera-facing moving faces: pairs with exactly one camera-facing
        face (walked as in that face), solos of camera-facing faces.

        facing: (K, Fm) bool per pose. Returns (pose (E,) int64 row of ``facing``, half-edge
        (E,) int64: 3 f + k, as ``paired_half_edges``).
        """
        pair_faces = self._pairs // 3  # (P, 2)
        solo_faces = self._solos // 3
        f1, f2 = facing[:, pair_faces[:, 0]], facing[:, pair_faces[:, 1]]
        k1, e1 = np.nonzero(f1 & ~f2)
        k2, e2 = np.nonzero(f2 & ~f1)
        k3, e3 = np.nonzero(facing[:, solo_faces])
        pose_k = np.concatenate([k1, k2, k3])
        half = np.concatenate([self._pairs[e1, 0], self._pairs[e2, 1], self._solos[e3]])
        return pose_k, half

    def _candidate_pixels(
        self,
        posed: np.ndarray,
        owners_mask: np.ndarray,
        ambiguous_mask: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Grid pixels to cast for every pose and view: the union of the boxes of the moving
        face clusters (a triangle covers only pixel centres inside the box of its projected
        vertices), restricted to the pixels whose cost a moving face can change.

        posed: (N, Vm, 3) moving vertices; owners_mask: (N, C) bool, the (pose, view) pairs
        wanted; ambiguous_mask: (N, C) bool, pairs wanted only at ``_ambiguous`` pixels, or
        None. Returns (pixels (R,) int64 flat index into the concatenated grids, owners (R,)
        int64 pose * C + view).
        """
        n_views = self.n_views
        if ambiguous_mask is None:
            ambiguous_mask = np.zeros_like(owners_mask)
        full_mask = owners_mask
        owners_mask = owners_mask | ambiguous_mask
        clusters = self._cluster_vertices  # (G, L) indices into the moving vertices
        out_pixels, out_owners = [], []
        corner_sign = np.array([1, -1, -1, 1], dtype=np.int16)
        for c, view in enumerate(self.views):
            poses = np.flatnonzero(owners_mask[:, c])
            if poses.size == 0:
                continue
            n = poses.size
            gx, gy, depth = _grid_coordinates(view, posed[poses].reshape(-1, 3))
            h, w = view.shape
            grid = np.stack([gx, gy], axis=1).reshape(n, -1, 2)
            bad = np.any(depth.reshape(n, -1) <= 0.0, axis=1) | ~np.all(
                np.isfinite(grid), axis=(1, 2)
            )
            grid = grid[:, clusters]  # (N, G, L, 2)
            # Half-open boxes [lo, hi) of the grid pixels whose centres the cluster can cover.
            lo = np.ceil(grid.min(axis=2) - BOX_PAD_PX)
            hi = np.floor(grid.max(axis=2) + BOX_PAD_PX) + 1
            lo[bad] = 0
            hi[bad] = (w, h)
            j0 = np.clip(lo[..., 0], 0, w).astype(np.int64)
            i0 = np.clip(lo[..., 1], 0, h).astype(np.int64)
            j1 = np.clip(hi[..., 0], 0, w).astype(np.int64)
            i1 = np.clip(hi[..., 1], 0, h).astype(np.int64)
            live = (j1 > j0) & (i1 > i0)
            if not np.any(live):
                continue
            # Union of each pose's boxes on its own canvas (all canvases one size, anchored
            # at the pose's lowest box corner), by a 2-D difference array and two cumsums.
            big = np.iinfo(np.int64).max
            oj = np.where(live, j0, big).min(axis=1)  # (N,)
            oi = np.where(live, i0, big).min(axis=1)
            oj = np.where(oj == big, 0, oj)
            oi = np.where(oi == big, 0, oi)
            cw = int((np.where(live, j1, 0) - oj[:, None]).max()) + 1
            ch = int((np.where(live, i1, 0) - oi[:, None]).max()) + 1
            pose_of, cluster_of = np.nonzero(live)
            a0, a1 = i0[live] - oi[pose_of], i1[live] - oi[pose_of]
            b0, b1 = j0[live] - oj[pose_of], j1[live] - oj[pose_of]
            base = pose_of * (ch * cw)
            canvas: np.ndarray = np.zeros(n * ch * cw, dtype=np.int16)
            for rows, cols, sign in zip(
                (a0, a0, a1, a1), (b0, b1, b0, b1), corner_sign, strict=True
            ):
                np.add.at(canvas, base + rows * cw + cols, sign)
            canvas = canvas.reshape(n, ch, cw)
            covered = canvas.cumsum(axis=1, dtype=np.int16).cumsum(axis=2, dtype=np.int16) > 0
            pose_index, row, col = np.nonzero(covered[:, :-1, :-1])
            flat = view.offset + (row + oi[pose_index]) * w + (col + oj[pose_index])
            keep = self._need[flat] & (full_mask[poses[pose_index], c] | self._ambiguous[flat])
            out_pixels.append(flat[keep])
            out_owners.append(poses[pose_index[keep]] * n_views + c)
        if not out_pixels:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return np.concatenate(out_pixels), np.concatenate(out_owners)


def silhouette_energy(
    template: BodyTemplate,
    theta: np.ndarray,
    observations: Sequence[ViewObservation],
    visible_parts: Sequence[Collection[int]] | None = None,
    **options,
) -> float:
    """E_S (eq. (7)) of one pose (D,); options as SilhouetteEnergy (moving_dofs excepted)."""
    energy = SilhouetteEnergy(
        template, observations, visible_parts, theta_reference=theta, moving_dofs=[], **options
    )
    return energy(np.asarray(theta, dtype=np.float64))
