"""3D shape prior of paper Sec. 5.2.1-5.2.2 (worker.vision.segmentation.shape_prior).

Constructed scenes, one camera on the -y axis looking along +y (world z up):

* Fig. 7: a hand (person 1, a small sphere) inside another person's chest (person 2, a big
  sphere). The normal render shows only the chest; the back-face swap rule gives the hand's
  pixels to person 1.
* Fig. 5: an arm of person 1 hidden behind person 2 in the previous frame reappears beside
  person 2; the pose samples of the 3D prior reach it, the projection of the previous frame
  does not.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from worker.vision.body.skeleton import Joint, Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.cameras import Camera
from worker.vision.render import RenderLayers, RenderMesh, SceneRenderer
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.proxy import build_proxy, skin_lbs_batch
from worker.vision.segmentation.settings import ShapePriorSettings
from worker.vision.segmentation.shape_prior import (
    accumulate,
    combined_labels,
    compute_shape_prior,
    sample_relative_transforms,
    sample_weights,
    view_energy,
)
from worker.vision.segmentation.state import PersonState, SegmentationShapeError

#: Image size of the constructed camera, pixels.
IMAGE_PX = 128
#: Camera distance from the origin along -y, metres.
CAMERA_DISTANCE_M = 3.0
#: Prior probabilities are float32 sums of weights.
PROBABILITY_ATOL = 1e-5
#: Energies are float64 sums of fractions, grid pixels.
ENERGY_ATOL = 1e-9
#: Part of the reappearing arm whose prior must favour its person (fraction of its pixels).
MIN_ARM_PIXELS_FAVOURED = 0.8


def _camera() -> Camera:
    f = IMAGE_PX * 1.2
    c = (IMAGE_PX - 1) / 2.0
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    centre = np.array([0.0, -CAMERA_DISTANCE_M, 0.0])
    return Camera(
        "front",
        IMAGE_PX,
        IMAGE_PX,
        np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]]),
        np.zeros(5),
        R,
        -R @ centre,
    )


def _template(name: str, pieces: list[tuple[trimesh.Trimesh, int, int]], joints) -> BodyTemplate:
    """A BodyTemplate from closed meshes, each (mesh, part, bone) rigidly bound to one bone."""
    vertices, faces, parts, bones = [], [], [], []
    offset = 0
    for mesh, part, bone in pieces:
        vertices.append(mesh.vertices)
        faces.append(mesh.faces + offset)
        parts.append(np.full(len(mesh.vertices), part))
        bones.append(np.full(len(mesh.vertices), bone))
        offset += len(mesh.vertices)
    skeleton = Skeleton(joints)
    bone = np.concatenate(bones)
    weights = np.zeros((len(bone), skeleton.n_joints))
    weights[np.arange(len(bone)), bone] = 1.0
    part_names = tuple(f"part{j}" for j in range(max(p for _, p, _ in pieces) + 1))
    return BodyTemplate(
        name,
        skeleton,
        np.concatenate(vertices),
        np.concatenate(faces),
        weights,
        part_names,
        np.concatenate(parts),
    )


def _sphere(radius: float, centre) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    mesh.apply_translation(centre)
    return mesh


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    return box


def _rigid_person(pid: int, mesh: trimesh.Trimesh) -> PersonState:
    template = _template(f"p{pid}", [(mesh, 0, 0)], [Joint("root", -1, np.zeros(3))])
    return PersonState(pid, template, np.zeros(6))


def _foreground(camera: Camera, persons: list[PersonState]) -> np.ndarray:
    meshes = [RenderMesh(p.surface(), p.template.faces, p.person_id) for p in persons]
    return SceneRenderer(meshes).render(camera).person > 0


# ------------------------------------------------------------------------- Sec. 5.2.2
def _hand_in_chest() -> tuple[PersonState, PersonState, np.ndarray]:
    hand = _rigid_person(1, _sphere(0.08, [0.0, -0.1, 0.0]))
    chest = _rigid_person(2, _sphere(0.3, [0.0, 0.0, 0.0]))
    # Pixels whose ray passes through the hand: render the hand alone.
    cam = _camera()
    alone = SceneRenderer([RenderMesh(hand.surface(), hand.template.faces, 1)]).render(cam)
    return hand, chest, alone.person > 0


def test_back_face_rule_gives_a_hand_inside_a_chest_to_its_person():
    hand, chest, hand_pixels = _hand_in_chest()
    cam = _camera()
    meshes = [
        RenderMesh(p.surface(), p.template.faces, p.person_id, np.zeros(len(p.template.faces)))
        for p in (hand, chest)
    ]
    layers = SceneRenderer(meshes).render(cam, back_faces=True)
    offset = np.zeros(256, dtype=np.int64)
    offset[[1, 2]] = [0, 1]  # label 0: the hand (person 1), label 1: the chest (person 2)
    normal = combined_labels(layers, offset, swap=False)
    swapped = combined_labels(layers, offset, swap=True)
    assert hand_pixels.sum() > 20
    assert np.all(normal[hand_pixels] == 1)  # only the chest is visible
    assert np.all(swapped[hand_pixels] == 0)  # the hand shows through
    assert np.all(swapped[~hand_pixels] == normal[~hand_pixels])


def test_back_face_rule_keeps_the_label_within_one_person():
    """Front and back hits of the same person keep the normal label (Fig. 7(e), the face pixel
    labelled chest by culling alone)."""
    shape = (1, 3)
    layers = RenderLayers(
        depth=np.ones(shape, np.float32),
        person=np.array([[1, 1, 2]], np.uint8),
        part=np.array([[0, 0, 0]], np.int16),
        face=np.zeros(shape, np.int32),
        mesh=np.zeros(shape, np.int16),
        camera_name="c",
        scale=1.0,
        roi=(0, 0, 3, 1),
        back_depth=np.ones(shape, np.float32),
        back_person=np.array([[1, 2, 0]], np.uint8),
        back_part=np.array([[1, 0, 0]], np.int16),
        back_face=np.zeros(shape, np.int32),
        back_mesh=np.zeros(shape, np.int16),
    )
    offset = np.zeros(256, dtype=np.int64)
    offset[[1, 2]] = [0, 2]
    # pixel 0: same person, other part -> kept; pixel 1: other person -> swapped;
    # pixel 2: no back hit -> kept.
    np.testing.assert_array_equal(combined_labels(layers, offset, swap=True), [[0, 2, 2]])


@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_shape_prior_puts_the_hand_inside_the_chest_on_its_person(renderer):
    hand, chest, hand_pixels = _hand_in_chest()
    cam = _camera()
    fg = _foreground(cam, [hand, chest])
    still = dict(n_samples=4, sigma_translation_m=0.0, sigma_rotation_rad=0.0, sigma_joint_rad=0.0)
    for swap, expected in ((True, 1.0), (False, 0.0)):
        settings = ShapePriorSettings(
            grid_px=IMAGE_PX, roi_margin_px=2, back_face_swap=swap, renderer=renderer, **still
        )
        prior = compute_shape_prior([cam], [fg], [hand, chest], settings)
        view = prior.views["front"]
        x0, y0, x1, y1 = view.roi
        assert view.scale == pytest.approx(1.0)
        hand_prob = view.probabilities[0][hand_pixels[y0:y1, x0:x1]]  # label 0 = the hand
        np.testing.assert_allclose(hand_prob, expected, atol=PROBABILITY_ATOL)


# ------------------------------------------------------------------------- Sec. 5.2.1
SHOULDER = np.array([0.2, 0.0, 0.3])
#: Shoulder angle of the next frame, radians.
ARM_RAISED_RAD = -0.6


def _arm_scene() -> tuple[PersonState, PersonState, PersonState]:
    """Person 1 (torso + arm on a 1-DoF shoulder) behind person 2's board; returns person 1
    at frame t (arm down, hidden), person 1 at t+1 (arm raised beside the board), person 2."""
    torso = _box([-0.2, -0.1, -0.5], [0.2, 0.1, 0.3])
    arm = _box([0.2, -0.06, -0.5], [0.32, 0.06, 0.3])  # hanging down from the shoulder
    joints = [
        Joint("root", -1, np.zeros(3)),
        Joint("shoulder", 0, SHOULDER, axes=np.array([[0.0, 1.0, 0.0]])),
    ]
    template = _template("p1", [(torso, 0, 0), (arm, 1, 1)], joints)
    # About +y, negative angles swing the arm out towards +x: at -0.15 rad it is still hidden,
    # at -0.6 rad (the next frame) its lower half shows beside the board.
    down = PersonState(1, template, np.r_[np.zeros(6), -0.15])
    raised = PersonState(1, template, np.r_[np.zeros(6), ARM_RAISED_RAD])
    board = _rigid_person(2, _box([-0.42, -0.6, -0.6], [0.42, -0.4, 0.6]))
    return down, raised, board


def test_3d_prior_reaches_an_arm_that_was_hidden():
    down, raised, board = _arm_scene()
    cam = _camera()
    fg = _foreground(cam, [raised, board])
    board_alone = SceneRenderer([RenderMesh(board.surface(), board.template.faces, 2)]).render(cam)
    arm_pixels = fg & (board_alone.person == 0)  # the arm beside the board at t+1
    assert arm_pixels.sum() > 30
    settings = ShapePriorSettings(
        n_samples=120,
        grid_px=IMAGE_PX,
        sigma_joint_rad=0.3,
        sigma_rotation_rad=0.0,
        sigma_translation_m=0.0,
        roi_margin_px=4,
    )
    prior = compute_shape_prior([cam], [fg], [down, board], settings)
    view = prior.views["front"]
    x0, y0, x1, y1 = view.roi
    person1 = view.probabilities[0:2].sum(axis=0)  # labels 0, 1: person 1's parts
    person2 = view.probabilities[2]
    crop = arm_pixels[y0:y1, x0:x1]
    favoured = np.mean(person1[crop] > person2[crop])
    assert favoured >= MIN_ARM_PIXELS_FAVOURED
    # The previous frame's projection alone (sample 0, Theta^t) gives those pixels nothing.
    still = settings.model_copy(update={"n_samples": 1})
    flat = compute_shape_prior([cam], [fg], [down, board], still).views["front"]
    assert np.all(flat.probabilities[0:2].sum(axis=0)[crop] < PROBABILITY_ATOL)


# ------------------------------------------------------------------------- pieces
def test_sample_zero_is_the_previous_pose_and_others_move_rigidly():
    down, _, _ = _arm_scene()
    settings = ShapePriorSettings(
        sigma_joint_rad=0.1, sigma_rotation_rad=0.1, sigma_translation_m=0.05
    )
    T = sample_relative_transforms(down, 5, settings, np.random.default_rng(0))
    assert T.shape == (5, 2, 4, 4)
    np.testing.assert_allclose(T[0], np.repeat(np.eye(4)[None], 2, axis=0), atol=1e-12)
    R = T[1:, :, :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    assert np.abs(T[1:] - np.eye(4)).max() > 1e-3


def test_batched_skinning_of_a_rigid_proxy():
    down, raised, _ = _arm_scene()
    proxy = build_proxy(down.template, 0)
    T = down.relative_transforms(raised.theta[None])
    out = skin_lbs_batch(proxy.vertices_of(down.surface()), proxy.bones, proxy.bone_weights, T)
    np.testing.assert_allclose(out[0], proxy.vertices_of(raised.surface()), atol=1e-12)
    with pytest.raises(SegmentationShapeError, match=r"expected shape \(N, J, 4, 4\)"):
        skin_lbs_batch(proxy.vertices_of(down.surface()), proxy.bones, proxy.bone_weights, T[0])


def test_view_energy_is_eq_20():
    # Labels: person 0 has parts 0 (4 px) and 1 (1 px); one foreground pixel uncovered.
    labels = np.array([[0, 0, 0, 0, 1, -1, -1]], dtype=np.int16)
    foreground = np.array([[1, 1, 1, 0, 0, 1, 0]], dtype=np.float32)
    person_of = np.array([0, 0])
    # E_F = 1 (the uncovered foreground pixel); E_B: part 0 outside 1 px * Z_k/Z_b = 5/4,
    # part 1 outside 1 px * 5/1.
    assert view_energy(labels, foreground, person_of, 1) == pytest.approx(
        1 + 5 / 4 + 5, abs=ENERGY_ATOL
    )
    assert view_energy(labels, foreground, person_of, 1, part_area_weighting=False) == (
        pytest.approx(1 + 1 + 1, abs=ENERGY_ATOL)
    )


def test_sample_weights_reach_the_target_effective_size():
    energies = np.random.default_rng(0).uniform(1e3, 5e3, 300)
    settings = ShapePriorSettings(target_ess_fraction=0.1)
    weights, beta = sample_weights(energies, settings)
    assert np.sum(weights) == pytest.approx(1.0)
    assert 1.0 / np.sum(weights**2) == pytest.approx(30.0, rel=0.01)
    assert np.argmax(weights) == np.argmin(energies)
    paper, beta_paper = sample_weights(energies, settings.model_copy(update={"weighting": "paper"}))
    assert beta_paper == 1.0 and paper.max() == pytest.approx(1.0, abs=1e-3)  # the best only


def test_accumulate_is_eq_22():
    maps = np.array([[[0, 1, -1]], [[0, 0, 1]]], dtype=np.int16)  # 2 samples, 1 x 3 grid
    prior = accumulate(maps, np.array([0.25, 0.75]), 2)
    np.testing.assert_allclose(prior[0], [[1.0, 0.75, 0.0]], atol=PROBABILITY_ATOL)
    np.testing.assert_allclose(prior[1], [[0.0, 0.25, 0.75]], atol=PROBABILITY_ATOL)


def test_label_space_layout():
    down, _, board = _arm_scene()
    space = LabelSpace.of([down, board])
    assert space.n_labels == 3
    np.testing.assert_array_equal(space.label_person, [1, 1, 2])
    np.testing.assert_array_equal(space.label_part, [0, 1, 0])


def test_prior_is_the_same_when_its_samples_are_split_over_workers():
    """compute_shape_prior(executor=...) renders runs of samples elsewhere (ray casting; the
    rasteriser's threads share them in-process): the same prior."""
    from concurrent.futures import ThreadPoolExecutor

    down, _, board = _arm_scene()
    cam = _camera()
    fg = _foreground(cam, [down, board])
    settings = ShapePriorSettings(n_samples=7, grid_px=32, roi_margin_px=4, renderer="raycast")
    serial = compute_shape_prior([cam], [fg], [down, board], settings)
    with ThreadPoolExecutor(3) as pool:
        pooled = compute_shape_prior([cam], [fg], [down, board], settings, executor=pool)
    np.testing.assert_array_equal(serial.energies, pooled.energies)
    np.testing.assert_array_equal(
        serial.views["front"].probabilities, pooled.views["front"].probabilities
    )


@pytest.mark.parametrize("scene", ["hand_in_chest", "arm"])
def test_part_box_footprints_leave_the_prior_as_casting_every_ray(scene, monkeypatch):
    """Rays outside every part box are not cast and rays outside two persons' boxes are not
    searched for back faces (ray_footprints.py): the prior is the same as casting and
    searching all rays."""
    from worker.vision.segmentation import ray_footprints

    cam = _camera()
    if scene == "hand_in_chest":
        hand, chest, _ = _hand_in_chest()
        persons = [hand, chest]
    else:
        down, _, board = _arm_scene()
        persons = [down, board]
    fg = _foreground(cam, persons)
    settings = ShapePriorSettings(
        n_samples=12,
        grid_px=48,
        roi_margin_px=4,
        sigma_joint_rad=0.2,
        proxy_faces=0,
        renderer="raycast",  # the footprints limit the rays cast
    )
    met = []
    persons_met = ray_footprints.PartBoxFootprints.persons_met

    def record(self, samples):
        met.append(persons_met(self, samples))
        return met[-1]

    monkeypatch.setattr(ray_footprints.PartBoxFootprints, "persons_met", record)
    limited = compute_shape_prior([cam], [fg], persons, settings)
    assert 0 < np.mean(met[0] >= 2) < np.mean(met[0] >= 1) < 1  # both limits take effect

    def everything(self, samples):
        return np.full((samples[0].shape[0], self.gather.shape[0]), 2, dtype=np.uint8)

    monkeypatch.setattr(ray_footprints.PartBoxFootprints, "persons_met", everything)
    full = compute_shape_prior([cam], [fg], persons, settings)
    np.testing.assert_array_equal(limited.energies, full.energies)
    np.testing.assert_array_equal(
        limited.views["front"].probabilities, full.views["front"].probabilities
    )
