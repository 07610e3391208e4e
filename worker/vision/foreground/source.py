"""The foreground of a bundle's frames, per camera: the one interface every stage asks.

``Foreground(bundle, ...).frame(i)`` gives frame i's foreground in every camera, in the
bundle's camera order. Per camera the evidence is, first that exists:

1. the bundle's mask ``masks/<cam>/<frame>.png`` (``given_masks=True``);
2. the persons' learned masks (``learned_masks.py``, ``settings.learned``): without a plate
   their union, with a plate (mode ``fuse``) fused with the subtraction; a view where the
   learned stage finds nobody, or missing model files, fall through to 3;
3. background subtraction (paper Sec. 3, ``subtraction.foreground_mask``) against the
   camera's background: its plate ``backgrounds/<cam>.png``, else the temporal background of
   its frames (``background.background_plate``).

The background and the subtraction are parameters, so a stage with other needs (the quick
foreground-only pipeline) uses the same interface; a caller that replaces the subtraction
(``subtract``) gets that subtraction only, without learned masks.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from worker.vision.bundle import Bundle
from worker.vision.foreground.background import DEFAULT_BACKGROUND_SAMPLES, background_plate
from worker.vision.foreground.learned_masks import (
    ExpectedPerson,
    PersonMasks,
    SoftMasks,
    fuse_with_subtraction,
    union_mask,
)
from worker.vision.foreground.settings import SilhouetteSettings
from worker.vision.foreground.subtraction import foreground_mask
from worker.vision.learned import FrameEvidence

#: (bundle, camera) -> (H, W, 3) uint8 background of that camera.
BackgroundOf = Callable[[Bundle, str], np.ndarray]
#: (image (H, W, 3) uint8, background (H, W, 3) uint8) -> (H, W) bool foreground.
Subtraction = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Foreground:
    """Foreground masks of a bundle's frames (module docstring).

    bundle: the sequence. settings: Sec. 3 subtraction thresholds (ignored when
    ``subtract`` is given). given_masks: use the bundle's masks where it has them.
    samples: frames of the temporal background. background: replaces the plate-or-temporal
    background (and counts as a plate). subtract: replaces Sec. 3's subtraction (and the
    learned masks). person_masks: the learned-mask source (default: one on the shared stage).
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
        person_masks: PersonMasks | None = None,
    ):
        self.bundle = bundle
        self.settings = SilhouetteSettings() if settings is None else settings
        self.given_masks = given_masks
        self._samples = samples
        self._background_of = background
        self._subtract = subtract
        self._backgrounds: dict[str, np.ndarray] = {}
        self._plates: dict[str, bool] = {}
        self._person_masks = person_masks
        self._learned: tuple[int, SoftMasks] | None = None
        self._images: dict[tuple[str, int], np.ndarray] = {}  # the learned frame's images
        self._evidence: FrameEvidence | None = None  # the learned frame's evidence
        self._expected: tuple[int, dict[str, list[ExpectedPerson]]] | None = None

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
        if self._subtract is not None:
            return self._subtract(self.bundle.image(cam, i), self.background(cam))
        learned = self.settings.learned
        soft = self.learned_masks(i).get(cam) if self._uses_learned(cam) else None
        if soft is not None and not self.has_plate(cam):
            return union_mask(soft, learned.threshold)
        image = self._images.get((cam, i))
        if image is None:
            image = self.bundle.image(cam, i)
        subtracted = foreground_mask(image, self.background(cam), self.settings)
        if soft is not None:
            return fuse_with_subtraction(subtracted, soft, learned)
        return subtracted

    def has_plate(self, cam: str) -> bool:
        """Whether camera ``cam``'s background is a plate (the bundle's or the ``background``
        parameter's) rather than the temporal background of its frames."""
        if cam not in self._plates:
            self._plates[cam] = (
                self._background_of is not None or self.bundle.background(cam) is not None
            )
        return self._plates[cam]

    def _uses_learned(self, cam: str) -> bool:
        mode = self.settings.learned.mode
        return mode == "fuse" or (mode == "without_plate" and not self.has_plate(cam))

    def _learned_cameras(self, i: int) -> list[str]:
        """The cameras whose frame ``i`` uses the learned masks (``settings.learned``) and has
        no given mask."""
        return [
            cam
            for cam in self.bundle.cameras
            if self._uses_learned(cam)
            and not (self.given_masks and self.bundle.mask_path(cam, i) is not None)
        ]

    def learned_masks(self, i: int) -> SoftMasks:
        """Frame ``i``'s learned evidence for the cameras that use it (``settings.learned``) and
        have no given mask: camera -> maximum soft mask (H, W) float32 of the persons found, or
        None (``learned_masks.py``). The last frame's evidence and images are kept."""
        if self._learned is not None and self._learned[0] == i:
            return self._learned[1]
        person_masks = self.person_masks
        images = {cam: self.bundle.image(cam, i) for cam in self._learned_cameras(i)}
        expected = None
        if self._expected is not None and self._expected[0] == i:
            expected = self._expected[1]
        soft = person_masks.frame(str(self.bundle.root), i, images, expected)
        self._learned = (i, soft)
        self._evidence = person_masks.last if person_masks.available else None
        self._images = {(cam, i): image for cam, image in images.items()}
        return soft

    def expect(self, i: int, persons: dict[str, list[ExpectedPerson]]) -> None:
        """Where tracked persons the learned stage lost are expected in frame ``i``: camera ->
        their ROIs and landmarks (their previous pose projected), where the stage looks for
        them again and checks that it found them (``learned_masks.with_expected``,
        ``checked_expected``; ``settings.learned.rois_from_tracking``). Call before frame
        ``i``'s foreground is asked for."""
        if self.settings.learned.rois_from_tracking:
            self._expected = (i, persons)

    @property
    def person_masks(self) -> PersonMasks:
        """The learned-mask source (made on first use)."""
        if self._person_masks is None:
            self._person_masks = PersonMasks(self.settings.learned)
        return self._person_masks

    def learned_evidence(self, i: int) -> FrameEvidence | None:
        """Frame ``i``'s learned evidence (every person found in the cameras that use the
        learned masks: landmarks, masks), or None when no camera uses them, a subtraction
        replaces them, or the model files are missing."""
        if self._subtract is not None or not self._learned_cameras(i):
            return None
        self.learned_masks(i)
        return self._evidence

    def frame(self, i: int) -> list[np.ndarray]:
        """Foreground of frame ``i`` in every camera, bundle camera order: C x (H, W) bool."""
        return [self.camera(cam, i) for cam in self.bundle.cameras]

    def by_camera(self, i: int) -> dict[str, np.ndarray]:
        """``frame(i)`` keyed by camera name."""
        return dict(zip(self.bundle.cameras, self.frame(i), strict=True))
