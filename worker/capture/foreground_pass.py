"""The foreground-only pipeline (job option ``pipeline: foreground``): quick and exact.

Same signature and contract as ``worker.capture.driver.run_capture`` (the pipeline seam), so
the queue runs either; the service's smoke and fault tests use it, since it is fast and its
output on flat test images is exact. For every frame and camera the foreground comes from
``worker.vision.foreground.Foreground``: the bundle's mask where there is one, else the quick
difference (``worker.vision.foreground.quick``) against the camera's plate or, without one,
its median background.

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

import numpy as np

from api.progress import FrameProgress, PersonProgress
from worker.jobs.checkpoints import load_checkpoint, save_checkpoint
from worker.vision.bundle import load_bundle
from worker.vision.calibration import read_calibration
from worker.vision.export.label_maps import LABELS_DIR, write_raw_label_maps
from worker.vision.files import write_atomic
from worker.vision.foreground import Foreground
from worker.vision.foreground.quick import (
    DIFFERENCE_THRESHOLD,
    difference_mask,
    median_background,
)

PIPELINE_NAME = "foreground"

STAGE = "segmentation"
SUMMARY_FILE = "foreground.json"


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
        foreground = Foreground(bundle, background=median_background, subtract=difference_mask)

        def segment(cam: str, index: int) -> int:
            mask = foreground.camera(cam, index)
            write_raw_label_maps(results, bundle.frames[index], {cam: mask.astype(np.uint8)})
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
            "threshold": DIFFERENCE_THRESHOLD,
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
