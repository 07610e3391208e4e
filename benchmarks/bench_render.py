"""Benchmark of the ray-cast renderer (worker.vision.render): prints a table, asserts nothing.

Scene: two closed ~7k-vertex "persons" (torso-and-legs capsule, head, two arms: trimesh
primitives, 1.7 m tall, 0.5 m apart), 8 cameras on a ring of radius 3.5 m at 1.5 m height
looking at them (focal length = image width, about 53 degrees field of view).

Run: .venv/bin/python benchmarks/bench_render.py [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
import open3d as o3d
import trimesh

from worker.vision.cameras import Camera
from worker.vision.render import RayCache, RenderMesh, SceneRenderer

PERSON_HEIGHT_M = 1.7
PERSON_SPACING_M = 0.5
RING_RADIUS_M = 3.5
CAMERA_HEIGHT_M = 1.5
LOOK_AT_HEIGHT_M = 0.9
N_CAMERAS = 8
SIZES_PX = (256, 1000)


def person_mesh(x_m: float, person_id: int) -> RenderMesh:
    """A closed, roughly human mesh of ~7k vertices standing at (x_m, 0, 0), 1.7 m tall.

    Parts: 0 torso and legs, 1 head, 2 left arm, 3 right arm.
    """
    pieces = []
    body = trimesh.creation.capsule(height=1.14, radius=0.16, count=[64, 48])
    body.apply_scale([1.0, 0.65, 1.0])
    body.apply_translation([0.0, 0.0, 0.16 + 0.57])
    pieces.append(body)
    head = trimesh.creation.icosphere(subdivisions=4, radius=0.11)
    head.apply_translation([0.0, 0.0, PERSON_HEIGHT_M - 0.11])
    pieces.append(head)
    for side in (-1.0, 1.0):
        arm = trimesh.creation.capsule(height=0.55, radius=0.045, count=[24, 16])
        arm.apply_transform(trimesh.transformations.rotation_matrix(side * 0.25, [0, 1, 0]))
        arm.apply_translation([side * 0.25, 0.0, 1.05])
        pieces.append(arm)
    vertices, faces, parts = [], [], []
    offset = 0
    for part, piece in enumerate(pieces):
        vertices.append(piece.vertices)
        faces.append(piece.faces + offset)
        parts.append(np.full(len(piece.faces), part))
        offset += len(piece.vertices)
    v = np.concatenate(vertices) + [x_m, 0.0, 0.0]
    return RenderMesh(v, np.concatenate(faces), person_id, np.concatenate(parts))


def ring_cameras(size: int) -> list[Camera]:
    c = (size - 1) / 2.0
    K = np.array([[float(size), 0.0, c], [0.0, float(size), c], [0.0, 0.0, 1.0]])
    cams = []
    for i in range(N_CAMERAS):
        a = 2.0 * np.pi * i / N_CAMERAS
        eye = [RING_RADIUS_M * np.cos(a), RING_RADIUS_M * np.sin(a), CAMERA_HEIGHT_M]
        cams.append(
            Camera.look_at(f"cam{i}", size, size, K, eye=eye, target=[0, 0, LOOK_AT_HEIGHT_M])
        )
    return cams


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median, min) wall time of ``fn`` over ``repeats`` runs, seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per measurement")
    args = parser.parse_args()
    repeats = max(1, args.repeats)

    meshes = [
        person_mesh(-PERSON_SPACING_M / 2, 1),
        person_mesh(+PERSON_SPACING_M / 2, 2),
    ]
    n_vertices = [len(m.vertices) for m in meshes]
    n_faces = [m.n_faces for m in meshes]
    rows: list[tuple[str, str, str]] = []

    # Scene build / update: Open3D 0.20 has no in-place vertex update, so update() rebuilds;
    # Embree builds the BVH on the first cast, so one ray is cast to include that.
    one_ray = ring_cameras(SIZES_PX[0])[:1]
    probe = RayCache()
    renderer = SceneRenderer(meshes, ray_cache=probe)
    renderer.render(one_ray[0], scale=1.0 / SIZES_PX[0])

    def build() -> None:
        SceneRenderer(meshes, ray_cache=probe).render(one_ray[0], scale=1.0 / SIZES_PX[0])

    moved = [m.with_vertices(m.vertices + [0.0, 0.01, 0.0]) for m in meshes]

    def update() -> None:
        renderer.update(moved)
        renderer.render(one_ray[0], scale=1.0 / SIZES_PX[0])

    med, best = timed(build, repeats)
    rows.append(("scene build + BVH (2 persons)", f"{med * 1e3:.2f} ms", f"{best * 1e3:.2f} ms"))
    med, best = timed(update, repeats)
    rows.append(("scene update (re-pose) + BVH", f"{med * 1e3:.2f} ms", f"{best * 1e3:.2f} ms"))
    renderer.update(meshes)

    # Camera rays (computed once per camera and grid, then cached).
    for size in SIZES_PX:
        cams = ring_cameras(size)
        med, best = timed(lambda cams=cams: [RayCache().get(c) for c in cams], 1)
        rows.append((f"camera rays, 8 x {size}^2 (uncached)", f"{med * 1e3:.1f} ms", "-"))

    # Raw Open3D rays/s on a 1000 x 1000 view (about a third of the rays hit a person).
    cam = ring_cameras(1000)[2]  # side view: both persons visible
    grid = renderer.ray_cache.get(cam)
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(
            o3d.core.Tensor(m.vertices.astype(np.float32)),
            o3d.core.Tensor(m.faces.astype(np.uint32)),
        )
    tensor = o3d.core.Tensor.from_numpy(grid.rays)
    scene.cast_rays(tensor)
    med, best = timed(lambda: scene.cast_rays(tensor), repeats)
    n = grid.rays.shape[0]
    rows.append(
        ("Open3D cast_rays, 1M rays", f"{n / med / 1e6:.2f} Mray/s", f"{n / best / 1e6:.2f}")
    )
    hit_fraction = float(np.mean(renderer.render(cam).hit))
    med, best = timed(lambda: renderer.render(cam), repeats)
    rows.append(
        ("render() 1 cam 1000^2 (layers)", f"{n / med / 1e6:.2f} Mray/s", f"{n / best / 1e6:.2f}")
    )

    # One frame: 2 persons x 8 cameras.
    for size in SIZES_PX:
        cams = ring_cameras(size)
        renderer.render_many(cams, back_faces=True)  # fill the ray cache
        for back in (False, True):
            for batch in (True, False):
                med, best = timed(
                    lambda cams=cams, back=back, batch=batch: renderer.render_many(
                        cams, back_faces=back, batch=batch
                    ),
                    repeats,
                )
                label = (
                    f"frame 8 x {size}^2"
                    f"{' + back faces' if back else ''}{' (batched)' if batch else ' (per cam)'}"
                )
                rows.append((label, f"{med * 1e3:.1f} ms", f"{best * 1e3:.1f} ms"))
        layers = renderer.render_many(cams, back_faces=True)
        unresolved = sum(layer.back_unresolved for layer in layers)
        rows.append((f"  back-face rays unresolved ({size}^2)", str(unresolved), "-"))

    print(
        f"Renderer benchmark: {platform.machine()}, {os.cpu_count()} CPUs, "
        f"Open3D {o3d.__version__}, repeats {repeats}"
    )
    print(
        f"Meshes: {n_vertices} vertices, {n_faces} triangles; "
        f"hit fraction of a 1000^2 view: {hit_fraction:.1%}"
    )
    width = max(len(r[0]) for r in rows)
    print(f"{'measurement':<{width}}  {'median':>14}  {'best':>12}")
    print("-" * (width + 30))
    for name, med, best in rows:
        print(f"{name:<{width}}  {med:>14}  {best:>12}")


if __name__ == "__main__":
    main()
