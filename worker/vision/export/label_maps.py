"""Per-frame, per-camera label maps for the viewer: ``label_maps/<cam>/<frame>.png``.

A label image is the person map of a view (H, W) uint8, 0 = background, k = person k (the
segmentation of paper Sec. 5; the capture driver keeps these raw maps under
``labels/<cam>/<frame>.png``, ``write_raw_label_maps``). The viewer's copy is colourised (worker.vision.render.colorize person
palette, the colours of the persons' materials in result.glb) as RGBA, background transparent,
so the viewer can lay it over the camera frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from worker.vision.files import write_atomic
from worker.vision.render.colorize import colorize_persons

#: Folder of the colourised label maps inside the results folder.
LABEL_MAPS_DIR = "label_maps"
#: Folder of the raw person maps (0 background, k person k) inside the results folder.
LABELS_DIR = "labels"
#: Opacity of labelled pixels (0..255).
LABEL_ALPHA = 255


class LabelMapError(ValueError):
    """A label image has the wrong shape or type."""


def label_map_rgba(person: np.ndarray) -> np.ndarray:
    """person: (H, W) integer person map (0 = background) -> (H, W, 4) uint8 RGBA, background
    transparent (alpha 0)."""
    person = np.asarray(person)
    if person.ndim != 2:
        raise LabelMapError(f"label image: expected shape (H, W), got {person.shape}")
    if person.size and (person.min() < 0 or person.max() > 255):
        raise LabelMapError("label image: person ids must be in 0..255")
    rgb = colorize_persons(person.astype(np.uint8))
    alpha = np.where(person > 0, LABEL_ALPHA, 0).astype(np.uint8)
    return np.dstack([rgb, alpha])


def write_label_map(path: str | Path, person: np.ndarray) -> Path:
    """Write the colourised RGBA label map of ``person`` (H, W) as a PNG at ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rgba = label_map_rgba(person)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA)):
        raise LabelMapError(f"could not write {path}")
    return path


def write_label_maps(
    results_dir: str | Path, label_maps: Mapping[str, Mapping[str, np.ndarray]]
) -> list[Path]:
    """Write {camera: {frame id: (H, W) person map}} colourised under
    ``results_dir/label_maps``; returns the files written, ``label_maps/<cam>/<frame>.png``."""
    root = Path(results_dir) / LABEL_MAPS_DIR
    written = []
    for cam in sorted(label_maps):
        for frame in sorted(label_maps[cam]):
            written.append(write_label_map(root / cam / f"{frame}.png", label_maps[cam][frame]))
    return written


def write_raw_label_maps(
    results_dir: str | Path, frame: str, person_maps: Mapping[str, np.ndarray]
) -> list[Path]:
    """Write one frame's raw person maps {camera: (H, W) uint8, 0 background, k person k}
    as ``results_dir/labels/<cam>/<frame>.png`` (what read_label_images reads back)."""
    written = []
    for cam, person in person_maps.items():
        person = np.asarray(person)
        if person.ndim != 2 or person.dtype != np.uint8:
            raise LabelMapError(f"{cam}: expected an (H, W) uint8 person map, got {person.shape}")
        ok, png = cv2.imencode(".png", person)
        if not ok:
            raise LabelMapError(f"{cam}: cannot encode the person map of frame {frame}")
        written.append(
            write_atomic(Path(results_dir) / LABELS_DIR / cam / f"{frame}.png", png.tobytes())
        )
    return written


def read_label_images(folder: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """{camera: {frame id: (H, W) uint8}} from a folder laid out ``<cam>/<frame>.png`` of raw
    person maps (e.g. a bundle's ground_truth/labels)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for cam_dir in sorted(p for p in Path(folder).iterdir() if p.is_dir()):
        frames = {}
        for png in sorted(cam_dir.glob("*.png")):
            image = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            if image is None or image.ndim != 2:
                raise LabelMapError(f"{png}: not a single-channel label image")
            frames[png.stem] = image
        out[cam_dir.name] = frames
    return out
