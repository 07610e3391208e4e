"""Stand-in pipeline: per-frame foreground segmentation, until ``worker.capture.driver`` exists.

Same signature and contract as ``worker.capture.driver.run_capture`` (the pipeline seam), so the
queue runs either. Real work on real input: for every frame and camera the image is compared
with the camera's background (paper Sec. 3: silhouettes by background subtraction):

- the bundle's mask ``masks/<cam>/<frame>.png`` when there is one; else
- ``|image - backgrounds/<cam>.png|``, largest over R, G, B, above FOREGROUND_THRESHOLD grey
  levels, then a 3 x 3 morphological opening (``cv2.absdiff``, ``cv2.morphologyEx``); without a
  plate, the per-pixel median of up to MEDIAN_FRAMES evenly spaced frames is the background.

Per frame it writes ``results/labels/<cam>/<frame>.png`` (0 background, 1 foreground) and the
checkpoint ``checkpoints/<frame_index>.json`` (foreground pixel count per camera); at the end
``results/foreground.json`` gathers the checkpoints, so a resumed run gives the same bytes as an
uninterrupted one. Cameras are processed in a thread pool (OpenCV releases the GIL).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from api.progress import FrameProgress, PersonProgress
from worker.jobs.checkpoints import load_checkpoint, save_checkpoint, write_atomic
from worker.vision.bundle import load_bundle
from worker.vision.calibration import read_calibration

PIPELINE_NAME = "foreground"

FOREGROUND_THRESHOLD = 25
"""A pixel is foreground when some channel differs from the background by more than this,
grey levels (0..255)."""

OPENING_KERNEL_PX = 3
"""Side of the square structuring element of the opening that removes speckle, pixels."""

MEDIAN_FRAMES = 15
"""Frames in the median background of a camera without a plate or masks."""

STAGE = "segmentation"
LABELS_DIR = "labels"
SUMMARY_FILE = "foreground.json"


def _median_background(bundle: Any, cam: str) -> np.ndarray:
    """(H, W, 3) uint8: per-pixel median of up to MEDIAN_FRAMES evenly spaced frames."""
    n = bundle.n_frames
    picks = np.unique(np.linspace(0, n - 1, min(n, MEDIAN_FRAMES)).round().astype(int))
    stack = np.stack([bundle.image(cam, int(i)) for i in picks])
    return np.median(stack, axis=0).astype(np.uint8)


def foreground_mask(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """(H, W) bool foreground of ``image`` against ``background`` (both (H, W, 3) uint8)."""
    if image.shape != background.shape or image.ndim != 3:
        raise ValueError(
            f"image and background must be the same (H, W, 3); got {image.shape} and "
            f"{background.shape}"
        )
    diff = cv2.absdiff(image, background).max(axis=2)
    mask = (diff > FOREGROUND_THRESHOLD).astype(np.uint8)
    kernel = np.ones((OPENING_KERNEL_PX, OPENING_KERNEL_PX), np.uint8)
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel).astype(bool)


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"cannot encode {path.name}")
    write_atomic(path, encoded.tobytes())


def run_foreground_pass(
    job_dir: Path,
    bundle_dir: Path,
    *,
    persons: list[str] | str | None,
    options: dict,
    start_frame: int,
    checkpoint_dir: Path,
    on_frame: Callable[[FrameProgress], None],
    should_stop: Callable[[], bool],
    size_mismatch: str = "error",
) -> dict:
    """Segment frames ``start_frame..N-1`` into foreground / background (see module doc).

    job_dir: the job folder; ``job_dir/calibration.json`` is used when present.
    persons: reported in the progress only (this pass does not track anyone).
    options: not used (the summary does not depend on them, so runs that differ only in
        pacing give the same bytes).
    size_mismatch: the sequence's ``load_bundle`` option.
    Returns {"foreground": "foreground.json", "labels": "labels"} (names under
    ``job_dir/results``), or {} when should_stop() answered True before the last frame.
    """
    job_dir, bundle_dir, checkpoint_dir = Path(job_dir), Path(bundle_dir), Path(checkpoint_dir)
    results = job_dir / "results"
    cal_path = job_dir / "calibration.json"
    calibration = read_calibration(cal_path) if cal_path.is_file() else None
    names = [persons] if isinstance(persons, str) else list(persons or [])
    with load_bundle(
        bundle_dir, calibration, check_images="none", size_mismatch=size_mismatch
    ) as bundle:
        n = bundle.n_frames
        backgrounds: dict[str, np.ndarray | None] = {}
        for cam in bundle.cameras:
            has_masks = bundle.mask_path(cam, 0) is not None
            plate = None if has_masks else bundle.background(cam)
            if plate is None and not has_masks:
                plate = _median_background(bundle, cam)
            backgrounds[cam] = plate

        def segment(cam: str, index: int) -> int:
            mask = bundle.mask(cam, index)
            if mask is None:
                mask = foreground_mask(bundle.image(cam, index), backgrounds[cam])
            frame_id = bundle.frames[index]
            _write_png(results / LABELS_DIR / cam / f"{frame_id}.png", mask.astype(np.uint8))
            return int(mask.sum())

        workers = max(1, min(len(bundle.cameras), os.cpu_count() or 1))
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for index in range(start_frame, n):
                if should_stop():
                    return {}
                counts = list(pool.map(lambda c, i=index: segment(c, i), bundle.cameras))
                save_checkpoint(
                    checkpoint_dir,
                    index,
                    {
                        "frame": bundle.frames[index],
                        "counts": dict(zip(bundle.cameras, counts, strict=True)),
                    },
                )
                on_frame(
                    FrameProgress(
                        stage=STAGE,
                        frame=index + 1,
                        n_frames=n,
                        persons=[PersonProgress(person=p, state="not tracked") for p in names],
                    )
                )
        per_frame = [load_checkpoint(checkpoint_dir, i) for i in range(n)]
        summary = {
            "pipeline": PIPELINE_NAME,
            "threshold": FOREGROUND_THRESHOLD,
            "cameras": bundle.cameras,
            "frames": bundle.frames,
            "foreground_pixels": {
                cam: [entry["counts"][cam] for entry in per_frame] for cam in bundle.cameras
            },
            "image_sizes": {
                cam: list(bundle.calibration.camera(cam).size) for cam in bundle.cameras
            },
            "persons": names,
        }
    write_atomic(results / SUMMARY_FILE, (json.dumps(summary, indent=1) + "\n").encode())
    return {"foreground": SUMMARY_FILE, "labels": LABELS_DIR}
