"""Person finding and template sizing (issue 8): visual hull, clustering, sizing, backgrounds.

Silhouettes are the exact projections of the parametric human's surface (one low-resolution
mesh, built once, stretched to other statures and girths) into a ring of 8 small cameras
like ``troupe synth``'s, filled with OpenCV: no renderer, no background subtraction, so the
tests check the geometry. The temporal background and the bundle's crop option use tiny
bundles.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from worker.vision.body.human_mesh import BodyShape, human_mesh
from worker.vision.body.human_skeleton import DEFAULT_HEIGHT_M, human_skeleton
from worker.vision.bundle import BundleError, load_bundle
from worker.vision.calibration import write_calibration_json
from worker.vision.calibration.ring import synthetic_ring
from worker.vision.foreground import FIND_SILHOUETTE_SETTINGS, Foreground
from worker.vision.foreground.background import (
    MIN_MODE_TOLERANCE,
    BackgroundError,
    mode_tolerance,
    temporal_background,
    temporal_mode,
)
from worker.vision.initialisation.auto import initialise_persons
from worker.vision.initialisation.find_persons import (
    FindPersonsError,
    drop_small_components,
    find_persons,
    holds_trunk,
    repaired_masks,
    split_hull,
)
from worker.vision.initialisation.sizing import measure_shape
from worker.vision.initialisation.visual_hull import carve

IMAGE_PX = 320
"""Side of the test images, pixels (about 1.1 cm per pixel at the ring's centre)."""
CENTRE_TOL_M = 0.1
"""Found centre vs the true pelvis position on the floor, metres."""
HEIGHT_TOL_M = 0.03
GIRTH_TOL = 0.1
PELVIS_IN_HULL_TOL_M = 0.02
"""Distance from a true pelvis joint to the nearest hull voxel centre, metres."""


@pytest.fixture(scope="module")
def body() -> tuple[np.ndarray, np.ndarray]:
    """The default body's surface, (V, 3) metres and (F, 3) faces, at the fewest vertices."""
    mesh = human_mesh(BodyShape(), target_vertices=3000)
    return mesh.vertices, mesh.faces


@pytest.fixture(scope="module")
def ring():
    return synthetic_ring(
        8, IMAGE_PX, IMAGE_PX, radius=4.2, heights=(1.0, 2.2), look_at=(0, 0, 0.95), fov_deg=45.0
    )


def place(vertices, height_m=DEFAULT_HEIGHT_M, girth=1.0, xy=(0.0, 0.0), heading_rad=0.0):
    """The body stretched to ``height_m`` and ``girth`` (x, y scaled by girth * stretch),
    turned about z and moved to ``xy``; also its pelvis joint position (3,) metres."""
    s = height_m / DEFAULT_HEIGHT_M
    scale = np.array([girth * s, girth * s, s])
    c, d = np.cos(heading_rad), np.sin(heading_rad)
    turn = np.array([[c, -d, 0], [d, c, 0], [0, 0, 1]])
    offset = np.array([xy[0], xy[1], 0.0])
    pelvis = human_skeleton(DEFAULT_HEIGHT_M).positions[0] * scale @ turn.T + offset
    return (vertices * scale) @ turn.T + offset, pelvis


def silhouettes(ring, meshes) -> dict[str, np.ndarray]:
    """Exact foreground of every camera: the union of the projected triangles of ``meshes``."""
    masks = {}
    for cam in ring:
        image = np.zeros((cam.height, cam.width), np.uint8)
        for vertices, faces in meshes:
            px = np.rint(cam.project(vertices) * 16).astype(np.int32)  # 4 fractional bits
            cv2.fillPoly(image, list(px[faces]), 1, lineType=cv2.LINE_8, shift=4)
        masks[cam.name] = image > 0
    return masks


def scene(body, ring, persons):
    """Masks and true pelvis positions for persons given as place() keyword dicts."""
    placed = [place(body[0], **p) for p in persons]
    masks = silhouettes(ring, [(v, body[1]) for v, _ in placed])
    return masks, np.array([pelvis for _, pelvis in placed])


TWO_APART = [{"xy": (-0.6, 0.2)}, {"xy": (0.6, -0.2), "height_m": 1.65, "girth": 0.9}]
# Face to face, 0.36 m between the pelvis joints: the chests touch.
TWO_TOUCHING = [{"xy": (0.0, -0.18)}, {"xy": (0.0, 0.18), "heading_rad": np.pi, "height_m": 1.68}]
THREE = [
    {"xy": (-0.8, 0.5)},
    {"xy": (0.7, 0.6), "height_m": 1.62, "girth": 0.9},
    {"xy": (0.0, -0.9), "height_m": 1.86, "girth": 1.15, "heading_rad": 1.0},
]


def test_hull_contains_the_true_pelvis_positions(body, ring) -> None:
    masks, pelvis = scene(body, ring, TWO_APART)
    hull = carve(ring, masks)
    assert hull.points.shape[1] == 3 and hull.voxel_m == pytest.approx(0.02)
    for p in pelvis:
        assert np.linalg.norm(hull.points - p, axis=1).min() <= PELVIS_IN_HULL_TOL_M
    # nothing far from the persons: every voxel within reach (A-pose hands: 0.72 m) of a pelvis
    far = np.linalg.norm(hull.points[:, None, :2] - pelvis[None, :, :2], axis=2).min(axis=1)
    assert far.max() < 0.8


@pytest.mark.parametrize("layout", ["two_apart", "two_touching", "three"])
def test_finds_every_person_near_the_pelvis(body, ring, layout) -> None:
    persons = {"two_apart": TWO_APART, "two_touching": TWO_TOUCHING, "three": THREE}[layout]
    masks, pelvis = scene(body, ring, persons)
    estimated = find_persons(ring, masks)  # count estimated
    given = split_hull(drop_small_components(carve(ring, masks)), count=len(persons))
    for found in (estimated, given):
        assert len(found) == len(persons)
        keys = [(float(p.centre_xy[0]), float(p.centre_xy[1])) for p in found]
        assert keys == sorted(keys)  # documented order: x, then y
        for p in pelvis:
            error = min(np.linalg.norm(c.centre_xy - p[:2]) for c in found)
            assert error <= CENTRE_TOL_M


@pytest.mark.parametrize("height_m, girth", [(1.80, 1.1), (1.62, 0.9)])
def test_sizing_recovers_height_and_girth(body, ring, height_m, girth) -> None:
    masks, _ = scene(body, ring, [{"xy": (0.3, -0.2), "height_m": height_m, "girth": girth}])
    (candidate,) = find_persons(ring, masks, count=1)
    shape = measure_shape(candidate, ring, masks)
    assert shape.height_m == pytest.approx(height_m, abs=HEIGHT_TOL_M)
    assert shape.girth == pytest.approx(girth, abs=GIRTH_TOL)


def test_sizing_tolerates_one_view_that_lost_the_head(body, ring) -> None:
    masks, _ = scene(body, ring, [{"xy": (0.0, 0.0), "height_m": 1.80}])
    first = ring.cameras[0]
    top = np.nonzero(masks[first.name].any(axis=1))[0].min()
    masks[first.name][top : top + 12] = False  # the head's pixels gone in one view
    (candidate,) = find_persons(ring, masks, count=1)
    assert measure_shape(candidate, ring, masks).height_m == pytest.approx(1.80, abs=HEIGHT_TOL_M)


def test_holes_through_the_trunk_are_filled_before_the_hull_is_split(body, ring) -> None:
    """Real silhouettes have holes where clothes or skin match the background (Pose2Sim: the
    walking man's shorts and chest). A vertical slot punched through the trunk's silhouette in
    every view carves the trunk's columns apart, so the strict hull holds no trunk; the finder
    fills the masks' enclosed holes and finds the one person at his height again."""
    masks, pelvis = scene(body, ring, [{"xy": (0.2, 0.1), "height_m": 1.80}])
    scale = 1.80 / DEFAULT_HEIGHT_M
    slot = np.array([[0.2, 0.1, 0.8 * scale], [0.2, 0.1, 1.25 * scale]])
    for cam in ring:
        (a, b) = np.rint(cam.project(slot)).astype(int)
        cv2.line(masks[cam.name].view(np.uint8), tuple(a), tuple(b), 0, thickness=5)
    assert not holds_trunk(drop_small_components(carve(ring, masks)))
    (candidate,) = find_persons(ring, masks)
    assert candidate.repair is not None and candidate.repair.widened_px == 0
    assert np.linalg.norm(candidate.centre_xy - pelvis[0, :2]) <= CENTRE_TOL_M
    assert measure_shape(candidate, ring, masks).height_m == pytest.approx(1.80, abs=HEIGHT_TOL_M)


def test_a_hull_that_holds_a_trunk_is_not_repaired(body, ring) -> None:
    masks, _ = scene(body, ring, TWO_APART)
    assert all(c.repair is None for c in find_persons(ring, masks))


def test_repaired_masks_fill_holes_then_widen_by_a_share_of_the_diagonal() -> None:
    mask = np.zeros((300, 400), bool)  # diagonal 500 px
    mask[100:200, 100:200] = True
    mask[140:160, 140:160] = False  # an enclosed hole
    mask[100:120, 100:105] = False  # a notch open to the outside: no hole
    filled, widest = repaired_masks({"c": mask}, 0.0)
    assert widest == 0
    assert filled["c"][140:160, 140:160].all() and not filled["c"][100:120, 100:105].any()
    wide, widest = repaired_masks({"c": mask}, 0.01)
    assert widest == 5
    assert wide["c"][150, 95] and not wide["c"][150, 94]  # 5 px to the left, not 6
    assert wide["c"][100:120, 100:105].all()


def _tiny_bundle(root: Path, n_frames: int, width_extra: int = 0) -> tuple[np.ndarray, list]:
    """A 4-camera bundle of 64 x 48 frames: a textured background and a bright square that
    moves every frame; returns the background and per-frame square boxes (x0, y0)."""
    cal = synthetic_ring(4, 64, 48)
    root.mkdir(parents=True)
    write_calibration_json(cal, root / "calibration.json")
    rng = np.random.default_rng(0)
    background = rng.integers(40, 200, size=(48, 64 + width_extra, 3), dtype=np.uint8)
    boxes = [(4 + 9 * f, 10 + 3 * f) for f in range(n_frames)]
    for cam in cal:
        (root / "cameras" / cam.name).mkdir(parents=True)
        for f, (x, y) in enumerate(boxes):
            frame = background.copy()
            frame[y : y + 12, x : x + 12] = (250, 30, 250)
            Image.fromarray(frame).save(root / "cameras" / cam.name / f"{f:06d}.png")
    return background, boxes


def test_temporal_background_recovers_the_empty_scene(tmp_path: Path) -> None:
    background, boxes = _tiny_bundle(tmp_path / "b", n_frames=5)
    bundle = load_bundle(tmp_path / "b")
    empty = temporal_background(bundle, bundle.cameras[0], samples=25)
    assert empty.dtype == np.uint8 and empty.shape == (48, 64, 3)
    np.testing.assert_array_equal(empty, background)
    masks = Foreground(bundle, FIND_SILHOUETTE_SETTINGS, given_masks=False).by_camera(2)
    x, y = boxes[2]
    truth = np.zeros((48, 64), bool)
    truth[y : y + 12, x : x + 12] = True
    for mask in masks.values():
        assert (mask & truth).sum() / (mask | truth).sum() > 0.9


def test_temporal_mode_keeps_the_scene_where_a_moving_person_covers_most_samples() -> None:
    # One pixel, 9 samples: the scene (grey 100, noise +-2) in 3 of them, a textured person
    # in 6, never twice in the same colour. The median is one of the person's colours.
    scene = [98, 100, 102]
    person = [30, 150, 175, 200, 225, 250]
    values = np.array(scene + person, dtype=np.uint8)
    stack = np.repeat(values[:, None, None, None], 3, axis=3)  # (9, 1, 1, 3)
    assert np.median(values) == 150
    np.testing.assert_array_equal(temporal_mode(stack, 3), np.full((1, 1, 3), 100, np.uint8))
    with pytest.raises(BackgroundError):
        temporal_mode(np.zeros((0, 4, 4, 3), np.uint8))


def test_mode_tolerance_follows_the_noise() -> None:
    rng = np.random.default_rng(0)
    scene = rng.integers(40, 200, size=(1, 64, 64, 3)).astype(np.float64)
    clean = np.repeat(scene, 9, axis=0).astype(np.uint8)
    assert mode_tolerance(clean) == MIN_MODE_TOLERANCE
    # Gaussian noise of std 4 grey levels: the tolerance covers ~99 % of the scene's sample
    # pairs (4.1 std) and stays well below the gap between unrelated colours.
    noisy = np.clip(scene + rng.normal(0.0, 4.0, size=(9, 64, 64, 3)), 0, 255).astype(np.uint8)
    tolerance = mode_tolerance(noisy)
    assert 16 <= tolerance <= 24
    np.testing.assert_allclose(temporal_mode(noisy)[0].astype(float), scene[0, 0], atol=4.0)


def test_frames_a_few_pixels_wider_than_calibrated_can_be_cropped(tmp_path: Path) -> None:
    _tiny_bundle(tmp_path / "b", n_frames=2, width_extra=3)
    with pytest.raises(BundleError) as excinfo:
        load_bundle(tmp_path / "b")
    assert "image is 67 x 48 (W x H) but the calibration" in excinfo.value.problems[0]
    assert "size_mismatch='crop'" in str(excinfo.value)
    bundle = load_bundle(tmp_path / "b", size_mismatch="crop")
    assert bundle.image(bundle.cameras[0], 1).shape == (48, 64, 3)
    assert bundle.crops == {cam: (64, 48) for cam in bundle.cameras}
    assert len(bundle.warnings) == 4 and "cropped" in bundle.warnings[0]
    json.dumps(bundle.warnings)


def test_no_person_against_a_temporal_background_says_why(tmp_path: Path) -> None:
    # One frame and no plate: the estimated empty scene is the frame, so nothing is foreground.
    _tiny_bundle(tmp_path / "b", n_frames=1)
    bundle = load_bundle(tmp_path / "b")
    with pytest.raises(FindPersonsError) as excinfo:
        initialise_persons(bundle, persons="auto")
    message = str(excinfo.value)
    assert message.startswith("the visual hull is empty")
    assert "cameras cam00, cam01, cam02, cam03 have no plate (backgrounds/<cam>.png)" in message
    assert "estimated from 1 of the sequence's 1 frames" in message
    # the learned masks were asked first (they find nobody in this drawn bundle)
    assert "the learned person masks found nobody in them" in message
