"""The foreground of a bundle's frames, per camera: the one interface every stage asks.

``Foreground(bundle, ...).frame(i)`` gives frame i's foreground in every camera, in the
bundle's camera order. Per camera the evidence is, first that exists:

1. the bundle's mask ``masks/<cam>/<frame>.png`` (``given_masks=True``);
2. background subtraction (paper Sec. 3, ``subtraction.foreground_mask``) against the
   camera's background: its plate ``backgrounds/<cam>.png``, else the temporal background of
   its frames (``background.background_plate``).

The background and the subtraction are parameters, so a stage with other needs (the quick
foreground-only pipeline) uses the same interface, and learned person masks can join as one
more source.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from worker.vision.bundle import Bundle
from worker.vision.foreground.background import DEFAULT_BACKGROUND_SAMPLES, background_plate
from worker.vision.foreground.settings import SilhouetteSettings
from worker.vision.foreground.subtraction import foreground_mask

#: (bundle, camera) -> (H, W, 3) uint8 background of that camera.
BackgroundOf = Callable[[Bundle, str], np.ndarray]
#: (image (H, W, 3) uint8, background (H, W, 3) uint8) -> (H, W) bool foreground.
Subtraction = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Foreground:
    """Foreground masks of a bundle's frames (module docstring).

    bundle: the sequence. settings: Sec. 3 subtraction thresholds (ignored when
    ``subtract`` is given). given_masks: use the bundle's masks where it has them.
    samples: frames of the temporal background. background: replaces the plate-or-temporal
    background. subtract: replaces Sec. 3's subtraction.
    """

    def __init__(
        self,
        bundle: Bundle,
        settings: SilhouetteSettings | None = None,
        *,
        given_masks: bool = True,
        samples: int = DEFAULT_BACKGROUND_SAMPLES,
        background: BackgroundOf | None = None,
        subtract: Subtraction | None = None,
    ):
        self.bundle = bundle
        self.settings = SilhouetteSettings() if settings is None else settings
        self.given_masks = given_masks
        self._samples = samples
        self._background_of = background
        self._subtract = subtract
        self._backgrounds: dict[str, np.ndarray] = {}

    def background(self, cam: str) -> np.ndarray:
        """Camera ``cam``'s background, (H, W, 3) uint8 RGB (kept for the object's life)."""
        if cam not in self._backgrounds:
            if self._background_of is not None:
                self._backgrounds[cam] = self._background_of(self.bundle, cam)
            else:
                self._backgrounds[cam] = background_plate(self.bundle, cam, samples=self._samples)
        return self._backgrounds[cam]

    def camera(self, cam: str, i: int) -> np.ndarray:
        """Foreground of frame ``i`` in camera ``cam``: (H, W) bool, True on the persons."""
        if self.given_masks:
            mask = self.bundle.mask(cam, i)
            if mask is not None:
                return mask
        image = self.bundle.image(cam, i)
        if self._subtract is not None:
            return self._subtract(image, self.background(cam))
        return foreground_mask(image, self.background(cam), self.settings)

    def frame(self, i: int) -> list[np.ndarray]:
        """Foreground of frame ``i`` in every camera, bundle camera order: C x (H, W) bool."""
        return [self.camera(cam, i) for cam in self.bundle.cameras]

    def by_camera(self, i: int) -> dict[str, np.ndarray]:
        """``frame(i)`` keyed by camera name."""
        return dict(zip(self.bundle.cameras, self.frame(i), strict=True))
