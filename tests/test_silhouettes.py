"""Background subtraction (paper Sec. 3) against ground-truth masks of a rendered studio scene
with sensor noise and a soft shadow."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from worker.vision.body.human_template import human_template
from worker.vision.calibration.ring import synthetic_ring
from worker.vision.foreground.settings import SilhouetteSettings
from worker.vision.foreground.subtraction import (
    SilhouetteError,
    colour_distance,
    foreground_mask,
    open_by_reconstruction,
    remove_small_components,
)
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.synth.scene import (
    LIGHT_DIRECTION,
    Studio,
    add_sensor_noise,
    cloth_texture,
    clothing_palettes,
    face_shading,
)

# Tolerances and scene parameters, all in one place.
MIN_IOU = 0.97  # brief: IoU against the ground-truth mask, every view
MIN_IOU_NOISY = 0.95  # with almost twice the sensor noise
MAX_SHADOW_FOREGROUND = 0.01  # share of the shadowed floor taken for foreground
NO_SHADOW_TEST_MAX_IOU = 0.8  # without the shadow test the same scene fails clearly
RATIO_TOL = 1e-5  # brightness ratio of a scaled colour
N_CAMERAS = 4
SIZE_PX = 400
SENSOR_NOISE_GREY = 4.0  # std of the sensor noise, grey levels
NOISY_SENSOR_GREY = 7.0
SHADOW_DEPTH = 0.45  # the shadow darkens the floor by up to this share (ratio 0.55)
SHADOW_BLUR_FRACTION = 1.0 / 80.0  # soft shadow edge, fraction of the image size


def _views():
    calibration = synthetic_ring(
        N_CAMERAS,
        SIZE_PX,
        SIZE_PX,
        radius=4.2,
        heights=(1.0, 2.2),
        look_at=(0, 0, 0.95),
        fov_deg=52,
        seed=0,
    )
    return list(calibration.cameras)


def _shadow(camera, posed: np.ndarray) -> np.ndarray:
    """(H, W) float32 in [0, 1]: the body's vertices cast along the key light onto the floor
    z = 0, splatted and blurred into a soft shadow."""
    light = LIGHT_DIRECTION / np.linalg.norm(LIGHT_DIRECTION)
    floor = posed - (posed[:, 2:3] / light[2]) * light[None, :]
    pixels, depth = camera.project_with_depth(floor)
    inside = (depth > 0) & np.all((pixels >= 0) & (pixels < SIZE_PX), axis=1)
    shadow = np.zeros((SIZE_PX, SIZE_PX), np.float32)
    for p in np.rint(pixels[inside]).astype(int):
        cv2.circle(shadow, (int(p[0]), int(p[1])), max(2, SIZE_PX // 100), 1.0, -1)
    shadow = cv2.GaussianBlur(shadow, (0, 0), SIZE_PX * SHADOW_BLUR_FRACTION)
    return np.clip(shadow * 1.5, 0.0, 1.0)


@pytest.fixture(scope="module")
def studio_frames():
    """Per view: (frame without noise (H, W, 3) float, plate uint8, truth mask, shadow)."""
    palette = clothing_palettes(1, np.random.default_rng(0), similar_tones=False, identical=False)
    template = human_template(colors=palette[0])
    skeleton = template.skeleton
    theta = skeleton.zero_pose()
    theta[skeleton.dof_slices[skeleton.index["shoulder_l"]].start + 1] = 0.3
    theta[skeleton.dof_slices[skeleton.index["hip_r"]].start] = 0.3
    posed = template.pose(theta)
    faces = template.faces
    # per-face colour: part albedo x printed pattern x Lambert shading (as the synth bundles)
    albedo = template.colors[faces].mean(axis=1)
    pattern = cloth_texture(template.vertices[faces].mean(axis=1), np.array([0.3, 1.1, 2.0]))
    colour = albedo * (pattern * face_shading(posed, faces))[:, None]
    renderer = SceneRenderer([RenderMesh(posed, faces, 1)])
    studio = Studio(np.random.default_rng(1))
    out = []
    for camera in _views():
        plate = studio.background(camera)
        layers = renderer.render(camera)
        truth = layers.person > 0
        shadow = _shadow(camera, posed)
        frame = plate * (1.0 - SHADOW_DEPTH * shadow)[..., None]
        frame[truth] = colour[layers.face[truth]]
        plate_u8 = add_sensor_noise(plate, 0.0, np.random.default_rng(2))
        out.append((frame, plate_u8, truth, shadow))
    return out


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _masks(studio_frames, noise: float, settings: SilhouetteSettings):
    for k, (frame, plate, truth, shadow) in enumerate(studio_frames):
        image = add_sensor_noise(frame, noise, np.random.default_rng([3, k]))
        yield image, foreground_mask(image, plate, settings), truth, shadow


def test_foreground_matches_ground_truth(studio_frames, artifacts):
    ious = []
    sheet = []
    for image, mask, truth, shadow in _masks(
        studio_frames, SENSOR_NOISE_GREY, SilhouetteSettings()
    ):
        ious.append(_iou(mask, truth))
        shadowed_floor = (shadow > 0.3) & ~truth
        assert shadowed_floor.sum() > 500  # the shadow is really there
        assert (mask & shadowed_floor).sum() <= MAX_SHADOW_FOREGROUND * shadowed_floor.sum()
        errors = np.zeros(truth.shape + (3,), np.uint8)
        errors[mask & truth] = (90, 90, 90)
        errors[mask & ~truth] = (0, 0, 255)  # false foreground: red (BGR)
        errors[~mask & truth] = (0, 255, 0)  # missed: green
        sheet.append(np.hstack([cv2.cvtColor(image, cv2.COLOR_RGB2BGR), errors]))
    cv2.imwrite(str(artifacts / "silhouettes_background_subtraction.png"), np.vstack(sheet[:2]))
    assert min(ious) >= MIN_IOU, f"IoU per view {np.round(ious, 4)}"


def test_foreground_with_stronger_noise(studio_frames):
    ious = [
        _iou(mask, truth)
        for _, mask, truth, _ in _masks(studio_frames, NOISY_SENSOR_GREY, SilhouetteSettings())
    ]
    assert min(ious) >= MIN_IOU_NOISY, f"IoU per view {np.round(ious, 4)}"


def test_the_shadow_test_is_what_removes_the_shadow(studio_frames):
    no_shadow_test = SilhouetteSettings(shadow_brightness_range=(1.0, 1.0))
    ious = [
        _iou(mask, truth)
        for _, mask, truth, _ in _masks(studio_frames, SENSOR_NOISE_GREY, no_shadow_test)
    ]
    assert max(ious) < NO_SHADOW_TEST_MAX_IOU


def test_colour_distance_splits_brightness_and_chromaticity():
    rng = np.random.default_rng(0)
    plate = rng.uniform(40, 220, size=(8, 8, 3)).astype(np.uint8)
    darker = np.rint(plate * 0.6).astype(np.uint8)  # a shadow: same hue, 60 % brightness
    ratio, cd, distance = colour_distance(darker, plate, chroma_weight=2.0)
    assert np.allclose(ratio, 0.6, atol=0.01)
    assert np.all(cd < 2.0)  # rounding only
    hue = plate[..., ::-1]  # same brightness order of magnitude, other colour
    _, cd_hue, _ = colour_distance(hue, plate, chroma_weight=2.0)
    assert np.median(cd_hue) > 10 * np.median(cd)
    scaled = plate.astype(np.float64) / 255.0
    ratio_f, _, _ = colour_distance(scaled * 0.5, scaled, chroma_weight=2.0)
    assert np.allclose(ratio_f, 0.5, atol=RATIO_TOL)


def test_small_components_and_holes():
    mask = np.zeros((60, 60), bool)
    mask[10:50, 10:50] = True
    mask[20:22, 20:22] = False  # a 4 px hole: filled
    mask[2:4, 55:57] = True  # a 4 px speck: removed
    mask[30:40, 30:40] = False  # a 100 px hole: kept
    out = remove_small_components(mask, 80)
    assert out[20:22, 20:22].all() and not out[2:4, 55:57].any()
    assert not out[30:40, 30:40].any() and out[10:30, 10:50].all()


def test_opening_by_reconstruction_keeps_thin_attached_parts():
    mask = np.zeros((60, 60), bool)
    mask[10:40, 10:30] = True  # the body
    mask[20:22, 30:55] = True  # a 2 px thin arm attached to it
    mask[50:52, 5:20] = True  # a 2 px thin streak on its own
    out = open_by_reconstruction(mask, 2)
    assert out[20:22, 30:55].all() and out[10:40, 10:30].all()
    assert not out[50:52, 5:20].any()


def test_rejects_mismatched_images():
    with pytest.raises(SilhouetteError, match="background plate is"):
        foreground_mask(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(SilhouetteError, match=r"expected shape \(H, W, 3\)"):
        foreground_mask(np.zeros((4, 4), np.uint8), np.zeros((4, 4), np.uint8))
