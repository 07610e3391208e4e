"""What a synthetic studio looks like: clothing colours, the textured room, shading, and the
imperfections of real footage (sensor noise, silhouette noise, calibration jitter, cloth wobble).

Everything here is deterministic given a ``numpy.random.Generator``.
"""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

from worker.vision.body.human_skeleton import BODY_PARTS
from worker.vision.cameras import Camera

#: Radius of the cylindrical studio wall around the capture volume, metres.
WALL_RADIUS_M = 6.0
#: Height of the studio wall, metres (above it: a dark ceiling).
WALL_HEIGHT_M = 3.5
#: Side of the floor's checker squares, metres.
FLOOR_SQUARE_M = 0.5
#: Direction towards the key light (world, unit after normalisation), z up.
LIGHT_DIRECTION = np.array([0.3, -0.5, 0.8])
#: Ambient share of the shading, in [0, 1].
AMBIENT = 0.35
#: Amplitude of the fine texture printed on clothes (relative brightness).
CLOTH_TEXTURE_AMPLITUDE = 0.18
#: Spatial wavelength of the clothing texture, metres.
CLOTH_TEXTURE_WAVELENGTH_M = 0.06

_SHIRT = {"torso", "upper_arm_l", "upper_arm_r", "lower_arm_l", "lower_arm_r"}
_TROUSERS = {"pelvis", "thigh_l", "thigh_r", "shank_l", "shank_r"}
_SKIN = {"head", "hand_l", "hand_r"}
_SHOES = {"foot_l", "foot_r"}


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, np.clip(s, 0, 1), np.clip(v, 0, 1)))


def clothing_palettes(
    n_persons: int, rng: np.random.Generator, *, similar_tones: bool, identical: bool
) -> list[dict[str, np.ndarray]]:
    """Per person, an RGB colour in [0, 1] for every body part (BODY_PARTS).

    Shirt parts share a hue with small per-part shifts (so parts stay separable, as the
    per-part appearance models of eq. (16) expect), trousers another, skin and shoes their own.
    similar_tones: all persons' clothes within a narrow hue band (the hard case).
    identical: person 2 wears exactly person 1's clothes.
    """
    base_hue = rng.uniform(0, 1)
    palettes: list[dict[str, np.ndarray]] = []
    for k in range(n_persons):
        if identical and k == 1:
            palettes.append({p: c.copy() for p, c in palettes[0].items()})
            continue
        if similar_tones:
            shirt_h = base_hue + rng.uniform(-0.04, 0.04)
            trousers_h = base_hue + 0.5 + rng.uniform(-0.04, 0.04)
        else:
            shirt_h = base_hue + k / max(n_persons, 1) + rng.uniform(-0.05, 0.05)
            trousers_h = shirt_h + 0.35 + rng.uniform(-0.1, 0.1)
        skin = _hsv(0.07 + rng.uniform(-0.02, 0.02), rng.uniform(0.3, 0.55), rng.uniform(0.5, 0.9))
        palette = {}
        for i, part in enumerate(BODY_PARTS):
            shift = (i % 5 - 2) * 0.015
            if part in _SHIRT:
                palette[part] = _hsv(shirt_h + shift, 0.65, 0.55 + 0.06 * (i % 3))
            elif part in _TROUSERS:
                palette[part] = _hsv(trousers_h + shift, 0.5, 0.35 + 0.06 * (i % 3))
            elif part in _SKIN:
                palette[part] = skin * (1.0 - 0.05 * (i % 2))
            else:
                palette[part] = _hsv(shirt_h + 0.2, 0.3, 0.15)
        palettes.append(palette)
    return palettes


def cloth_texture(points: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Brightness factor (N,) around 1 of a fine printed pattern, a function of reference-pose
    positions points: (N, 3) metres, so that it moves with the body (SIFT needs texture)."""
    k = 2 * np.pi / CLOTH_TEXTURE_WAVELENGTH_M
    x, y, z = points.T
    pattern = np.sin(k * x + phase[0]) * np.sin(k * 0.8 * z + phase[1]) + 0.6 * np.sin(
        k * 1.7 * (y + z) + phase[2]
    )
    return 1.0 + CLOTH_TEXTURE_AMPLITUDE * np.tanh(pattern)


def _smooth_noise(shape: tuple[int, int], rng: np.random.Generator, blur: float) -> np.ndarray:
    """Unit-variance smooth noise, periodic in both axes (no seam where the wall closes)."""
    from scipy.ndimage import gaussian_filter

    noise = gaussian_filter(rng.normal(size=shape), blur, mode="wrap").astype(np.float32)
    return noise / (noise.std() + 1e-9)


class Studio:
    """The room around the capture volume: a checkered floor and a textured round wall."""

    def __init__(self, rng: np.random.Generator):
        self.floor_colors = np.array([[0.55, 0.52, 0.48], [0.35, 0.34, 0.33]])
        self.wall_hue = rng.uniform(0, 1)
        # Wall texture as an image over (angle, height), sampled by bilinear lookup.
        self.wall_texture = _smooth_noise((256, 1024), rng, 3.0)
        self.floor_texture = _smooth_noise((512, 512), rng, 2.0)

    def background(self, camera: Camera) -> np.ndarray:
        """Background plate of ``camera``: (H, W, 3) float32 linear RGB in [0, 1]."""
        dirs = camera.pixel_rays()  # (H, W, 3)
        c = camera.center
        H, W = dirs.shape[:2]
        d = dirs.reshape(-1, 3)
        t_floor = np.where(d[:, 2] < -1e-9, -c[2] / np.minimum(d[:, 2], -1e-9), np.inf)
        # Ray-cylinder |c_xy + t d_xy| = R.
        a = (d[:, :2] ** 2).sum(1)
        b = 2 * (d[:, :2] @ c[:2])
        cc = c[:2] @ c[:2] - WALL_RADIUS_M**2
        disc = np.maximum(b * b - 4 * a * cc, 0)
        t_wall = (-b + np.sqrt(disc)) / np.maximum(2 * a, 1e-12)
        out = np.zeros((len(d), 3), np.float32)
        floor = t_floor < t_wall
        p = c + t_floor[floor, None] * d[floor]
        checker = (
            (np.floor(p[:, 0] / FLOOR_SQUARE_M) + np.floor(p[:, 1] / FLOOR_SQUARE_M)) % 2
        ).astype(int)
        u = ((p[:, 0] / 12 + 0.5) * 511).clip(0, 511).astype(int)
        v = ((p[:, 1] / 12 + 0.5) * 511).clip(0, 511).astype(int)
        shade = 1 + 0.08 * self.floor_texture[v, u]
        out[floor] = self.floor_colors[checker] * shade[:, None]
        wall = ~floor
        p = c + t_wall[wall, None] * d[wall]
        ang = (np.arctan2(p[:, 1], p[:, 0]) / (2 * np.pi) + 0.5) * 1023
        hgt = (p[:, 2] / WALL_HEIGHT_M).clip(0, 1) * 255
        tex = self.wall_texture[hgt.astype(int), ang.astype(int) % 1024]
        band = 0.5 + 0.5 * np.sin(ang / 1023 * 2 * np.pi * 24)
        base = _hsv(self.wall_hue, 0.25, 0.7)
        col = base[None, :] * (0.8 + 0.12 * tex + 0.08 * band)[:, None]
        col[p[:, 2] > WALL_HEIGHT_M] = [0.12, 0.12, 0.14]
        out[wall] = col
        return out.reshape(H, W, 3).clip(0, 1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals: (V, 3) for vertices (V, 3), faces (F, 3)."""
    fn = np.cross(
        vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]
    )
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def face_shading(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Lambertian brightness per face (F,) in [AMBIENT, 1] for the key light."""
    fn = np.cross(
        vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]
    )
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    light = LIGHT_DIRECTION / np.linalg.norm(LIGHT_DIRECTION)
    return AMBIENT + (1 - AMBIENT) * np.clip(fn @ light, 0, 1)


class Wobble:
    """A smooth non-rigid surface motion, like loose cloth, not explained by skinning.

    Displacement along the posed vertex normal of amplitude ``amplitude_m`` (metres), a sum of
    three travelling waves in the reference-pose coordinates (wavelength ~0.4-0.8 m) at
    0.7-1.5 Hz.
    """

    def __init__(self, amplitude_m: float, rng: np.random.Generator):
        self.amplitude = float(amplitude_m)
        self.k = rng.normal(size=(3, 3)) * (2 * np.pi / rng.uniform(0.4, 0.8, size=(3, 1)))
        self.omega = 2 * np.pi * rng.uniform(0.7, 1.5, size=3)
        self.phase = rng.uniform(0, 2 * np.pi, size=3)

    def displace(
        self, reference: np.ndarray, posed: np.ndarray, faces: np.ndarray, time_s: float
    ) -> np.ndarray:
        """posed (V, 3) plus the wobble at time_s; reference (V, 3) parametrises it."""
        if self.amplitude == 0:
            return posed
        waves = np.sin(reference @ self.k.T + self.omega * time_s + self.phase)  # (V, 3)
        offset = self.amplitude * waves.mean(axis=1)
        return posed + offset[:, None] * vertex_normals(posed, faces)


def add_sensor_noise(image: np.ndarray, std_grey: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian sensor noise: image (H, W, 3) float in [0, 1] -> uint8 with noise of
    ``std_grey`` grey levels (of 255)."""
    img = image * 255.0
    if std_grey > 0:
        img = img + rng.normal(scale=std_grey, size=img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def disturb_silhouette(mask: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Silhouette noise: at a random ``fraction`` of the boundary pixels, a disc of radius
    1-4 px is added to or cut from the mask (bool (H, W))."""
    if fraction <= 0 or not mask.any():
        return mask
    m = mask.astype(np.uint8)
    edge = cv2.morphologyEx(m, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    ys, xs = np.nonzero(edge)
    n = int(round(fraction * len(ys)))
    pick = rng.choice(len(ys), size=n, replace=False) if n else np.array([], int)
    out = m.copy()
    for i in pick:
        cv2.circle(
            out, (int(xs[i]), int(ys[i])), int(rng.integers(1, 5)), int(rng.integers(0, 2)), -1
        )
    return out > 0


def jitter_camera(camera: Camera, jitter_px: float, rng: np.random.Generator) -> Camera:
    """The camera with a calibration error of about ``jitter_px`` pixels: a random rotation
    of jitter_px / f radians and a principal-point shift of jitter_px / 2."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    if jitter_px <= 0:
        return camera
    f = camera.K[0, 0]
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dR = Rotation.from_rotvec(axis * jitter_px / f).as_matrix()
    K = camera.K.copy()
    K[:2, 2] += rng.normal(size=2) * jitter_px / 2
    # Rotate about the optical centre: keep the centre C fixed, t = -R C.
    R = dR @ camera.R
    t = -R @ camera.center
    return replace(camera, K=K, R=R, t=t)
