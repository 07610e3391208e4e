"""Ray-cast renderer of several persons' meshes into per-camera label and depth layers.

One Open3D ``t.geometry.RaycastingScene`` (Embree BVH) holds every mesh; its geometry ids map
to meshes and so to persons. ``render`` casts one ray per grid pixel and returns depth, person,
body part and triangle of the first hit (paper Sec. 4.1.2 and 5.2.1 render body-part labels of
all persons), and on request the same for the first *back-facing* triangle along each ray: what
rendering with front-face culling gives (paper Sec. 5.2.2, resolving intersections).

Back faces: Embree (as built into Open3D) reports the nearest hit whatever its facing and has
no culling switch; a second scene with flipped winding would not help (a ray caster does not
cull either way). So where the first hit faces the camera (``n . d < 0``, n the outward normal of
the counter-clockwise triangle, d the ray direction) the ray is cast again from just past that
hit, up to ``MAX_BACK_FACE_CASTS`` casts in all, until it hits a back face (``n . d > 0``) or
leaves the scene. Each re-cast covers only the rays still on front faces, so the extra cost is a
small fraction of a full cast (rays that miss or hit a back face first stop at once). Listing
every intersection (``list_intersections``) and picking the first back face was slower on its
own (~1.15x the whole front + back render on a 1000 x 1000 view of two persons).

Open3D 0.20 cannot update the vertices of a scene in place, so ``update`` builds a new scene
(Embree builds the BVH lazily on the first cast; see benchmarks/bench_render.py for the cost).
"""

from __future__ import annotations

import copy as _copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from worker.vision.cameras import Camera
from worker.vision.render.errors import RenderError, expect_shape
from worker.vision.render.layers import BACKGROUND_PART, BACKGROUND_PERSON, NO_FACE, RenderLayers
from worker.vision.render.mesh import RenderMesh
from worker.vision.render.rays import GridRays, RayCache

MAX_BACK_FACE_CASTS = 8
"""Bound on the casts per ray when searching the first back-facing hit (front cast included).
A ray through two interpenetrating bodies meets at most a few front faces before a back face
(e.g. front of person 2, front of person 1's hand inside person 2, back of the hand)."""

BACK_FACE_STEP_M = 1e-5
"""Distance past a front-facing hit, metres, from which the back-face search casts again; far
above float32 rounding of hit points a few metres from the origin (~5e-7 m), far below any
gap between two surfaces that matters."""

BATCH_MAX_RAYS = 2**16
"""render_many casts all cameras' rays in one call when they number at most this many (the
default, ``batch=None``): that saves per-call overhead on small grids, while on large grids
concatenating the rays costs more than it saves (benchmarks/bench_render.py, 2-core VM)."""

INVALID_ID = int(o3d.t.geometry.RaycastingScene.INVALID_ID)
"""Open3D's geometry / primitive id for "no hit"."""


def _check_meshes(meshes: Sequence[RenderMesh]) -> list[RenderMesh]:
    meshes = list(meshes)
    for i, mesh in enumerate(meshes):
        if not isinstance(mesh, RenderMesh):
            raise RenderError(f"meshes[{i}]: expected a RenderMesh, got {type(mesh).__name__}")
    if len(meshes) > np.iinfo(np.int16).max:
        raise RenderError(f"too many meshes: {len(meshes)} (at most {np.iinfo(np.int16).max})")
    return meshes


class _Hits:
    """First hits of a batch of N rays.

    t: (N,) float64 (float32 straight from a cast), metres along the unit ray from its
        origin, inf where none.
    mesh: (N,) int16 mesh index, -1 where none.  face: (N,) int32 triangle index, -1 where none.
    back: (N,) bool, True where the hit triangle faces away from the ray (n . d > 0).
    """

    __slots__ = ("t", "mesh", "face", "back")

    def __init__(self, n: int) -> None:
        self.t = np.full(n, np.inf)
        self.mesh = np.full(n, -1, dtype=np.int16)
        self.face = np.full(n, NO_FACE, dtype=np.int32)
        self.back = np.zeros(n, dtype=bool)


class SceneRenderer:
    """Renders a set of meshes (several persons) into per-camera layers by ray casting.

    meshes: the meshes; their order defines the mesh indices in RenderLayers.mesh.
    nthreads: threads for Open3D's ``cast_rays`` (0 = all cores).
    ray_cache: cache of camera grid rays (shared between renderers if given); a private one
        of default size otherwise.
    """

    def __init__(
        self,
        meshes: Sequence[RenderMesh],
        *,
        nthreads: int = 0,
        ray_cache: RayCache | None = None,
    ) -> None:
        self.nthreads = int(nthreads)
        self.ray_cache = ray_cache if ray_cache is not None else RayCache()
        self.update(meshes)

    # ------------------------------------------------------------------ scene
    @property
    def meshes(self) -> list[RenderMesh]:
        """The meshes of the current scene (a copy of the list)."""
        return list(self._meshes)

    def update(self, meshes: Sequence[RenderMesh]) -> None:
        """Replace the meshes (new poses, or a new set of persons) and rebuild the scene."""
        meshes = _check_meshes(meshes)
        self._face_tensors = [
            o3d.core.Tensor(np.ascontiguousarray(m.faces, dtype=np.uint32)) if m.n_faces else None  # type: ignore[call-overload]  # open3d stub incomplete
            for m in meshes
        ]
        scene, mesh_of_geometry = self._build(meshes)
        lut = np.full(max(mesh_of_geometry, default=-1) + 2, -1, dtype=np.int16)
        for geometry_id, index in mesh_of_geometry.items():
            lut[geometry_id] = index
        face_counts = np.array([m.n_faces for m in meshes], dtype=np.int64)
        self._scene = scene
        self._meshes = meshes
        self._mesh_of_geometry = lut
        self._person_of_mesh = np.array([m.person_id for m in meshes], dtype=np.uint8)
        self._face_offset = np.concatenate([[0], np.cumsum(face_counts)[:-1]]).astype(np.int64)
        self._part_of_face = (
            np.concatenate([m.parts_or_zero() for m in meshes])
            if meshes
            else np.zeros(0, dtype=np.int16)
        )

    def update_vertices(self, vertices: Sequence[np.ndarray]) -> None:
        """Move the meshes (same topology, persons, parts): per mesh (V, 3) float64 vertices,
        metres, world. Rebuilds the scene like ``update`` without re-checking and converting
        the faces (the shape prior moves the same meshes hundreds of times per frame)."""
        vertices = list(vertices)
        if len(vertices) != len(self._meshes):
            raise RenderError(f"update_vertices: {len(vertices)} arrays for {len(self._meshes)}")
        moved = []
        for mesh, v in zip(self._meshes, vertices, strict=True):
            v = np.asarray(v, dtype=np.float64)
            if v.shape != mesh.vertices.shape:
                raise expect_shape("update_vertices", v.shape, str(mesh.vertices.shape))
            if not np.all(np.isfinite(v)):
                raise RenderError("update_vertices: contains NaN or inf")
            copy = _copy.copy(mesh)  # a RenderMesh whose checks already passed
            copy.vertices = v
            moved.append(copy)
        self._scene, _ = self._build(moved)
        self._meshes = moved

    def _build(self, meshes: list[RenderMesh]):
        """A RaycastingScene of the meshes and {geometry id: mesh index}."""
        scene = o3d.t.geometry.RaycastingScene()
        mesh_of_geometry: dict[int, int] = {}
        for index, (mesh, faces) in enumerate(zip(meshes, self._face_tensors, strict=True)):
            if faces is None:
                continue
            vertices = o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32))  # type: ignore[call-overload]  # open3d stub incomplete
            mesh_of_geometry[int(scene.add_triangles(vertices, faces))] = index
        return scene, mesh_of_geometry

    # ------------------------------------------------------------------ casting
    def _cast(self, rays: np.ndarray) -> _Hits:
        """One Open3D cast of ``rays`` (N, 6) float32 (origin, unit direction)."""
        out = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        geometry = out["geometry_ids"].numpy()
        hit = np.flatnonzero(geometry != INVALID_ID)
        hits = _Hits(rays.shape[0])
        hits.t = out["t_hit"].numpy()  # float32 as Embree computes it; inf where no hit
        hits.mesh[hit] = self._mesh_of_geometry[geometry[hit]]
        hits.face[hit] = out["primitive_ids"].numpy()[hit]
        # primitive_normals is the geometric normal of the hit triangle, outward for
        # counter-clockwise winding: n . d > 0 means the ray meets its back.
        normals = out["primitive_normals"].numpy()[hit]
        hits.back[hit] = np.einsum("ij,ij->i", normals, rays[hit, 3:]) > 0.0
        return hits

    def _trace(
        self, rays: np.ndarray, back_faces: bool, back_rays: np.ndarray | None = None
    ) -> tuple[_Hits, _Hits | None, np.ndarray]:
        """First hits of ``rays`` (N, 6) float32 and, if asked, first back-facing hits.

        back_rays: optional (N,) bool; the back-face search re-casts only these rays (the
            others keep a back hit only where their first hit is itself back-facing).
        Returns (front hits, back hits or None, (N,) bool mask of the rays whose back-face
        search stopped at the cast bound). Hit distances are from the original origins.
        """
        n = rays.shape[0]
        unresolved = np.zeros(n, dtype=bool)
        if n == 0:
            return _Hits(0), (_Hits(0) if back_faces else None), unresolved
        front = self._cast(rays)
        if not back_faces:
            return front, None, unresolved

        back = _Hits(n)
        done = np.flatnonzero(front.back)
        _copy_hits(back, done, front, done, 0.0)
        searched = (front.mesh >= 0) & ~front.back
        pending = np.flatnonzero(searched if back_rays is None else searched & back_rays)
        t_reached = front.t[pending].astype(np.float64)
        for _ in range(MAX_BACK_FACE_CASTS - 1):
            if pending.size == 0:
                break
            start = t_reached + BACK_FACE_STEP_M
            dirs = rays[pending, 3:]
            sub = np.empty((pending.size, 6), dtype=np.float32)
            sub[:, :3] = rays[pending, :3] + start[:, None] * dirs
            sub[:, 3:] = dirs
            again_hits = self._cast(sub)
            found = np.flatnonzero(again_hits.back)
            _copy_hits(back, pending[found], again_hits, found, start[found])
            again = (again_hits.mesh >= 0) & ~again_hits.back
            pending = pending[again]
            t_reached = start[again] + again_hits.t[again]
        unresolved[pending] = True
        return front, back, unresolved

    def trace_labels(
        self, rays: np.ndarray, *, back_faces: bool = False, back_rays: np.ndarray | None = None
    ) -> RayLabels:
        """Person and body part of the first hit (and first back-facing hit) of given rays.

        The lean path of repeated renders (the shape prior's pose samples): no depth, face or
        per-camera layers, one pass over the rays of several cameras at once.
        rays: (N, 6) float32 (origin metres, unit direction), e.g. ``GridRays.rays`` of the
            ``ray_cache`` grids concatenated. back_faces: search the first back-facing hit
            (as ``render(back_faces=True)``). back_rays: optional (N,) bool; only these rays
            are searched (elsewhere the back layers are background unless the first hit is
            itself back-facing), for callers that know where the back faces cannot matter.
        """
        rays = np.asarray(rays)
        if rays.ndim != 2 or rays.shape[1] != 6 or rays.dtype != np.float32:
            raise expect_shape("trace_labels rays", rays.shape, "(N, 6) float32")
        if back_rays is not None and np.shape(back_rays) != (rays.shape[0],):
            raise expect_shape("trace_labels back_rays", np.shape(back_rays), f"({len(rays)},)")
        front, back, _ = self._trace(rays, back_faces, back_rays)
        person, part = self._person_part(front)
        if back is None:
            return RayLabels(person, part)
        back_person, back_part = self._person_part(back)
        return RayLabels(person, part, back_person, back_part)

    def _person_part(self, hits: _Hits) -> tuple[np.ndarray, np.ndarray]:
        """(N,) uint8 person (0 none) and (N,) int16 part (-1 none) of hits."""
        n = hits.mesh.shape[0]
        person = np.full(n, BACKGROUND_PERSON, dtype=np.uint8)
        part = np.full(n, BACKGROUND_PART, dtype=np.int16)
        hit = np.flatnonzero(hits.mesh >= 0)
        if hit.size:
            mesh = hits.mesh[hit]
            person[hit] = self._person_of_mesh[mesh]
            part[hit] = self._part_of_face[self._face_offset[mesh] + hits.face[hit]]
        return person, part

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """First hits of arbitrary rays (a low-level entry point for visibility queries).

        origins: (N, 3) float64, metres, world; directions: (N, 3) float64, world (normalised
        here). Returns a dict: ``t`` (N,) float64 metres along the ray, inf where none;
        ``mesh`` (N,) int16 mesh index, -1 where none; ``face`` (N,) int32, -1 where none;
        ``back`` (N,) bool, True where the hit triangle faces away from the ray.
        """
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions, dtype=np.float64)
        if origins.ndim != 2 or origins.shape[1] != 3:
            raise expect_shape("intersect origins", origins.shape, "(N, 3)")
        if directions.shape != origins.shape:
            raise expect_shape("intersect directions", directions.shape, str(origins.shape))
        norms = np.linalg.norm(directions, axis=1, keepdims=True)
        if np.any(norms == 0) or not np.all(np.isfinite(norms)):
            raise RenderError("intersect directions: zero, NaN or inf direction")
        rays = np.hstack([origins, directions / norms]).astype(np.float32)
        hits, _, _ = self._trace(rays, back_faces=False)
        return {"t": hits.t, "mesh": hits.mesh, "face": hits.face, "back": hits.back}

    # ------------------------------------------------------------------ layers
    def _labels(
        self, hits: _Hits, depth_factor: np.ndarray, shape: tuple[int, int]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(depth, person, part, face, mesh) maps of ``shape`` from hits of its rays."""
        hit = np.flatnonzero(hits.mesh >= 0)
        mesh = hits.mesh[hit]
        depth = np.full(hits.t.shape, np.inf, dtype=np.float32)
        depth[hit] = hits.t[hit] * depth_factor[hit]
        person = np.full(hits.t.shape, BACKGROUND_PERSON, dtype=np.uint8)
        person[hit] = self._person_of_mesh[mesh]
        part = np.full(hits.t.shape, BACKGROUND_PART, dtype=np.int16)
        part[hit] = self._part_of_face[self._face_offset[mesh] + hits.face[hit]]
        return (
            depth.reshape(shape),
            person.reshape(shape),
            part.reshape(shape),
            hits.face.reshape(shape),
            hits.mesh.reshape(shape),
        )

    def _layers(
        self,
        camera: Camera,
        grid: GridRays,
        front: _Hits,
        back: _Hits | None,
        unresolved: np.ndarray,
    ) -> RenderLayers:
        depth, person, part, face, mesh = self._labels(front, grid.depth_factor, grid.shape)
        layers = RenderLayers(
            depth=depth,
            person=person,
            part=part,
            face=face,
            mesh=mesh,
            camera_name=camera.name,
            scale=grid.scale,
            roi=grid.roi,
        )
        if back is not None:
            (
                layers.back_depth,
                layers.back_person,
                layers.back_part,
                layers.back_face,
                layers.back_mesh,
            ) = self._labels(back, grid.depth_factor, grid.shape)
            layers.back_unresolved = int(np.count_nonzero(unresolved))
        return layers

    def render(
        self,
        camera: Camera,
        *,
        scale: float = 1.0,
        roi: tuple[int, int, int, int] | None = None,
        back_faces: bool = False,
    ) -> RenderLayers:
        """Render one camera.

        camera: worker.vision.cameras.Camera (lens distortion included).
        scale: resolution factor > 0 of the grid (1 = full resolution); see
            ``Camera.pixel_grid`` for where the reduced pixels lie.
        roi: (x0, y0, x1, y1) full-resolution integer pixels, half-open, or None (whole image).
        back_faces: also render the first back-facing hit per pixel (front-face culling).
        """
        grid = self.ray_cache.get(camera, scale, roi)
        front, back, unresolved = self._trace(grid.rays, back_faces)
        return self._layers(camera, grid, front, back, unresolved)

    def render_many(
        self,
        cameras: Sequence[Camera],
        *,
        scale: float = 1.0,
        rois: Sequence[tuple[int, int, int, int] | None] | None = None,
        back_faces: bool = False,
        batch: bool | None = None,
    ) -> list[RenderLayers]:
        """Render several cameras; same arguments as :meth:`render`.

        rois: one roi (or None) per camera, or None for whole images.
        batch: cast the rays of all cameras in one call per cast round (True) or one camera
            after the other (False); None decides by size (at most BATCH_MAX_RAYS rays in all
            are batched). The layers are the same either way.
        """
        cameras = list(cameras)
        if rois is None:
            rois = [None] * len(cameras)
        rois = list(rois)
        if len(rois) != len(cameras):
            raise RenderError(f"render_many: {len(rois)} rois for {len(cameras)} cameras")
        grids = [self.ray_cache.get(c, scale, r) for c, r in zip(cameras, rois, strict=True)]
        if not grids:
            return []
        if batch is None:
            batch = sum(g.rays.shape[0] for g in grids) <= BATCH_MAX_RAYS
        if not batch:
            out = []
            for camera, grid in zip(cameras, grids, strict=True):
                front, back, unresolved = self._trace(grid.rays, back_faces)
                out.append(self._layers(camera, grid, front, back, unresolved))
            return out
        rays = np.concatenate([g.rays for g in grids]) if len(grids) > 1 else grids[0].rays
        front, back, unresolved = self._trace(rays, back_faces)
        out = []
        start = 0
        for camera, grid in zip(cameras, grids, strict=True):
            stop = start + grid.rays.shape[0]
            part_front = _slice_hits(front, start, stop)
            part_back = None if back is None else _slice_hits(back, start, stop)
            out.append(self._layers(camera, grid, part_front, part_back, unresolved[start:stop]))
            start = stop
        return out


@dataclass(eq=False)
class RayLabels:
    """Labels of the first hits of N rays (``SceneRenderer.trace_labels``).

    person: (N,) uint8, 0 where no hit. part: (N,) int16, -1 where no hit.
    back_person, back_part: the same for the first back-facing hit, None unless asked.
    """

    person: np.ndarray
    part: np.ndarray
    back_person: np.ndarray | None = None
    back_part: np.ndarray | None = None


def _copy_hits(dst: _Hits, dst_idx: np.ndarray, src: _Hits, src_idx: np.ndarray, t_offset) -> None:
    """dst[dst_idx] = src[src_idx], with ``t_offset`` (metres) added to the distances."""
    dst.t[dst_idx] = src.t[src_idx] + t_offset
    dst.mesh[dst_idx] = src.mesh[src_idx]
    dst.face[dst_idx] = src.face[src_idx]
    dst.back[dst_idx] = src.back[src_idx]


def _slice_hits(hits: _Hits, start: int, stop: int) -> _Hits:
    out = _Hits(0)
    out.t = hits.t[start:stop]
    out.mesh = hits.mesh[start:stop]
    out.face = hits.face[start:stop]
    out.back = hits.back[start:stop]
    return out


def render_layers(
    camera: Camera,
    meshes: Sequence[RenderMesh],
    *,
    scale: float = 1.0,
    roi: tuple[int, int, int, int] | None = None,
    back_faces: bool = False,
) -> RenderLayers:
    """Render ``meshes`` in one camera with a throw-away SceneRenderer (see its ``render``).

    For repeated renders keep a SceneRenderer: it caches the camera rays and the scene.
    """
    return SceneRenderer(meshes).render(camera, scale=scale, roi=roi, back_faces=back_faces)
