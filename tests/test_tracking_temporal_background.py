"""The tracker's silhouettes without masks or plates: background subtraction against the
temporal background of the camera's frames (real footage rarely comes with an empty-scene
plate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from service_fixtures import BOX_H, BOX_W, make_bundle

from worker.vision.bundle import load_bundle
from worker.vision.foreground import Foreground
from worker.vision.tracking.settings import TrackingSettings

#: Share of the box's pixels that may be missed or the image's pixels wrongly set (the
#: silhouette filters smooth the box's corners).
BOX_IOU_MIN = 0.9


def test_silhouette_without_plate_uses_the_temporal_background(tmp_path: Path) -> None:
    # The box moves 5 px a frame and is 10 px wide: each pixel shows it in at most 2 of the 7
    # frames, so most samples of every pixel show the empty plate.
    root = make_bundle(tmp_path / "b", frames=7, with_backgrounds=False)
    with load_bundle(root) as bundle:
        assert bundle.background("cam00") is None
        for i in (0, 3, 6):
            mask = Foreground(bundle, TrackingSettings().silhouettes).camera("cam00", i)
            box = np.zeros_like(mask)
            x0 = 2 + i * 5
            box[2 : 2 + BOX_H, x0 : x0 + BOX_W] = True
            iou = np.count_nonzero(mask & box) / np.count_nonzero(mask | box)
            assert iou >= BOX_IOU_MIN, (i, iou)
