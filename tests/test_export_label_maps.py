"""Label maps for the viewer: colourised RGBA PNGs, background transparent."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from worker.vision.export.label_maps import (
    LabelMapError,
    label_map_rgba,
    read_label_images,
    write_label_maps,
)
from worker.vision.render.colorize import person_palette

SEED = 3
SHAPE = (30, 40)


def _labels(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 4, size=SHAPE).astype(np.uint8)


def test_rgba_colours_persons_and_clears_background():
    person = _labels(np.random.default_rng(SEED))
    rgba = label_map_rgba(person)
    assert rgba.shape == SHAPE + (4,) and rgba.dtype == np.uint8
    assert np.array_equal(rgba[..., :3], person_palette()[person])
    assert np.array_equal(rgba[..., 3] > 0, person > 0)


def test_write_and_read_label_maps(tmp_path):
    rng = np.random.default_rng(SEED)
    maps = {cam: {f"{f:06d}": _labels(rng) for f in range(3)} for cam in ("cam00", "cam01")}
    written = write_label_maps(tmp_path, maps)
    assert [p.relative_to(tmp_path).as_posix() for p in written][:2] == [
        "label_maps/cam00/000000.png",
        "label_maps/cam00/000001.png",
    ]
    for cam, frames in maps.items():
        for frame, person in frames.items():
            bgra = cv2.imread(
                str(tmp_path / "label_maps" / cam / f"{frame}.png"), cv2.IMREAD_UNCHANGED
            )
            assert np.array_equal(cv2.cvtColor(bgra, cv2.COLOR_BGRA2RGBA), label_map_rgba(person))
    raw = tmp_path / "raw" / "cam00"
    raw.mkdir(parents=True)
    cv2.imwrite(str(raw / "000000.png"), maps["cam00"]["000000"])
    back = read_label_images(tmp_path / "raw")
    assert np.array_equal(back["cam00"]["000000"], maps["cam00"]["000000"])


def test_bad_label_images_are_refused():
    with pytest.raises(LabelMapError, match=r"\(H, W\)"):
        label_map_rgba(np.zeros((2, 3, 3), np.uint8))
    with pytest.raises(LabelMapError, match="0..255"):
        label_map_rgba(np.full((2, 2), 300))
