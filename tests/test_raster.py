"""Z-buffer label rasteriser (worker.vision.render.raster) against the ray caster on the same grids."""

from __future__ import annotations

import numpy as np
import pytest
from test_render import (
    EDGE_MISMATCH_FRACTION,
    edge_pixels,
    golden_cameras,
    label_key,
    pinhole,
    pole_sphere_mesh,
    two_person_scene,
)

from worker.vision.render import RenderError, RenderMesh, SceneRenderer
from worker.vision.render.raster import RasterGrid, rasterize_labels
from worker.vision.segmentation.shape_prior import ray_labels

#: Raster depths of the sphere's triangles (~8 cm) against ray-cast ones on the distorted
#: golden camera, metres (measured 1.3e-4).
RASTER_DEPTH_TOL_M = 5e-4
#: Label offset of each person id (person 1: parts 0..7, person 2: parts 8..13 -> 8 + part).
PART_OFFSET = np.zeros(256, dtype=np.int64)
PART_OFFSET[2] = 100


def _merged(meshes: list[RenderMesh]):
    """(1, N, 3) vertices, faces, face persons and face labels of the meshes merged."""
    offsets = np.cumsum([0] + [m.vertices.shape[0] for m in meshes[:-1]])
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)])
    persons = np.concatenate([np.full(m.n_faces, m.person_id) for m in meshes])
    labels = np.concatenate([PART_OFFSET[m.person_id] + m.parts_or_zero() for m in meshes])
    vertices = np.concatenate([m.vertices for m in meshes])[None]
    return vertices, faces, persons, labels.astype(np.int16)


def _ray_cast(cam, meshes, scale, swap):
    layers = SceneRenderer(meshes).render(cam, scale=scale, back_faces=True)
    return ray_labels(
        layers.person, layers.part, layers.back_person, layers.back_part, PART_OFFSET, swap
    )


@pytest.mark.parametrize("swap", [True, False])
@pytest.mark.parametrize("scale", [1.0, 0.37])
def test_labels_match_the_ray_caster_off_edges(swap, scale):
    """Two interpenetrating persons, a pinhole and a distorted camera, full and reduced grids:
    the rasterised labels (front and back-face rule) are the ray-cast ones except at label
    edges, where a cell centre grazes a triangle edge."""
    meshes = two_person_scene()
    cams = golden_cameras()
    grids = [RasterGrid.of(c, scale, (0, 0, c.width, c.height)) for c in cams]
    flat = rasterize_labels(cams, grids, *_merged(meshes), back_face_swap=swap)[0]
    start = 0
    for cam, grid in zip(cams, grids, strict=True):
        h, w = grid.shape
        got = flat[start : start + h * w].reshape(h, w)
        start += h * w
        want = _ray_cast(cam, meshes, scale, swap)
        assert want.shape == got.shape
        assert np.count_nonzero(want >= 0) > 0.1 * want.size
        differ = got != want
        assert np.count_nonzero(differ) <= EDGE_MISMATCH_FRACTION * differ.size
        assert not np.any(differ & ~edge_pixels(want))


def test_back_face_rule_shows_a_hand_inside_another_persons_chest():
    """Paper Fig. 7: the hand (person 1) inside the chest (person 2) is labelled hand where
    its silhouette is, and chest elsewhere; without the rule the chest hides it."""
    cam = pinhole("c", 65, 300.0, eye=[0.0, 0.0, 0.0], target=[0.0, 1.0, 0.0])
    hand = pole_sphere_mesh([0.0, 3.0, 0.0], 0.1, 1, axis=[0.0, 1.0, 0.0])
    chest = pole_sphere_mesh([0.0, 3.3, 0.0], 0.5, 2, axis=[0.0, 1.0, 0.0])
    grid = RasterGrid.of(cam, 1.0, (0, 0, 65, 65))
    merged = _merged([chest, hand])
    swapped = rasterize_labels([cam], [grid], *merged)[0].reshape(65, 65)
    plain = rasterize_labels([cam], [grid], *merged, back_face_swap=False)[0].reshape(65, 65)
    assert np.all(plain == PART_OFFSET[2])  # the chest fills the view
    alone = rasterize_labels([cam], [grid], *_merged([hand]))[0].reshape(65, 65) >= 0
    assert alone.sum() > 250
    shows_hand = swapped == 0
    differ = shows_hand != alone
    assert np.count_nonzero(differ) <= EDGE_MISMATCH_FRACTION * differ.size
    assert not np.any(differ & ~edge_pixels(alone))
    assert np.all(swapped[~shows_hand] == PART_OFFSET[2])


def test_geometry_behind_the_camera_is_not_drawn():
    cam = pinhole("c", 33, 60.0, eye=[0.0, 0.0, 0.0], target=[0.0, 0.0, 1.0], up=[0, 1, 0])
    behind = pole_sphere_mesh([0.0, 0.0, -3.0], 0.5, 1, axis=[0.0, 0.0, 1.0])
    through = pole_sphere_mesh([0.0, 0.0, 0.0], 0.5, 1, axis=[0.0, 0.0, 1.0])  # around it
    grid = RasterGrid.of(cam, 1.0, (0, 0, 33, 33))
    assert np.all(rasterize_labels([cam], [grid], *_merged([behind])) == -1)
    # Triangles crossing the near plane are dropped, the ones in front are drawn.
    drawn = rasterize_labels([cam], [grid], *_merged([through]))
    want = SceneRenderer([through]).render(cam).person.ravel() > 0
    assert np.count_nonzero(drawn >= 0) > 0
    assert np.all(want[drawn[0] >= 0])


def test_threads_share_the_samples_without_changing_them():
    meshes = two_person_scene()
    cams = golden_cameras()
    grids = [RasterGrid.of(c, 0.5, (10, 20, 120, 110)) for c in cams]
    vertices, faces, persons, labels = _merged(meshes)
    rng = np.random.default_rng(0)
    samples = vertices + rng.normal(0.0, 0.02, size=(7,) + vertices.shape[1:])
    one = rasterize_labels(cams, grids, samples, faces, persons, labels, threads=1)
    three = rasterize_labels(cams, grids, samples, faces, persons, labels, threads=3)
    np.testing.assert_array_equal(one, three)
    assert one.shape == (7, sum(g.shape[0] * g.shape[1] for g in grids))
    for s in range(7):
        alone = rasterize_labels(cams, grids, samples[s : s + 1], faces, persons, labels)
        np.testing.assert_array_equal(alone[0], one[s])


def test_bad_input_is_refused_with_the_field_named():
    meshes = two_person_scene()
    cam = golden_cameras()[0]
    grid = RasterGrid.of(cam, 0.5, (0, 0, cam.width, cam.height))
    vertices, faces, persons, labels = _merged(meshes)
    with pytest.raises(RenderError, match="vertices"):
        rasterize_labels([cam], [grid], vertices[0], faces, persons, labels)
    with pytest.raises(RenderError, match="out of range"):
        rasterize_labels([cam], [grid], vertices, faces + 10**6, persons, labels)
    with pytest.raises(RenderError, match="face_person"):
        rasterize_labels([cam], [grid], vertices, faces, persons[:-1], labels)
    with pytest.raises(RenderError, match="roi"):
        RasterGrid.of(cam, 0.5, (5, 5, 5, 9))


def test_part_map_is_the_ray_cast_part_of_each_labelled_pixel():
    """The appearance fit's part map (rasterised at full resolution): the part the ray caster
    sees at every pixel labelled with the person it shows, off edges; -1 elsewhere."""
    from worker.vision.segmentation.appearance import _part_map_of_meshes

    meshes = two_person_scene()
    for cam in golden_cameras():
        layers = SceneRenderer(meshes).render(cam)
        persons_map = layers.person.copy()
        persons_map[:, : cam.width // 3] = 0  # unlabelled pixels get no part
        got = _part_map_of_meshes(cam, persons_map, meshes)
        want = np.where(persons_map > 0, layers.part, -1)
        differ = got != want
        assert np.count_nonzero(want >= 0) > 0.1 * want.size
        assert np.count_nonzero(differ) <= EDGE_MISMATCH_FRACTION * differ.size
        edges = edge_pixels(label_key(layers.person, layers.part))
        assert not np.any(differ & ~edges)


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_raster_layers_are_the_ray_cast_front_layers(scale):
    """person, part, face, mesh and depth of a two-person render equal the ray caster's off
    label edges; depths agree where both hit (to RASTER_DEPTH_TOL_M: under lens distortion
    the rasteriser interpolates depth across the straight image of a triangle)."""
    from worker.vision.render.raster import raster_layers

    meshes = two_person_scene()
    cams = golden_cameras()
    rois = [None, (10, 5, 120, 100)]
    for cam, roi, got in zip(cams, rois, raster_layers(cams, meshes, scale, rois), strict=True):
        want = SceneRenderer(meshes).render(cam, scale=scale, roi=roi)
        assert got.shape == want.shape and got.roi == want.roi
        edges = edge_pixels(label_key(want.person, want.part))
        for name in ("person", "part", "mesh", "face"):
            a, b = getattr(got, name), getattr(want, name)
            assert a.dtype == b.dtype, name
            differ = a != b
            if name != "face":  # neighbouring triangles of one part differ inside it
                assert not np.any(differ & ~edges), name
        both = np.isfinite(got.depth) & np.isfinite(want.depth) & ~edges
        if not np.any(cam.dist):  # a pinhole: 1/z is linear in the image, exact
            np.testing.assert_allclose(got.depth[both], want.depth[both], atol=1e-5)
        else:  # the sphere's small triangles; the box's 12 huge ones bend by centimetres
            both &= want.mesh == 0
            np.testing.assert_allclose(got.depth[both], want.depth[both], atol=RASTER_DEPTH_TOL_M)
    empty = raster_layers(cams[:1], [], 0.5)[0]
    assert np.all(empty.person == 0) and np.all(empty.part == -1) and np.all(empty.mesh == -1)


def test_load_kernels_leaves_every_kernel_compiled_for_the_render_types():
    """load_kernels (a worker's warm-up) renders one triangle through both entry points, so
    the two kernels Python calls (the others are compiled into them) are loaded with the
    argument types of every later render and none is loaded mid-frame."""
    from worker.vision.render import raster

    raster.load_kernels()
    for kernel in (raster._label_samples, raster._front_view):
        assert len(kernel.signatures) == 1, kernel.__name__
