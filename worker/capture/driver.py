"""The capture pipeline as the queue runs it: frame by frame, checkpointed, resumable.

``run_capture`` is the seam the queue workers call (worker/capture/pipelines.py). Per frame it
tracks every person (worker.vision.tracking.run.SequenceTracker: silhouettes, then Algorithm 1 per
person), writes a checkpoint atomically (arrays first, under ``arrays/``, then the JSON file
that marks the frame finished), reports progress, and stops between frames when asked.
A job resumed at frame k loads the checkpoint of frame k - 1 and gives the same result as an
uninterrupted run. At the end it writes into ``job_dir/results``: tracks.json, surfaces.npz and
per-frame label maps ``labels/<cam>/<frame>.png`` (0 background, k person k).
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from api.jobs import AUTO_PERSON
from api.progress import FrameProgress, PersonProgress
from api.tracks import FrameTracks
from worker.jobs.checkpoints import load_checkpoint, save_checkpoint, write_atomic
from worker.vision.bundle import load_bundle
from worker.vision.calibration import read_calibration
from worker.vision.tracking.run import SequenceTracker
from worker.vision.tracking.settings import TrackingSettings

PIPELINE_NAME = "capture"
ARRAYS_DIR = "arrays"
LABELS_DIR = "labels"
INITIALISATION_DIR = "initialisation"
"""Folder of the job (``persons: auto``) that holds the found templates, posed at frame 0."""


class CaptureError(ValueError):
    """The job cannot run as asked (e.g. no person found for ``persons: auto``)."""


def _save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_atomic(path, buf.getvalue())


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _settings(options: dict) -> TrackingSettings:
    tracking = options.get("tracking") or {}
    return TrackingSettings.model_validate(tracking)


def _persons_request(persons: list[str] | str | int | None) -> tuple[str | int | None, list[str]]:
    """(what to initialise: None, "auto" or a person count; the template paths given).

    "auto" (the string): persons counted and found; a count N, or a list with "auto" entries:
    N = the list's length persons (["auto"]: one person, not counted), templates for the
    non-"auto" ones."""
    if persons is None or isinstance(persons, str | int):
        return (None if persons is None or persons == "" else persons), []
    paths = [p for p in persons if p != AUTO_PERSON]
    if len(paths) == len(persons):
        return None, paths
    return len(persons), paths


def _initialise(
    job_dir: Path,
    bundle_dir: Path,
    bundle,
    request: str | int,
    options: dict,
    on_frame: Callable[[FrameProgress], None],
    size_mismatch: str,
) -> dict[str, Path]:
    """Persons, templates and first poses from frame 0 (worker.vision.initialisation.auto), once per
    job: the templates go to ``job_dir/initialisation`` before frame 0 and a resumed job reuses
    them. ``options["initialisation"]`` overrides FirstPoseSettings fields. Its warnings go to
    the job (``worker.jobs.job_warnings``)."""
    from worker.jobs.job_warnings import add_job_warnings
    from worker.vision.initialisation.auto import (
        InitialisationError,
        initialisation_warnings,
        initialise_bundle,
    )
    from worker.vision.initialisation.first_pose import FirstPoseSettings

    on_frame(FrameProgress(stage="initialising", frame=0, n_frames=bundle.n_frames))
    settings = FirstPoseSettings.model_validate(options.get("initialisation") or {})
    try:
        templates = initialise_bundle(
            bundle_dir,
            persons=request,
            out_dir=job_dir / INITIALISATION_DIR,
            calibration=bundle.calibration,
            fixed=dict(bundle.templates) or None,
            settings=settings,
            seed=_settings(options).seed,
            size_mismatch=size_mismatch,
        )
    except InitialisationError as exc:
        raise CaptureError(str(exc)) from exc
    add_job_warnings(job_dir, initialisation_warnings(job_dir / INITIALISATION_DIR))
    return templates


def run_capture(
    job_dir: Path,
    bundle_dir: Path,
    *,
    persons: list[str] | str | int | None,
    options: dict,
    start_frame: int,
    checkpoint_dir: Path,
    on_frame: Callable[[FrameProgress], None],
    should_stop: Callable[[], bool],
    size_mismatch: str = "error",
) -> dict:
    """Track frames ``start_frame..N-1`` of the bundle (see module docstring).

    persons: None (the bundle's templates/), a list of template .glb paths and/or "auto"
        entries, "auto" (counted) or a person count (see ``_persons_request``; persons found
        in frame 0 are initialised once, progress stage "initialising").
    options: job options; ``options["tracking"]`` overrides TrackingSettings fields.
    size_mismatch: the sequence's ``load_bundle`` option ("crop": frames a few pixels larger
        than calibrated are cropped).
    Returns result names under ``job_dir/results`` or {} when stopped early.
    """
    job_dir, bundle_dir, checkpoint_dir = Path(job_dir), Path(bundle_dir), Path(checkpoint_dir)
    request, paths = _persons_request(persons)
    cal_path = job_dir / "calibration.json"
    calibration = read_calibration(cal_path) if cal_path.is_file() else None
    bundle = load_bundle(bundle_dir, calibration, check_images="none", size_mismatch=size_mismatch)
    if paths:
        bundle.templates = {Path(p).stem: Path(p) for p in paths}
    if request is not None:
        bundle.templates = bundle.templates if paths else {}
        bundle.templates |= _initialise(
            job_dir, bundle_dir, bundle, request, options, on_frame, size_mismatch
        )
    seq = SequenceTracker(bundle, None, _settings(options))
    n = bundle.n_frames
    arrays_dir = checkpoint_dir / ARRAYS_DIR
    try:  # worker processes (settings.processes > 1) end with the frames
        if start_frame > 0:
            seq.resume(start_frame - 1, _load_arrays(arrays_dir / f"{start_frame - 1:06d}.npz"))
        for i in range(start_frame, n):
            if should_stop():
                return {}
            frame, estimates = seq.process(i)
            _save_arrays(arrays_dir / f"{i:06d}.npz", seq.checkpoint())
            save_checkpoint(checkpoint_dir, i, {"frame": frame.model_dump(mode="json")})
            on_frame(
                FrameProgress(
                    stage="tracking",
                    frame=i + 1,
                    n_frames=n,
                    persons=[
                        PersonProgress(
                            person=pid,
                            state="global_optimisation" if est.global_ran else "tracked",
                        )
                        for pid, est in estimates.items()
                    ],
                )
            )
    finally:
        seq.close()

    # Assemble the results from the checkpoints (so a resumed job equals an uninterrupted one).
    frames = [
        FrameTracks.model_validate(load_checkpoint(checkpoint_dir, i)["frame"]) for i in range(n)
    ]
    surfaces = {pid: np.zeros((n, t.n_vertices, 3), np.float32) for pid, t in seq.templates.items()}
    results = job_dir / "results"
    for i in range(n):
        arrays = _load_arrays(arrays_dir / f"{i:06d}.npz")
        labels = None
        for k, pid in enumerate(seq.ids):
            surfaces[pid][i] = arrays[f"{pid}/vertices"]
            width = int(arrays[f"{pid}/silhouette_width"])
            sil = np.unpackbits(arrays[f"{pid}/silhouettes"], axis=-1)[..., :width].astype(bool)
            if labels is None:
                labels = np.zeros(sil.shape, np.uint8)
            labels[sil & (labels == 0)] = k + 1
        for c, cam in enumerate(seq.names):
            ok, png = cv2.imencode(".png", labels[c])
            if not ok:
                raise OSError(f"cannot encode the label map of {cam}")
            write_atomic(results / LABELS_DIR / cam / f"{bundle.frames[i]}.png", png.tobytes())
    from worker.vision.export.results import export_results

    doc = seq.document(frames)
    names = export_results(
        results,
        doc,
        surfaces,
        seq.templates,
        bundle.calibration,
        bundle=bundle,
        ground_truth_joints=_ground_truth_joints(bundle_dir, seq, n),
    )
    return {"tracks": "tracks.json", "surfaces": "surfaces.npz", "labels": LABELS_DIR} | {
        name: name for name in names if "/" not in name
    }


def _ground_truth_joints(bundle_dir: Path, seq: SequenceTracker, n: int) -> dict | None:
    """Ground-truth joint positions {pid: (F, J, 3)} of a synthetic bundle, in the templates'
    joint order, for the viewer's error plot; None for real footage."""
    import json

    path = bundle_dir / "ground_truth" / "joints.json"
    if not path.is_file():
        return None
    gt = json.loads(path.read_text())["persons"]
    out = {}
    for pid, template in seq.templates.items():
        if pid not in gt or set(template.skeleton.names) - set(gt[pid]["joint_names"]):
            return None
        order = [gt[pid]["joint_names"].index(name) for name in template.skeleton.names]
        out[pid] = np.asarray(gt[pid]["positions"], dtype=np.float64)[:n][:, order]
    return out
