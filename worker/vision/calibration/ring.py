"""Synthetic camera rigs: a ring of cameras around a capture volume, for synthetic data."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.vision.calibration.model import Calibration
from worker.vision.calibration.validate import CalibrationError
from worker.vision.cameras import Camera

RING_CAMERAS = 8
RING_WIDTH = 1000
"""Image width, pixels."""
RING_HEIGHT = 1000
"""Image height, pixels."""
RING_RADIUS = 4.0
"""Distance of the cameras from the ring's vertical axis, metres."""
RING_HEIGHTS = (1.2, 2.2, 1.6, 2.8)
"""Camera heights above z = 0, metres, cycled around the ring."""
RING_LOOK_AT = (0.0, 0.0, 1.0)
"""Point every camera looks at (world frame, metres): about a standing person's centre."""
RING_FOV_DEG = 55.0
"""Horizontal field of view, degrees."""
AZIMUTH_JITTER = 0.15
"""Random azimuth offset of each camera, as a fraction of the spacing 2 pi / n (uniform in
+-), drawn from ``seed``."""
HEIGHT_JITTER = 0.1
"""Random height offset of each camera, metres (uniform in +-), drawn from ``seed``."""


def synthetic_ring(
    n_cameras: int = RING_CAMERAS,
    width: int = RING_WIDTH,
    height: int = RING_HEIGHT,
    radius: float = RING_RADIUS,
    heights: float | Sequence[float] = RING_HEIGHTS,
    look_at: Sequence[float] = RING_LOOK_AT,
    fov_deg: float = RING_FOV_DEG,
    seed: int | None = 0,
) -> Calibration:
    """A ring of ``n_cameras`` distortion-free cameras around ``look_at``, z up.

    Camera i sits at azimuth 2 pi i / n (plus a seeded jitter, none when ``seed`` is None)
    on a circle of ``radius`` metres about the vertical through ``look_at``, at height
    ``heights[i % len(heights)]`` metres (plus seeded jitter), looking at ``look_at`` with
    image "up" along +z. fx = fy = (width / 2) / tan(fov_deg / 2); the principal point is
    the image centre ((width - 1) / 2, (height - 1) / 2) under the pixel-centre convention,
    so ``look_at`` projects there exactly. Names are ``cam00``, ``cam01``, ...
    Same arguments give the same calibration.
    """
    if int(n_cameras) != n_cameras or n_cameras < 1:
        raise CalibrationError(f"must be a positive integer, got {n_cameras!r}", None, "n_cameras")
    if not 0.0 < fov_deg < 180.0:
        raise CalibrationError(f"must be in (0, 180) degrees, got {fov_deg!r}", None, "fov_deg")
    if not radius > 0.0:
        raise CalibrationError(f"must be > 0 metres, got {radius!r}", None, "radius")
    n = int(n_cameras)
    hs = np.atleast_1d(np.asarray(heights, dtype=np.float64))
    target = np.asarray(look_at, dtype=np.float64)
    if hs.size == 0 or target.shape != (3,):
        raise CalibrationError("heights must be non-empty and look_at (3,)", None, "heights")
    az = 2.0 * np.pi * np.arange(n) / n
    z = hs[np.arange(n) % hs.size].copy()
    if seed is not None:
        rng = np.random.default_rng(seed)
        az += rng.uniform(-AZIMUTH_JITTER, AZIMUTH_JITTER, n) * 2.0 * np.pi / n
        z += rng.uniform(-HEIGHT_JITTER, HEIGHT_JITTER, n)
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2.0)
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    cameras = []
    for i in range(n):
        eye = np.array(
            [target[0] + radius * np.cos(az[i]), target[1] + radius * np.sin(az[i]), z[i]]
        )
        cameras.append(Camera.look_at(f"cam{i:02d}", width, height, K, eye, target))
    return Calibration(tuple(cameras))
